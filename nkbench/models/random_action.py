"""[random] Random actions: the paper's Random Action row.

Each decision flies K waypoints along a straight segment in a random direction (yaw uniform in
[-pi, pi), a random climb rate) and stops with a small probability. Randomness is counter-based
(a hash of seed, episode index and step), so a decision does not depend on which other
episodes share the batch, and ``step`` and ``forward_sequence`` agree exactly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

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
from nkbench.spec import LOOKAHEAD_K
from nkbench.world.counter_rng import mix64

_MASK64 = np.uint64(0xFFFFFFFFFFFFFFFF)


def hashed_uniform(seed: int, episode: np.ndarray, step: np.ndarray, n: int) -> np.ndarray:
    """(B, n) uniforms in [0, 1) from splitmix64 of (seed, episode, step, j)."""
    with np.errstate(over="ignore"):
        e = np.asarray(episode, dtype=np.uint64)[:, None]
        s = np.asarray(step, dtype=np.uint64)[:, None]
        j = np.arange(n, dtype=np.uint64)[None, :]
        x = (
            np.uint64(seed & 0xFFFFFFFF) * np.uint64(0x9E3779B97F4A7C15)
            + e * np.uint64(0xBF58476D1CE4E5B9)
            + s * np.uint64(0x94D049BB133111EB)
            + j * np.uint64(0xD6E8FEB86659FD93)
        ) & _MASK64
        x = mix64(x)
    return (x >> np.uint64(11)).astype(np.float64) / float(1 << 53)


@dataclass
class RandomActionConfig:
    """Random action settings."""

    k: int = LOOKAHEAD_K
    spacing_m: float = 2.0
    max_climb_per_m: float = 0.5
    stop_prob: float = 0.01


@MODELS.register("random", "Random actions (random direction and climb, rare random stop)")
class RandomAction(NavModule):
    """The Random Action baseline."""

    name = "random"
    trainable = False
    config_class = RandomActionConfig

    def init_state(self, context: EpisodeContext) -> State:
        return {
            "episode_index": context.episode_index.to(self.device, torch.long),
            "seed": torch.tensor(int(context.seed)),
        }

    def _act(self, state: State, step: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        c = self.config
        u = hashed_uniform(
            int(state["seed"]), state["episode_index"].cpu().numpy(), step.cpu().numpy(), 3
        )
        yaw = (u[:, 0] * 2.0 - 1.0) * math.pi
        climb = (u[:, 1] * 2.0 - 1.0) * c.max_climb_per_m
        dist = c.spacing_m * np.arange(1, c.k + 1)
        wp = np.stack(
            [
                np.cos(yaw)[:, None] * dist,
                np.sin(yaw)[:, None] * dist,
                climb[:, None] * dist,
            ],
            axis=-1,
        )
        stop = np.where(u[:, 2] < c.stop_prob, 10.0, -10.0)
        return (
            torch.as_tensor(wp, dtype=torch.float32, device=self.device),
            torch.as_tensor(stop, dtype=torch.float32, device=self.device),
        )

    def step(self, obs: Observation, state: State) -> tuple[Action, State, dict[str, torch.Tensor]]:
        wp, stop = self._act(state, obs.step)
        return Action(wp, stop), state, {}

    def forward_sequence(self, batch: SequenceBatch) -> SequenceOutput:
        return self.forward_by_steps(batch)
