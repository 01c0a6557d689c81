"""Training-time localisation noise: make the positions a model sees as imperfect as in eval.

At eval time a model sees ``gps`` (truth + noise) or ``odometry`` (dead reckoning that drifts).
Training on perfect positions teaches a model to trust them blindly, so training can perturb
them per episode the same way the sim's localiser does:

- ``gps``: independent N(0, gps_sigma_m) per axis per step, N(0, gps_yaw_sigma) on yaw;
- ``odometry``: the sim's GPS-denied drift model (``nkbench.sim.localization.odometry_track``:
  per-episode scale and heading biases plus a heading random walk, growing with the distance
  flown), integrated from the true start; the yaw gets the compass error;
- ``mixed`` (default): each episode draws none / gps / odometry with probabilities
  (1 - p) / p/2 / p/2 where p = ``noise_prob``.

Labels (lookahead waypoints) stay relative to the TRUE pose: a model must learn to output the
right motion even when its position input is off, which only the views can tell it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

NOISE_MODES = ("none", "gps", "odometry", "mixed")


@dataclass
class PositionNoise:
    """Noise settings (defaults equal the sim's localiser defaults)."""

    mode: str = "mixed"
    noise_prob: float = 0.5
    gps_sigma_m: float = 1.0
    gps_yaw_sigma: float = 0.02
    odo_scale_sigma: float = 0.05
    odo_yaw0_sigma: float = 0.05
    odo_yaw_rate_sigma: float = 0.05
    odo_yaw_walk: float = 0.035
    odo_sigma_m: float = 0.05


def perturb_positions(
    positions: np.ndarray,
    yaw: np.ndarray,
    mask: np.ndarray,
    noise: PositionNoise,
    rng: np.random.Generator,
) -> tuple[np.ndarray, np.ndarray]:
    """Positions (B, T, 3) and yaw (B, T) as a noisy localiser would report them."""
    b, t = yaw.shape
    pos = np.asarray(positions, dtype=np.float64)
    yw = np.asarray(yaw, dtype=np.float64)
    if noise.mode == "none" or b == 0:
        return pos.copy(), yw.copy()
    if noise.mode == "mixed":
        u = rng.random(b)
        kind = np.where(u < noise.noise_prob / 2, 1, np.where(u < noise.noise_prob, 2, 0))
    else:
        kind = np.full(b, NOISE_MODES.index(noise.mode))
    out, out_yaw = pos.copy(), yw.copy()
    g = kind == 1
    if g.any():
        out[g] += rng.normal(0.0, noise.gps_sigma_m, (int(g.sum()), t, 3))
        out_yaw[g] += rng.normal(0.0, noise.gps_yaw_sigma, (int(g.sum()), t))
    o = kind == 2
    if o.any():
        from nkbench.sim.localization import LocalizationConfig, odometry_track

        n = int(o.sum())
        cfg = LocalizationConfig(
            mode="odometry",
            gps_yaw_sigma=noise.gps_yaw_sigma,
            odo_scale_sigma=noise.odo_scale_sigma,
            odo_yaw0_sigma=noise.odo_yaw0_sigma,
            odo_yaw_rate_sigma=noise.odo_yaw_rate_sigma,
            odo_yaw_walk=noise.odo_yaw_walk,
            odo_sigma_m=noise.odo_sigma_m,
        )
        gens = [np.random.default_rng(int(k)) for k in rng.integers(0, 2**62, n)]
        est, compass = odometry_track(pos[o], mask[o], cfg, gens)
        out[o] = est
        out_yaw[o] = yw[o] + compass
    # Padded steps keep their original values (they are masked anyway).
    out = np.where(mask[..., None], out, pos)
    out_yaw = np.where(mask, out_yaw, yw)
    return out, out_yaw
