"""The one model interface every method implements (data_specs/models.md).

    state = model.init_state(context)                 # per-episode recurrent state, memory bank
    action, state, diag = model.step(obs, state)      # closed loop, batched over episodes
    out = model.forward_sequence(batch)               # teacher-forced training / replay

All tensors are torch, batched over B episodes. Positions are world ENU metres, waypoints are
in the heading frame of the current step (FLU rotated by yaw only, z up), like the dataset's
``lookahead`` labels. State is an explicit value passed in and out (a dict of tensors), never a
hidden cache, so replay engines can mask, reset and checkpoint it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, ClassVar, Protocol, runtime_checkable

import numpy as np
import torch

from nkbench.registry import Registry

State = dict[str, Any]


@dataclass
class EpisodeContext:
    """What a model may know about each episode before the first step.

    ``reference_paths``/``target_positions`` are privileged: only models with
    a privileged card (the expert) may read them; replay engines pass them always.
    """

    instructions: list[str]
    start_position: torch.Tensor  # (B, 3)
    start_yaw: torch.Tensor  # (B,)
    episode_index: torch.Tensor  # (B,) long
    reference_paths: list[np.ndarray] | None = None  # each (N, 3)
    target_positions: torch.Tensor | None = None  # (B, 3)
    seed: int = 0

    def __len__(self) -> int:
        return len(self.instructions)


@dataclass
class Observation:
    """One decision step's inputs, batched over B episodes."""

    views: torch.Tensor | None  # (B, V, D) view features
    position: torch.Tensor  # (B, 3) as the model may see it (gps or odometry)
    yaw: torch.Tensor  # (B,) heading as the model may see it
    hint: torch.Tensor  # (B,) long index into HINT_WORDS, -1 = no hint this step
    prev_waypoint: torch.Tensor  # (B, 3) heading-frame displacement executed since last step
    step: torch.Tensor  # (B,) long decision index
    active: torch.Tensor | None = None  # (B,) bool; inactive rows' outputs are ignored


@dataclass
class Action:
    """A model's decision: K heading-frame waypoints and a stop logit."""

    waypoints: torch.Tensor  # (B, K, 3)
    stop_logit: torch.Tensor  # (B,)


@dataclass
class SequenceBatch:
    """Teacher-forced inputs: B sequences padded to T steps (``mask`` marks real steps)."""

    views: torch.Tensor | None  # (B, T, V, D)
    position: torch.Tensor  # (B, T, 3)
    yaw: torch.Tensor  # (B, T)
    hint: torch.Tensor  # (B, T) long
    prev_waypoint: torch.Tensor  # (B, T, 3); zeros at t = 0
    mask: torch.Tensor  # (B, T) bool
    context: EpisodeContext
    # Labels (used by losses, never by models' forward passes):
    lookahead: torch.Tensor | None = None  # (B, T, K, 3)
    stop: torch.Tensor | None = None  # (B, T) bool

    def observation(self, t: int) -> Observation:
        """The Observation of step t (what ``step`` sees at that point)."""
        b = self.position.shape[0]
        return Observation(
            views=None if self.views is None else self.views[:, t],
            position=self.position[:, t],
            yaw=self.yaw[:, t],
            hint=self.hint[:, t],
            prev_waypoint=self.prev_waypoint[:, t],
            step=torch.full((b,), t, dtype=torch.long, device=self.position.device),
            active=self.mask[:, t],
        )


@dataclass
class RealSteps:
    """A training form's outputs on the real steps only, as flat rows (N = the mask's count).

    The loss reads these instead of masking the padded (B, T) tensors built from them.
    """

    index: torch.Tensor  # (N,) flat index row * T + t of each real step, each one once
    waypoints: torch.Tensor  # (N, K, 3)
    stop_logit: torch.Tensor  # (N,)
    aux: dict[str, torch.Tensor] = field(default_factory=dict)  # (N, K, 3), keys as aux's


@dataclass
class SequenceOutput:
    """Teacher-forced outputs: waypoints (B, T, K, 3), stop logits (B, T), extras."""

    waypoints: torch.Tensor
    stop_logit: torch.Tensor
    aux: dict[str, torch.Tensor] = field(default_factory=dict)  # e.g. prior/measurement waypoints
    diag: dict[str, torch.Tensor] = field(default_factory=dict)  # (B, T) diagnostics
    real: RealSteps | None = None  # the same outputs on the real steps, where a form has them


@runtime_checkable
class NavModel(Protocol):
    """The protocol replay engines and trainers rely on."""

    name: ClassVar[str]
    privileged: bool
    k: int

    def init_state(self, context: EpisodeContext) -> State: ...

    def step(
        self, obs: Observation, state: State
    ) -> tuple[Action, State, dict[str, torch.Tensor]]: ...

    def forward_sequence(self, batch: SequenceBatch) -> SequenceOutput: ...


# name -> model class. Classes expose ``config_class`` (a dataclass), ``from_config(cfg, **kw)``.
MODELS: Registry[Any] = Registry("model")
