"""Model-free diagnostics that fix the benchmark's knobs before any model is compared.

Three questions decide whether the benchmark can show state drift at all (data_specs/synth.md,
"Diagnostics"); each is answered without any learned model:

1. :func:`horizon`: how many expert decisions an episode takes (TravelUAV-like horizons:
   the median Test-Seen Hard episode of ``small`` must take >= 100, Easy >= 40).
2. :func:`expert_odometry_error`: how far the odometry estimate drifts while the privileged
   expert flies closed-loop on it (median error >= 20 m at decision 100 on ``small``).
3. :func:`place_estimator`: whether a history of views holds place evidence that the current
   view alone does not: a fixed landmark-fix estimator using the last M views against the
   same estimator on the current view, on held-out episodes.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from nkbench.dataset import Dataset
from nkbench.world import render_config_of


def horizon(ds: Dataset) -> dict[str, dict[str, dict[str, float]]]:
    """Expert decisions per episode: {split: {difficulty: {median, min, max, n}}}."""
    eps = ds.episodes()
    out: dict[str, dict[str, dict[str, float]]] = {}
    for (split, diff), g in eps.groupby(["split", "difficulty"]):
        n = g["n_steps"].to_numpy()
        out.setdefault(str(split), {})[str(diff)] = {
            "median": float(np.median(n)),
            "min": float(n.min()),
            "max": float(n.max()),
            "n": float(len(n)),
        }
    return out


@dataclass
class OdometryDiagnostic:
    """The expert's odometry error (m, 3-D) at chosen decisions of a split."""

    at: dict[int, dict[str, float]]  # decision -> {median, p25, p75, n}
    config: dict[str, Any] = field(default_factory=dict)


def expert_odometry_error(
    ds: Dataset,
    split: str = "test_seen",
    decisions: tuple[int, ...] = (50, 100),
    seed: int = 0,
    localization: Any = None,
    episodes: list[int] | None = None,
) -> OdometryDiagnostic:
    """Fly the privileged expert closed-loop on odometry; its position error per decision.

    The expert follows the reference path from the position it is told (the odometry
    estimate), so this is the drift a perfect pilot accumulates on the benchmark's episodes.
    Statistics at decision t use the episodes still flying there.
    """
    from nkbench.replay.expert_flight import fly_expert
    from nkbench.sim.localization import LocalizationConfig

    loc = localization or LocalizationConfig(mode="odometry")
    idx = episodes if episodes is not None else ds.episodes(split)["episode_index"].tolist()
    res = fly_expert(ds, idx, loc, seed)
    err = np.linalg.norm(res.est_position - res.position, axis=2)  # (T, B)
    at: dict[int, dict[str, float]] = {}
    for t in decisions:
        live = res.steps > t
        e = err[t, live] if t < len(err) else np.zeros(0)
        at[int(t)] = {
            "median": float(np.median(e)) if len(e) else float("nan"),
            "p25": float(np.percentile(e, 25)) if len(e) else float("nan"),
            "p75": float(np.percentile(e, 75)) if len(e) else float("nan"),
            "n": float(len(e)),
        }
    return OdometryDiagnostic(at, loc.to_dict())


@dataclass
class PlaceDiagnostic:
    """Position error (m, horizontal) of the landmark-fix estimator per memory length."""

    median_error: dict[int, float]  # memory M (0 = odometry prior only) -> median error
    mean_error: dict[int, float]
    late_median_error: dict[int, float]  # the same over decisions >= ``late_from``
    late_from: int
    frames: int
    fix_rate: float  # share of frames whose own views give at least one accepted fix
    gate_m: float


def _landmark_table(scene: Any) -> tuple[np.ndarray, np.ndarray]:
    from nkbench.world.embedding import category_embedding

    lms = scene.landmarks
    xy = np.array([lm["position"][:2] for lm in lms], dtype=np.float64).reshape(-1, 2)
    codes = np.stack([category_embedding(f"{lm['color']} {lm['category']}") for lm in lms]).reshape(
        len(lms), -1
    )
    return xy, codes


