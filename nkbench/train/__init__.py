"""Teacher-forced training of nkbench models, subsets of the paper's protocols, checkpoints."""

import sys
import types

from nkbench.errors import TrainError
from nkbench.train.batching import (
    take_rows,
    to_device,
    trim_steps,
    with_observed_pose,
)
from nkbench.train.localization_noise import NOISE_MODES, PositionNoise, perturb_positions
from nkbench.train.loop import (
    TrainConfig,
    sequence_loss,
    total_steps,
    train,
    train_config_from_sets,
)
from nkbench.train.subsets import select_subset, subset_digest

__all__ = [
    "NOISE_MODES",
    "PositionNoise",
    "TrainConfig",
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


class _CallableModule(types.ModuleType):
    # ``nkbench.train`` is both this package and the library's train stage: importing the
    # package rebinds the attribute ``nkbench.train`` to it, so calling it trains.
    def __call__(self, config: TrainConfig, progress=None):  # noqa: ANN001
        return train(config, progress)


sys.modules[__name__].__class__ = _CallableModule
