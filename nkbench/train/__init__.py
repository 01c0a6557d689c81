"""Teacher-forced training of nkbench models, subsets of the paper's protocols, checkpoints."""

from nkbench.errors import TrainError
from nkbench.train.batching import (
    heading_displacements,
    sequence_batch,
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
    "heading_displacements",
    "perturb_positions",
    "select_subset",
    "sequence_batch",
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
