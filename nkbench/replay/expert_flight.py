"""The privileged expert flown closed-loop over a dataset's recorded episodes.

A model-free reference for the benchmark's diagnostics: the expert follows each episode's
reference path from the position it is told, so its flight shows what localisation alone
does to a perfect pilot (the odometry drift of ``synth.diagnostics``).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from nkbench.dataset import Dataset
from nkbench.models import build_model
from nkbench.replay.closed_loop import ClosedLoopResult, closed_loop
from nkbench.replay.inputs import context_of
from nkbench.sim.scene_flight import dataset_flight


def fly_expert(
    ds: Dataset, episodes: Sequence[int], localization: Any = None, seed: int = 0
) -> ClosedLoopResult:
    """Fly the expert over ``episodes`` of ``ds`` in their scenes, as eval flies a model
    (the dataset's sim and ``fly``, each episode's render seed); ``localization``: a
    :class:`~nkbench.sim.localization.LocalizationConfig` (None: the eval's default)."""
    batch = ds.load_batch(list(episodes))
    ctx = context_of(batch, seed)
    targets = ctx.target_positions.numpy().astype(np.float64)
    provider, sim = dataset_flight(ds, batch.meta, targets)
    model = build_model("expert", {}, ds)
    model.eval()
    return closed_loop(model, ctx, sim, provider, targets, localization=localization, seed=seed)
