"""What a reproduce plan holds once read (:func:`nkbench.reproduce.plan.load_plan`): the
variants, their training, the evaluation grid, ablations, drift, roles and seeds, and the
error a plan's problems raise."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from nkbench.errors import NkbenchError
from nkbench.synth.presets import SPLITS as _ALL_SPLITS
from nkbench.synth.presets import VAL_SPLITS


class PlanError(NkbenchError):
    """A reproduce plan is unreadable or inconsistent."""


# The splits a plan evaluates (validation splits only select, they are never reported).
SPLITS = tuple(s for s in _ALL_SPLITS if s != "train" and s not in VAL_SPLITS)
# Ablation dimensions of the plan and the NeuroKalman config keys each one sets.
ABLATION_DIMS = ("gain", "memory", "threshold")


@dataclass(frozen=True)
class TrainSpec:
    """How one variant is trained (None on a variant: it is evaluated untrained)."""

    steps: int | None = None
    epochs: float | None = None
    batch_size: int = 32
    lr: float = 1e-3
    fraction: float = 1.0
    subset_seeds: tuple[int, ...] = (0,)
    init: str | None = None
    sets: dict[str, Any] = field(default_factory=dict)
    device: str = "cpu"
    num_gpus: float = 0.0


@dataclass(frozen=True)
class EvalGrid:
    """Where variants are evaluated: levels x splits, one protocol."""

    levels: tuple[str, ...] = ("L1", "L2", "L3")
    splits: tuple[str, ...] = ("test_seen",)
    # Levels of the unseen splits (the paper reports them at L1).
    unseen_levels: tuple[str, ...] = ("L1",)
    mode: str = "closed-loop"
    localization: str = "gps"
    stop: str = "detector"
    assistant: str = "paper"
    episodes: int | None = None
    # Decision steps per episode (None: the sim's default); small plans cut it to stay fast.
    max_steps: int | None = None


@dataclass(frozen=True)
class Variant:
    """A model as the plan runs it: registry name, label, training, where it is evaluated."""

    name: str
    model: str
    label: str | None = None
    train: TrainSpec | None = None
    levels: tuple[str, ...] | None = None  # restricts the main grid's levels (hint-blind)
    splits: tuple[str, ...] | None = None  # restricts the main grid's splits
    teacher_forced: bool = True
    model_config: dict[str, Any] = field(default_factory=dict)
    ablation: tuple[str, Any] | None = None  # (dim, value) of a generated ablation variant
    grid: str = "main"  # "main", "ablation" (the ablation grid only) or "none"


@dataclass(frozen=True)
class Ablations:
    """One-setting ablations of a base variant (paper Tables 4, 5, 7)."""

    base: str
    values: dict[str, tuple[Any, ...]]
    grid: EvalGrid


@dataclass(frozen=True)
class Drift:
    """Variants evaluated under drifting localisation for the drift figure and finding."""

    variants: tuple[str, ...]
    grid: EvalGrid


@dataclass(frozen=True)
class Plan:
    """A parsed, validated reproduce plan."""

    path: Path
    name: str
    description: str
    seeds: tuple[int, ...]
    dataset: dict[str, Any]
    variants: dict[str, Variant]
    grid: EvalGrid
    teacher_forced_splits: tuple[str, ...]
    ablations: Ablations | None
    drift: Drift | None
    roles: dict[str, Any]
    report: dict[str, Any]
    resources: dict[str, dict[str, float]]
    raw: dict[str, Any]


# Roles the findings look up (data_specs/reproduce.md); values are variant names.
DEFAULT_ROLES: dict[str, Any] = {
    "neurokalman": "neurokalman",
    "traveluav": "traveluav",
    "traveluav_ft": "traveluav_ft",
    "scratch": "neurokalman_scratch",
    "postkf": "postkf",
    "drift_baselines": ["traveluav", "cma"],
    "metric": "sr",
}


# Bounds of one plan: far beyond the paper's protocol (paper.toml) and small enough that
# reading, expanding, hashing and printing it takes seconds and megabytes, not minutes and GB.
MAX_SEEDS = 1000
