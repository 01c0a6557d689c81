"""Assistant hints of every level at the training episodes' expert poses.

The dataset stores the L1 hint of each expert step. Evaluation also runs L2 and L3, whose
hints differ in frequency (help only when triggered, TravelUAV's fallback otherwise) and in
value (L3's rules see only the views). A model trained on L1 hints alone meets inputs at L2/L3
it has never seen, so training draws the level per episode (:func:`draw_levels`) from hints
computed here at the recorded poses by the same run-time assistant the eval uses.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from nkbench.dataset import Dataset, EpisodeBatch
from nkbench.sim.assistant import LEVELS, RunTimeAssistant


def _render_config(ds: Dataset) -> Any:
    from dataclasses import fields

    from nkbench.world import RenderConfig

    rc = (ds.info.get("views") or {}).get("renderer") or {}
    names = {f.name for f in fields(RenderConfig)}
    return RenderConfig(**{k: v for k, v in rc.items() if k in names})


def _targets(batch: EpisodeBatch) -> np.ndarray:
    out = np.full((len(batch), 3), np.nan)
    if "target_position" in batch.meta:
        for i, v in enumerate(batch.meta["target_position"].tolist()):
            a = None if v is None else np.asarray(v, dtype=np.float64).reshape(-1)
            if a is not None and a.shape == (3,):
                out[i] = a
    for i in np.nonzero(~np.isfinite(out).all(axis=1))[0]:
        out[i] = batch.reference_paths[i][-1]
    return out


def level_hints(
    ds: Dataset,
    batch: EpisodeBatch,
    levels: tuple[str, ...] = LEVELS,
    variant: str = "paper",
) -> np.ndarray:
    """(B, len(levels), T) hints of each level at the batch's recorded poses (-1 on padding).

    Datasets without scenes can only give L1 (the stored hints); other levels are then
    filled with the L1 hints.
    """
    b, t = batch.mask.shape
    out = np.full((b, len(levels), t), -1, dtype=np.int64)
    stored = np.where(batch.mask, np.asarray(batch.hints, dtype=np.int64), -1)
    scenes = None
    if ds.has_scenes and any(lv != "L1" for lv in levels):
        from nkbench.world import SceneSet

        ids = sorted(set(batch.meta["scene_id"].astype(str).tolist()))
        scenes = SceneSet.from_dataset(ds, ids)
    targets = _targets(batch)
    for j, level in enumerate(levels):
        if level == "L1" or scenes is None:
            out[:, j] = stored
            continue
        asst = RunTimeAssistant(level, batch.reference_paths, ds.view_names, targets, variant)
        out[:, j] = asst.replay_hints(batch, scenes, _render_config(ds), targets)
    return out


def draw_levels(n: int, levels: tuple[str, ...], rng: np.random.Generator) -> np.ndarray:
    """(n,) level indices drawn uniformly per episode."""
    return rng.integers(0, len(levels), n)
