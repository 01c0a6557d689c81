"""[expert] Privileged policy that follows the reference path (the upper-bound row).

From the position it observes, the expert finds its progress along the dense reference path
(nearest vertex within a window ahead of its previous progress, never moving backwards), then
commands the K reference points at progress + (k+1) * spacing in the heading frame, like the
dataset's lookahead labels. It stops once within ``stop_radius_m`` of the path's end.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from nkbench.errors import EvalError
from nkbench.geometry import cumulative_arclength
from nkbench.models.base import (
    MODELS,
    Action,
    EpisodeContext,
    Observation,
    SequenceBatch,
    SequenceOutput,
    State,
)
from nkbench.models.core import NavModule, world_to_heading
from nkbench.spec import LOOKAHEAD_K


@dataclass
class ExpertConfig:
    """Expert settings."""

    k: int = LOOKAHEAD_K
    spacing_m: float = 2.0
    search_back_m: float = 5.0
    search_ahead_m: float = 40.0
    stop_radius_m: float = 5.0  # the training stop label's radius


def padded_paths(paths: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """(B, N, 3) paths padded with their last point and (B, N) arc lengths (flat after the end)."""
    n = max(max(len(p) for p in paths), 2)
    out = np.zeros((len(paths), n, 3))
    cum = np.zeros((len(paths), n))
    for i, p in enumerate(paths):
        p = np.asarray(p, dtype=np.float64).reshape(-1, 3)
        out[i, : len(p)] = p
        out[i, len(p) :] = p[-1]
        s = cumulative_arclength(p)
        cum[i, : len(p)] = s
        cum[i, len(p) :] = s[-1]
    return out, cum


def points_at(path: torch.Tensor, cum: torch.Tensor, s: torch.Tensor) -> torch.Tensor:
    """Points (B, Q, 3) at arc lengths s (B, Q) along padded paths (clamped to the ends)."""
    n = path.shape[1]
    s = torch.minimum(torch.clamp(s, min=0.0), cum[:, -1:])
    i = ((cum[:, None, :] <= s[..., None]).sum(-1) - 1).clamp(0, n - 2)
    c0 = torch.gather(cum, 1, i)
    c1 = torch.gather(cum, 1, i + 1)
    seg = c1 - c0
    frac = torch.where(seg > 0, (s - c0) / torch.where(seg > 0, seg, torch.ones_like(seg)), 0.0)
    p0 = torch.gather(path, 1, i[..., None].expand(-1, -1, 3))
    p1 = torch.gather(path, 1, (i + 1)[..., None].expand(-1, -1, 3))
    return p0 + frac[..., None] * (p1 - p0)


@MODELS.register("expert", "Privileged reference-path follower (upper bound)")
class Expert(NavModule):
    """Follows ``EpisodeContext.reference_paths`` from its observed position."""

    name = "expert"
    privileged = True
    trainable = False
    config_class = ExpertConfig

    def init_state(self, context: EpisodeContext) -> State:
        if context.reference_paths is None:
            raise EvalError("expert: the episode context carries no reference paths")
        path, cum = padded_paths(context.reference_paths)
        dev = self.device
        return {
            "path": torch.as_tensor(path, device=dev),
            "cum": torch.as_tensor(cum, device=dev),
            "progress": torch.zeros(len(context), dtype=torch.float64, device=dev),
            "started": torch.zeros(len(context), dtype=torch.bool, device=dev),
        }

    def _act(self, position, yaw, active, state: State):
        c = self.config
        p = position.to(self.device, torch.float64)
        path, cum, s = state["path"], state["cum"], state["progress"]
        lo = torch.where(state["started"], s - c.search_back_m, torch.zeros_like(s))
        window = (cum >= lo[:, None]) & (cum <= (s + c.search_ahead_m)[:, None])
        d2 = ((path - p[:, None, :]) ** 2).sum(-1).masked_fill(~window, float("inf"))
        s_near = torch.gather(cum, 1, d2.argmin(1, keepdim=True))[:, 0]
        s_new = torch.maximum(s, s_near)
        q = (
            s_new[:, None]
            + c.spacing_m
            * torch.arange(1, c.k + 1, dtype=torch.float64, device=self.device)[None, :]
        )
        rel = points_at(path, cum, q) - p[:, None, :]
        y = yaw.to(self.device, torch.float64)[:, None]
        wp = world_to_heading(rel, y)
        end = path[:, -1]
        stop = torch.where((p - end).norm(dim=-1) <= c.stop_radius_m, 10.0, -10.0)
        new = dict(state)
        act = torch.ones_like(state["started"]) if active is None else active.to(self.device)
        new["progress"] = torch.where(act, s_new, s)
        new["started"] = state["started"] | act
        return wp.float(), stop.float(), new

    def step(self, obs: Observation, state: State) -> tuple[Action, State, dict[str, torch.Tensor]]:
        wp, stop, state = self._act(obs.position, obs.yaw, obs.active, state)
        return Action(wp, stop), state, {"progress_m": state["progress"].float()}

    def forward_sequence(self, batch: SequenceBatch) -> SequenceOutput:
        return self.forward_by_steps(batch)
