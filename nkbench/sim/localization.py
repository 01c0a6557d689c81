"""What position the model sees: ``gps`` (truth + noise) or ``odometry`` (dead reckoning).

GPS error is a first-order Gauss-Markov process per axis (stationary std ``gps_sigma_m``,
correlation ``gps_correlation`` from one decision to the next), because real GNSS errors
drift slowly rather than jumping independently every few seconds.

Odometry integrates the executed displacement of every decision with a per-decision scale
error, a heading error that random-walks (so drift grows with distance flown, as in
GPS-denied flight) and additive noise. Noise tapes are drawn per episode from its own
Generator, like the sim's, so results do not depend on batch composition.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from nkbench.errors import EvalError

LOCALIZATIONS = ("gps", "odometry")


@dataclass(frozen=True)
class LocalizationConfig:
    """Noise of the position estimate.

    Attributes:
        mode: "gps" or "odometry".
        gps_sigma_m: Stationary std (m) of the GPS error per axis.
        gps_correlation: Correlation of the GPS (and compass) error between decisions.
        gps_yaw_sigma: Stationary std (rad) of the compass error.
        odo_scale_sigma: Std of the per-decision odometry scale error.
        odo_yaw_sigma: Std (rad) of the heading random walk per decision.
        odo_sigma_m: Std (m) per axis of additive odometry noise per decision.
    """

    mode: str = "gps"
    gps_sigma_m: float = 1.0
    gps_correlation: float = 0.9
    gps_yaw_sigma: float = 0.02
    odo_scale_sigma: float = 0.03
    odo_yaw_sigma: float = 0.01
    odo_sigma_m: float = 0.1

    def __post_init__(self) -> None:
        if self.mode not in LOCALIZATIONS:
            raise EvalError(
                f"localization must be one of {', '.join(LOCALIZATIONS)}, not {self.mode!r}"
            )

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


class Localizer:
    """Batched position/yaw estimates for B episodes.

    Args:
        config: Noise settings.
        start_position: (B, 3) true start (odometry starts there exactly).
        start_yaw: (B,) true start yaw.
        rngs: One Generator per episode.
        max_steps: Length of the noise tapes (decisions).
    """

    def __init__(
        self,
        config: LocalizationConfig,
        start_position: np.ndarray,
        start_yaw: np.ndarray,
        rngs: Sequence[np.random.Generator],
        max_steps: int,
    ) -> None:
        self.config = config
        b = len(start_position)
        t = max_steps + 1
        tape = np.zeros((b, t, 5))
        for i, g in enumerate(rngs):
            tape[i] = g.normal(0.0, 1.0, (t, 5))
        self._tape = tape
        self._t = np.zeros(b, dtype=np.int64)
        self.true_prev = np.array(start_position, dtype=np.float64).reshape(b, 3).copy()
        self.est_position = self.true_prev.copy()
        self.yaw_error = np.zeros(b)
        self.est_yaw = np.array(start_yaw, dtype=np.float64).reshape(b).copy()
        self._gps_err = np.zeros((b, 4))  # x, y, z, yaw
        if config.mode == "gps":
            self._gps(self.true_prev, self.est_yaw, np.ones(b, dtype=bool))

    def _gps(self, true_pos: np.ndarray, true_yaw: np.ndarray, rows: np.ndarray) -> None:
        c = self.config
        n = self._tape[np.arange(len(rows)), np.minimum(self._t, self._tape.shape[1] - 1), :4]
        first = self._t == 0
        rho_b = np.where(first, 0.0, c.gps_correlation)[:, None]
        sigma = np.array([c.gps_sigma_m] * 3 + [c.gps_yaw_sigma])
        err = rho_b * self._gps_err + np.sqrt(1.0 - rho_b**2) * sigma * n
        self._gps_err = np.where(rows[:, None], err, self._gps_err)
        est = true_pos + self._gps_err[:, :3]
        yaw = true_yaw + self._gps_err[:, 3]
        self.est_position = np.where(rows[:, None], est, self.est_position)
        self.est_yaw = np.where(rows, _wrap(yaw), self.est_yaw)

    def update(self, true_pos: np.ndarray, true_yaw: np.ndarray, rows: np.ndarray) -> None:
        """Advance the estimate of ``rows`` (B,) bool to the new true pose after a decision."""
        c = self.config
        rows = np.asarray(rows, dtype=bool)
        self._t += rows
        if c.mode == "gps":
            self._gps(true_pos, true_yaw, rows)
        else:
            n = self._tape[np.arange(len(rows)), np.minimum(self._t, self._tape.shape[1] - 1)]
            d = true_pos - self.true_prev
            dist = np.linalg.norm(d, axis=1)
            self.yaw_error = np.where(
                rows, self.yaw_error + c.odo_yaw_sigma * n[:, 3], self.yaw_error
            )
            cy, sy = np.cos(self.yaw_error), np.sin(self.yaw_error)
            scale = 1.0 + c.odo_scale_sigma * n[:, 4]
            dx = (cy * d[:, 0] - sy * d[:, 1]) * scale
            dy = (sy * d[:, 0] + cy * d[:, 1]) * scale
            dz = d[:, 2] * scale
            moved = dist > 0
            noise = c.odo_sigma_m * n[:, :3] * moved[:, None]
            est = self.est_position + np.stack([dx, dy, dz], axis=1) + noise
            self.est_position = np.where(rows[:, None], est, self.est_position)
            self.est_yaw = np.where(rows, _wrap(true_yaw + self.yaw_error), self.est_yaw)
        self.true_prev = np.where(rows[:, None], true_pos, self.true_prev)


def _wrap(a: np.ndarray) -> np.ndarray:
    return (a + np.pi) % (2 * np.pi) - np.pi
