"""Training subsets of the paper's protocols (10% of the data, fixed seeds)."""

from __future__ import annotations

import hashlib

import numpy as np
import pandas as pd

from nkbench.errors import TrainError


def select_subset(episodes: pd.DataFrame, fraction: float, seed: int) -> list[int]:
    """Episode indices of a uniform trajectory-level subset keeping the Easy/Hard proportions.

    Each difficulty stratum contributes floor(fraction * n + 0.5) episodes (at least one), drawn
    without replacement by ``numpy.random.default_rng(seed)`` over the stratum's sorted indices,
    strata in sorted order; the same table, fraction and seed always give the same subset.
    """
    if not 0.0 < fraction <= 1.0:
        raise TrainError(f"--fraction must lie in (0, 1], not {fraction}")
    idx_all = sorted(int(i) for i in episodes["episode_index"])
    if fraction >= 1.0:
        return idx_all
    rng = np.random.default_rng(seed)
    out: list[int] = []
    for diff in sorted(episodes["difficulty"].astype(str).unique()):
        idx = np.sort(episodes.loc[episodes["difficulty"] == diff, "episode_index"].to_numpy())
        n = min(len(idx), max(1, int(np.floor(fraction * len(idx) + 0.5))))
        out.extend(int(i) for i in rng.choice(idx, size=n, replace=False))
    return sorted(out)


def subset_digest(episode_ids: list[str]) -> str:
    """sha256 over the sorted episode ids of a subset (recorded in checkpoints)."""
    return hashlib.sha256("\n".join(sorted(episode_ids)).encode()).hexdigest()
