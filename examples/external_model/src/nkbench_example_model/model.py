"""ExampleGRU: a small recurrent waypoint policy written against nkbench's model API only.

Per decision it sees the mean of the (standardised) view features, the instruction's stated
bearing turned into the current heading frame, the assistant hint, its position relative to
the start and the previous displacement; a GRU cell carries what it saw; two linear heads give
K heading-frame waypoints and a stop logit. ``step`` (closed loop) and ``forward_sequence``
(teacher-forced training) run the same cell, so they agree to float precision, which
``nkbench.models.check_model`` verifies.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch
from torch import nn

from nkbench.models import (
    Action,
    EpisodeContext,
    NavModule,
    Observation,
    SequenceBatch,
    SequenceOutput,
    State,
)

N_HINTS = 5  # take off, cruise, left, right, landing (index -1: no hint this step)


@dataclass
class ExampleGRUConfig:
    """The model's config. Fields named like the dataset's (k, n_views, feature_dim, vocab)
    are filled from the training data by nkbench; the others are the model's own knobs
    (``nkbench train --set hidden=128``)."""

    k: int = 7
    n_views: int = 5
    feature_dim: int = 32
    vocab: list[str] = field(default_factory=lambda: ["<pad>", "<unk>"])
    hidden: int = 64
    pos_scale: float = 50.0
    wp_scale: float = 10.0


class ExampleGRU(NavModule):
    """GRU waypoint policy over pooled views, bearing, hint and pose."""

    name = "example_gru"  # the entry point's name must be the same
    config_class = ExampleGRUConfig
    default_train_steps = 200

    def __init__(self, config: ExampleGRUConfig) -> None:
        super().__init__(config)
        c = config
        n_in = c.feature_dim + 3 + N_HINTS + 1 + 3 + 3
        self.cell = nn.GRUCell(n_in, c.hidden)
        self.wp_head = nn.Linear(c.hidden, c.k * 3)
        self.stop_head = nn.Linear(c.hidden, 1)
        # View standardisation, fitted on training features by fit_to_data (saved with weights).
        self.register_buffer("view_mean", torch.zeros(c.feature_dim))
        self.register_buffer("view_std", torch.ones(c.feature_dim))

    def fit_to_data(self, features: np.ndarray | None) -> None:
        """Called by nkbench with (N, V, D) training view features before training."""
        if features is None or not len(features):
            return
        flat = torch.as_tensor(np.asarray(features, dtype=np.float32)).reshape(
            -1, features.shape[-1]
        )
        self.view_mean.copy_(flat.mean(0))
        self.view_std.copy_(flat.std(0).clamp_min(1e-3))

    # -- the three methods of the model API
    def init_state(self, context: EpisodeContext) -> State:
        ep = self.episode_inputs(context)  # tokens, angle (cos, sin, has), start pose
        b = len(context)
        return {
            "h": torch.zeros(b, self.config.hidden, device=self.device),
            "angle": ep["angle"],
            "start_position": ep["start_position"],
            "start_yaw": ep["start_yaw"],
        }

    def step(self, obs: Observation, state: State) -> tuple[Action, State, dict[str, torch.Tensor]]:
        dev = self.device
        x = self._inputs(
            None if obs.views is None else obs.views.to(dev),
            obs.position.to(dev),
            obs.yaw.to(dev),
            obs.hint.to(dev),
            obs.prev_waypoint.to(dev),
            state,
        )
        h = self.cell(x, state["h"])
        if obs.active is not None:  # finished episodes keep their state
            h = torch.where(obs.active.to(dev)[:, None], h, state["h"])
        wp, stop = self._heads(h)
        return Action(wp, stop), {**state, "h": h}, {"hidden_norm": h.norm(dim=-1)}

    def forward_sequence(self, batch: SequenceBatch) -> SequenceOutput:
        state = self.init_state(batch.context)
        wps, stops, norms = [], [], []
        for t in range(batch.position.shape[1]):
            action, state, diag = self.step(batch.observation(t), state)
            wps.append(action.waypoints)
            stops.append(action.stop_logit)
            norms.append(diag["hidden_norm"])
        return SequenceOutput(
            torch.stack(wps, 1), torch.stack(stops, 1), diag={"hidden_norm": torch.stack(norms, 1)}
        )

    # -- internals
    def _inputs(self, views, position, yaw, hint, prev_wp, state: State) -> torch.Tensor:
        c = self.config
        b = position.shape[0]
        if views is None:
            pooled = torch.zeros(b, c.feature_dim, device=position.device)
        else:
            pooled = ((views.float() - self.view_mean) / self.view_std).mean(dim=1)
        # Stated bearing (start frame) in the current heading frame.
        dyaw = yaw.float() - state["start_yaw"].float()
        ca, sa, has = state["angle"].unbind(-1)
        bearing = torch.stack(
            [
                (ca * torch.cos(dyaw) + sa * torch.sin(dyaw)) * has,
                (sa * torch.cos(dyaw) - ca * torch.sin(dyaw)) * has,
                has,
            ],
            dim=-1,
        )
        onehot = torch.zeros(b, N_HINTS + 1, device=position.device)
        onehot[torch.arange(b), torch.where(hint < 0, N_HINTS, hint)] = 1.0
        d = (position.double() - state["start_position"]).float()
        s0, c0 = torch.sin(state["start_yaw"].float()), torch.cos(state["start_yaw"].float())
        rel = torch.stack([c0 * d[:, 0] + s0 * d[:, 1], -s0 * d[:, 0] + c0 * d[:, 1], d[:, 2]], -1)
        return torch.cat(
            [pooled, bearing, onehot, rel / c.pos_scale, prev_wp.float() / c.wp_scale], dim=-1
        )

    def _heads(self, h: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        c = self.config
        wp = self.wp_head(h).view(-1, c.k, 3) * c.wp_scale
        return wp, self.stop_head(h).squeeze(-1)