def frame_fixes(
    features: np.ndarray,
    yaw: np.ndarray,
    lm_xy: np.ndarray,
    lm_codes: np.ndarray,
    range_m: float,
    match: float = 0.9,
) -> tuple[np.ndarray, np.ndarray]:
    """Candidate position fixes of T frames of one episode from their landmark channels.

    Each horizontal view that names a landmark (identity code, bearing, range) gives one fix
    per map landmark with a matching code, look-alikes included: ``L - r (cos a, sin a)``
    with ``a`` = heading + view azimuth + bearing. Returns fixes (T, F, 2) and a validity
    mask (T, F), F = 4 views x landmarks.
    """
    from nkbench.world.render import _OFF, HALF_FOV, VIEW_AZIMUTH

    t = len(features)
    n_lm = len(lm_xy)
    fixes = np.zeros((t, 4, max(n_lm, 1), 2))
    ok = np.zeros((t, 4, max(n_lm, 1)), bool)
    if n_lm == 0:
        return fixes.reshape(t, -1, 2), ok.reshape(t, -1)
    unit = lm_codes / np.maximum(np.linalg.norm(lm_codes, axis=1, keepdims=True), 1e-9)
    for v in range(4):
        f = features[:, v]
        code = f[:, _OFF["landmark"]]
        geom = f[:, _OFF["landmark_geom"]]
        norm = np.linalg.norm(code, axis=1)
        sim = (code / np.maximum(norm, 1e-9)[:, None]) @ unit.T  # (T, L)
        seen = norm > 0.5
        ang = yaw + VIEW_AZIMUTH[v] + geom[:, 0] * HALF_FOV
        r = np.clip(geom[:, 1], 0, 1) * range_m
        fixes[:, v] = lm_xy[None] - (r[:, None] * np.c_[np.cos(ang), np.sin(ang)])[:, None, :]
        ok[:, v] = seen[:, None] & (sim >= match)
    return fixes.reshape(t, -1, 2), ok.reshape(t, -1)


def estimate_positions(
    prior: np.ndarray,
    fixes: np.ndarray,
    ok: np.ndarray,
    memory: int,
    gate_m: float,
) -> np.ndarray:
    """The fixed estimator: median of the gated fixes of the last ``memory`` frames.

    Fixes of an earlier frame s are carried to frame t by the odometry displacement
    ``prior[t] - prior[s]`` (short-term odometry is accurate; its drift is slow); a fix is
    accepted within ``gate_m`` of the prior. Without accepted fixes the estimate is the
    prior. ``memory = 0`` returns the prior; 1 uses the current frame only.
    """
    t = len(prior)
    if memory <= 0:
        return prior.copy()
    out = prior.copy()
    for k in range(t):
        lo = max(0, k - memory + 1)
        shift = prior[k] - prior[lo : k + 1]  # (m, 2)
        cand = fixes[lo : k + 1] + shift[:, None, :]
        use = ok[lo : k + 1] & (np.linalg.norm(cand - prior[k], axis=2) <= gate_m)
        if use.any():
            out[k] = np.median(cand[use], axis=0)
    return out


