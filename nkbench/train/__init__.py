"""Teacher-forced training of nkbench models, subsets of the paper's protocols, checkpoints.

The settings (``TrainConfig``, ``PositionNoise``) load without torch; the training code loads
on first use of its names.
"""

import importlib
import sys
import types
from typing import Any

from nkbench.errors import TrainError
from nkbench.train.config import TrainConfig, train_config_from_sets
from nkbench.train.localization_noise import NOISE_MODES, PositionNoise, perturb_positions
from nkbench.train.result import TrainResult
from nkbench.train.subsets import select_subset, subset_digest

# name -> module of the names that need torch.
_LAZY = {
    "take_rows": "nkbench.train.batching",
    "to_device": "nkbench.train.batching",
    "trim_steps": "nkbench.train.batching",
    "with_observed_pose": "nkbench.train.batching",
    "sequence_loss": "nkbench.train.loss",
    "total_steps": "nkbench.train.loop",
    "train": "nkbench.train.loop",
}

__all__ = [
    "NOISE_MODES",
    "PositionNoise",
    "TrainConfig",
    "TrainResult",
    "TrainError",
    "perturb_positions",
    "select_subset",
    "sequence_loss",
    "subset_digest",
    "take_rows",
    "to_device",
    "total_steps",
    "train",
    "train_config_from_sets",
    "trim_steps",
    "with_observed_pose",
]


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        value = getattr(importlib.import_module(_LAZY[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


class _CallableModule(types.ModuleType):
    # ``nkbench.train`` is both this package and the library's train stage: importing the
    # package rebinds the attribute ``nkbench.train`` to it, so calling it trains.
    def __call__(self, config: TrainConfig, progress=None):  # noqa: ANN001
        return self.train(config, progress)


sys.modules[__name__].__class__ = _CallableModule
