"""[fixed] Fixed action: climb to a cruise height, then fly along the instruction's stated yaw.

The paper's Fixed Action row maps the instruction to one fixed movement. The yaw is parsed from
the instruction text ("a yaw angle of X degrees", positive to the right, relative to the start
heading); without one the model flies straight ahead. Cruise height and the distance after which
it stops are fitted from the training split (medians) when a dataset is given. Once it has
called stop it holds position (zero waypoints): the sim may keep an episode running after an
early stop, and a fixed policy has nothing else to do.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from nkbench.models.base import (
    MODELS,
    Action,
    EpisodeContext,
    Observation,
    SequenceBatch,
    SequenceOutput,
    State,
)
from nkbench.models.core import NavModule
from nkbench.models.encoders import parse_yaw_degrees
from nkbench.spec import LOOKAHEAD_K


@dataclass
class FixedActionConfig:
    """Fixed action settings (``climb_m``/``stop_distance_m`` are fitted from train data)."""

    k: int = LOOKAHEAD_K
    spacing_m: float = 2.0
    climb_m: float = 10.0
    climb_tolerance_m: float = 1.0
    stop_distance_m: float = 150.0


@MODELS.register("fixed", "Fixed action: climb, then fly along the instruction's stated yaw")
class FixedAction(NavModule):
    """The Fixed Action baseline."""

    name = "fixed"
    trainable = False
    config_class = FixedActionConfig

    @classmethod
    def data_config(cls, dataset: Any) -> dict[str, Any]:
        """Cruise height and stop distance: medians over the training split's references."""
        split = "train" if "train" in dataset.splits else dataset.splits[0]
        idx = dataset.episodes(split)["episode_index"].tolist()[:2000]
        if not idx:
            return {}
        refs = dataset.reference_paths(idx)
        climb = [float(r[:, 2].max() - r[0, 2]) for r in refs if len(r)]
        dist = [float(np.linalg.norm(r[-1, :2] - r[0, :2])) for r in refs if len(r)]
        return {"climb_m": float(np.median(climb)), "stop_distance_m": float(np.median(dist))}

    def init_state(self, context: EpisodeContext) -> State:
        dev = self.device
        deg = [parse_yaw_degrees(s) for s in context.instructions]
        # Stated angles are positive to the right; FLU yaw is positive to the left.
        bearing = torch.tensor([-np.radians(d) if d is not None else 0.0 for d in deg])
        return {
            "start_position": context.start_position.to(dev, torch.float64),
            "start_yaw": context.start_yaw.to(dev, torch.float64),
            "bearing": bearing.to(dev, torch.float64),
            "climbed": torch.zeros(len(context), dtype=torch.bool, device=dev),
            "stopped": torch.zeros(len(context), dtype=torch.bool, device=dev),
        }

    def _act(self, position, yaw, active, state: State):
        c = self.config
        pos = position.to(self.device, torch.float64)
        height = pos[:, 2] - state["start_position"][:, 2]
        climbed = state["climbed"] | (height >= c.climb_m - c.climb_tolerance_m)
        dist = c.spacing_m * torch.arange(1, c.k + 1, dtype=torch.float64, device=self.device)
        # Climbing: straight up towards the cruise height.
        up = torch.clamp(c.climb_m - height, min=0.0)[:, None]
        climb_wp = torch.stack(
            [torch.zeros_like(dist).expand(len(pos), -1)] * 2 + [torch.minimum(dist[None, :], up)],
            dim=-1,
        )
        # Cruising: along the stated bearing, expressed in the current heading frame.
        b = state["bearing"] + state["start_yaw"] - yaw.to(self.device, torch.float64)
        hold = (c.climb_m - height)[:, None].clamp(-c.spacing_m, c.spacing_m)
        cruise_wp = torch.stack(
            [torch.cos(b)[:, None] * dist, torch.sin(b)[:, None] * dist, hold.expand(-1, c.k)],
            dim=-1,
        )
        wp = torch.where(climbed[:, None, None], cruise_wp, climb_wp)
        travelled = (pos[:, :2] - state["start_position"][:, :2]).norm(dim=-1)
        stopped = state["stopped"] | (travelled >= c.stop_distance_m)
        stop = torch.where(stopped, 10.0, -10.0)
        wp = torch.where(stopped[:, None, None], torch.zeros_like(wp), wp)
        new = dict(state)
        new["stopped"] = (
            stopped
            if active is None
            else torch.where(active.to(self.device), stopped, state["stopped"])
        )
        new["climbed"] = (
            climbed
            if active is None
            else torch.where(active.to(self.device), climbed, state["climbed"])
        )
        return wp.float(), stop.float(), new

    def step(self, obs: Observation, state: State) -> tuple[Action, State, dict[str, torch.Tensor]]:
        wp, stop, state = self._act(obs.position, obs.yaw, obs.active, state)
        return Action(wp, stop), state, {}

    def forward_sequence(self, batch: SequenceBatch) -> SequenceOutput:
        return self.forward_by_steps(batch)