def place_estimator(
    ds: Dataset,
    split: str = "test_seen",
    memories: tuple[int, ...] = (0, 1, 10),
    gate_m: float = 40.0,
    seed: int = 0,
    localization: Any = None,
    episodes: list[int] | None = None,
    late_from: int = 100,
) -> PlaceDiagnostic:
    """Landmark-fix estimator on held-out episodes: last M views against the current one.

    The expert's recorded flights (poses and stored, noisy views) of ``split``, with the
    odometry model of the sim as the prior and the compass heading the model sees; the map's
    landmark positions and look codes are known to the estimator (nothing is fitted).
    """
    from nkbench.sim.kinematic import episode_rngs
    from nkbench.sim.localization import LocalizationConfig, odometry_track
    from nkbench.world.scene_io import load_scene

    loc = localization or LocalizationConfig(mode="odometry")
    idx = episodes if episodes is not None else ds.episodes(split)["episode_index"].tolist()
    batch = ds.load_batch(idx)
    if batch.features is None:
        raise ValueError(f"{ds.root}: the place diagnostic needs rendered views")
    range_m = float(render_config_of(ds.info).landmark_range_m)
    est, compass = odometry_track(
        batch.positions, batch.mask, loc, episode_rngs(seed, batch.episode_index, 2)
    )
    ids = batch.meta["scene_id"].astype(str).to_numpy()
    scenes = {s: load_scene(ds.scene_dir(s)) for s in sorted(set(ids.tolist()))}
    tables = {s: _landmark_table(sc) for s, sc in scenes.items()}
    errs: dict[int, list[np.ndarray]] = {m: [] for m in memories}
    late: list[np.ndarray] = []
    fix_frames, frames = 0, 0
    for i in range(len(idx)):
        n = int(batch.lengths[i])
        truth = batch.positions[i, :n, :2]
        prior = est[i, :n, :2]
        yaw = batch.yaw[i, :n] + compass[i, :n]
        lm_xy, codes = tables[ids[i]]
        fixes, ok = frame_fixes(batch.features[i, :n], yaw, lm_xy, codes, range_m)
        gated = ok & (np.linalg.norm(fixes - prior[:, None], axis=2) <= gate_m)
        fix_frames += int(gated.any(axis=1).sum())
        frames += n
        late.append(np.arange(n) >= late_from)
        for m in memories:
            e = estimate_positions(prior, fixes, ok, m, gate_m)
            errs[m].append(np.linalg.norm(e - truth, axis=1))
    cat = {m: np.concatenate(v) if v else np.zeros(0) for m, v in errs.items()}
    is_late = np.concatenate(late) if late else np.zeros(0, bool)
    return PlaceDiagnostic(
        median_error={m: float(np.median(v)) for m, v in cat.items()},
        mean_error={m: float(np.mean(v)) for m, v in cat.items()},
        late_median_error={
            m: float(np.median(v[is_late])) if is_late.any() else float("nan")
            for m, v in cat.items()
        },
        late_from=late_from,
        frames=frames,
        fix_rate=fix_frames / max(frames, 1),
        gate_m=gate_m,
    )


# Two episodes on one map count as the same start/goal pair when they fly to the same target
# object from starts closer than this: the generator's own minimum spacing of starts drawn
# from one wavefront (``generate.plan_unit``).
SAME_START_M = 40.0


def split_overlap(ds: Dataset, splits: tuple[str, ...] | None = None) -> dict[str, Any]:
    """Whether the validation splits share episodes or start/goal pairs with any other split.

    Checked by episode (id and source hash) and by start/goal: a pair of episodes of two
    different splits on the same map, to the same target position (the same object), with
    starts within :data:`SAME_START_M`. Returns, per validation split, the episodes of other
    splits it shares ids or hashes with, the start/goal pairs it shares, and the closest start
    of a same-goal pair (m; inf when no other split flies to any of its goals).
    """
    from nkbench.synth.presets import VAL_SPLITS  # noqa: PLC0415

    eps = ds.episodes()
    vals = [s for s in (splits or VAL_SPLITS) if s in set(eps["split"])]
    out: dict[str, Any] = {}
    for split in vals:
        v = eps[eps["split"] == split]
        o = eps[eps["split"] != split]
        shared_ids = sorted(set(v["episode_id"]) & set(o["episode_id"]))
        shared_hash = sorted(set(v["source_hash"]) & set(o["source_hash"]))
        pairs, closest = 0, float("inf")
        for scene, vs in v.groupby("scene_id"):
            os_ = o[o["scene_id"] == scene]
            if os_.empty:
                continue
            vt = np.stack(vs["target_position"].to_numpy()).astype(np.float64)
            ot = np.stack(os_["target_position"].to_numpy()).astype(np.float64)
            same_goal = np.linalg.norm(vt[:, None] - ot[None], axis=-1) < 1e-6
            vs0 = np.stack(vs["start_position"].to_numpy()).astype(np.float64)
            os0 = np.stack(os_["start_position"].to_numpy()).astype(np.float64)
            d = np.linalg.norm(vs0[:, None] - os0[None], axis=-1)
            d = np.where(same_goal, d, np.inf)
            pairs += int((d < SAME_START_M).sum())
            closest = min(closest, float(d.min()))
        out[split] = {
            "episodes": int(len(v)),
            "shared_episode_ids": shared_ids,
            "shared_source_hashes": shared_hash,
            "shared_start_goal_pairs": pairs,
            "closest_same_goal_start_m": closest,
        }
    return out
