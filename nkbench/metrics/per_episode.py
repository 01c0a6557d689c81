"""All per-episode metrics of a closed-loop run at once (pure numpy, batched over episodes)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from nkbench.geometry import resample_path
from nkbench.metrics.drift import step_errors
from nkbench.metrics.navigation import (
    SUCCESS_RADIUS_M,
    navigation_error,
    oracle_distance,
    oracle_success,
    path_length,
    spl,
    success,
)
from nkbench.metrics.path_similarity import NDTW_THRESHOLD_M, ndtw_batch

# Float metric columns episode_metrics returns (plus the bool ``collided``).
FLOAT_COLUMNS = (
    "ne",
    "sr",
    "osr",
    "osr_commanded",
    "spl",
    "spl_habitat",
    "ndtw",
    "sdtw",
    "path_length",
    "ate",
    "oracle_ne",
    "localization_error",
)
DTW_SPACING_M = 1.0  # executed paths are resampled like the reference before nDTW


@dataclass
class EpisodeTrace:
    """What metrics need from one closed-loop episode (world ENU metres).

    Attributes:
        executed: (N, 3) sim-rate executed positions, start to final position.
        decisions: (T, 3) true positions at each decision step.
        commanded: (C, 3) world-frame waypoints sent to the sim (TravelUAV's OSR variant).
        stop_position: position at the first stop decision, None if the model never stopped.
        collided: the episode ended in a collision.
        estimates: (T, 3) positions the model was given at each decision.
    """

    executed: np.ndarray
    decisions: np.ndarray
    commanded: np.ndarray
    stop_position: np.ndarray | None
    collided: bool
    estimates: np.ndarray | None = None


def episode_metrics(
    traces: Sequence[EpisodeTrace],
    reference_paths: Sequence[np.ndarray],
    targets: Sequence[np.ndarray | None],
    ref_path_lengths: Sequence[float],
    expert_positions: Sequence[np.ndarray],
    radius: float = SUCCESS_RADIUS_M,
    ndtw_threshold: float = NDTW_THRESHOLD_M,
) -> dict[str, np.ndarray]:
    """Metric columns (B,) for B episodes: ne, sr, osr, osr_commanded, spl, spl_habitat,
    ndtw, sdtw, collided, path_length, ate, oracle_ne, localization_error.

    A missing target (converted logs) falls back to the reference end, as the episodes spec says.
    """
    b = len(traces)
    cols: dict[str, list[float]] = {k: [] for k in FLOAT_COLUMNS if k not in ("ndtw", "sdtw")}
    collided = np.zeros(b, dtype=bool)
    resampled = []
    for i, tr in enumerate(traces):
        ref = np.asarray(reference_paths[i], dtype=np.float64).reshape(-1, 3)
        tgt = targets[i]
        goal = ref[-1] if tgt is None or not np.all(np.isfinite(tgt)) else np.asarray(tgt, float)
        sr = success(tr.stop_position, goal, radius)
        pl = path_length(tr.executed)
        cols["ne"].append(navigation_error(tr.executed, ref))
        cols["sr"].append(sr)
        od = oracle_distance(tr.executed, goal)
        cols["oracle_ne"].append(od)
        cols["osr"].append(1.0 if od <= radius else 0.0)
        cols["osr_commanded"].append(
            oracle_success(tr.executed, goal, radius, commanded=tr.commanded)
        )
        cols["spl"].append(spl(sr, ref_path_lengths[i], pl, "traveluav", radius))
        cols["spl_habitat"].append(spl(sr, ref_path_lengths[i], pl, "habitat", radius))
        cols["path_length"].append(pl)
        err = step_errors(tr.decisions, expert_positions[i])
        cols["ate"].append(float(np.sqrt(np.mean(err**2))))
        if tr.estimates is not None:
            cols["localization_error"].append(
                float(np.linalg.norm(tr.estimates - tr.decisions, axis=1).mean())
            )
        else:
            cols["localization_error"].append(float("nan"))
        collided[i] = tr.collided
        resampled.append(resample_path(tr.executed, DTW_SPACING_M))
    nd = ndtw_batch(
        resampled, [np.asarray(r).reshape(-1, 3) for r in reference_paths], ndtw_threshold
    )
    out = {k: np.asarray(v, dtype=np.float64) for k, v in cols.items()}
    out["ndtw"] = nd
    out["sdtw"] = out["sr"] * nd
    out["collided"] = collided
    return out
