"""[postkf] Online constant-velocity Kalman filter over the positions a model commands.

The paper's "Post-KF" baseline (e.g. "TravelUAV + Post-KF"): an unchanged inner model proposes
K heading-frame waypoints; the world position of the anchor waypoint (by default the last one
the sim flies) is the measurement of a constant-velocity filter with state [p, v] (3-D each),
F = [[I, dt I], [0, I]], H = [I, 0], R = r I and the discrete white-noise acceleration
Q = q [[dt^4/4 I, dt^3/2 I], [dt^3/2 I, dt^2 I]] (filterpy's ``Q_discrete_white_noise``).
Predict and update follow filterpy's ``KalmanFilter`` exactly (Joseph-form covariance), in
float64, batched over episodes. The waypoints are then re-derived: each waypoint j is shifted
by the anchor's correction scaled by (j + 1) / (anchor + 1) (capped at 1), so the path bends
smoothly from the drone towards the filtered point. The first decision initialises the filter
at its measurement with zero velocity and passes the waypoints through unchanged.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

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
from nkbench.models.core import NavModule, heading_to_world, world_to_heading
from nkbench.spec import LOOKAHEAD_K


@dataclass
class PostKFConfig:
    """Post-KF settings: the inner model and the filter's noise levels (m^2)."""

    inner: str = "traveluav"
    inner_config: dict[str, Any] = field(default_factory=dict)
    k: int = LOOKAHEAD_K
    anchor: int = 4
    dt: float = 1.0
    process_var: float = 4.0
    measurement_var: float = 9.0
    initial_position_var: float = 9.0
    initial_velocity_var: float = 100.0


def cv_matrices(dt: float, q: float, r: float) -> tuple[torch.Tensor, ...]:
    """F (6, 6), H (3, 6), Q (6, 6), R (3, 3) of the 3-D constant-velocity model (float64)."""
    i3 = torch.eye(3, dtype=torch.float64)
    z3 = torch.zeros(3, 3, dtype=torch.float64)
    f = torch.cat([torch.cat([i3, dt * i3], 1), torch.cat([z3, i3], 1)], 0)
    h = torch.cat([i3, z3], 1)
    qm = q * torch.cat(
        [
            torch.cat([dt**4 / 4 * i3, dt**3 / 2 * i3], 1),
            torch.cat([dt**3 / 2 * i3, dt**2 * i3], 1),
        ],
        0,
    )
    return f, h, qm, r * i3


def kf_predict(x: torch.Tensor, p: torch.Tensor, f: torch.Tensor, q: torch.Tensor):
    """filterpy ``KalmanFilter.predict`` batched: x (B, n), P (B, n, n)."""
    x = x @ f.T
    p = f @ p @ f.T + q
    return x, p


def kf_update(x: torch.Tensor, p: torch.Tensor, z: torch.Tensor, h: torch.Tensor, r: torch.Tensor):
    """filterpy ``KalmanFilter.update`` batched, with its Joseph-form covariance update."""
    y = z - x @ h.T
    pht = p @ h.T
    s = h @ pht + r
    gain = pht @ torch.linalg.inv(s)
    x = x + (gain @ y[..., None])[..., 0]
    i_kh = torch.eye(p.shape[-1], dtype=p.dtype, device=p.device) - gain @ h
    p = i_kh @ p @ i_kh.transpose(-1, -2) + gain @ r @ gain.transpose(-1, -2)
    return x, p


@MODELS.register("postkf", "Any model + an online constant-velocity Kalman filter on its commands")
class PostKF(NavModule):
    """Wraps an inner model; its weights live under ``inner.`` in checkpoints."""

    name = "postkf"
    config_class = PostKFConfig

    def __init__(self, config: PostKFConfig) -> None:
        super().__init__(config)
        from nkbench.models.factory import model_class

        cls = model_class(config.inner)
        self.inner = cls.from_config(dict(config.inner_config))
        # Keep the stored inner config resolved (checkpoints rebuild the same inner model).
        self.config = dataclasses.replace(
            config, inner_config=self.inner.config_dict(), k=self.inner.k
        )
        self.k = self.inner.k
        f, h, q, r = cv_matrices(config.dt, config.process_var, config.measurement_var)
        for n, m in (("kf_F", f), ("kf_H", h), ("kf_Q", q), ("kf_R", r)):
            self.register_buffer(n, m, persistent=False)

    @property
    def trainable(self) -> bool:  # type: ignore[override]
        return bool(self.inner.trainable)

    @property
    def default_train_steps(self) -> int:  # type: ignore[override]
        return int(self.inner.default_train_steps)

    @property
    def privileged(self) -> bool:  # type: ignore[override]
        return bool(self.inner.privileged)

    def fit_to_data(self, features) -> None:
        self.inner.fit_to_data(features)

    def _p0(self, b: int) -> torch.Tensor:
        c = self.config
        d = torch.tensor(
            [c.initial_position_var] * 3 + [c.initial_velocity_var] * 3,
            dtype=torch.float64,
            device=self.device,
        )
        return torch.diag(d).expand(b, 6, 6).clone()

    def init_state(self, context: EpisodeContext) -> State:
        b = len(context)
        return {
            "inner": self.inner.init_state(context),
            "kf_x": torch.zeros(b, 6, dtype=torch.float64, device=self.device),
            "kf_P": self._p0(b),
            "kf_started": torch.zeros(b, dtype=torch.bool, device=self.device),
        }

    def filter_step(
        self,
        wp: torch.Tensor,
        position: torch.Tensor,
        yaw: torch.Tensor,
        active: torch.Tensor | None,
        state: State,
    ) -> tuple[torch.Tensor, State, torch.Tensor]:
        """Filter one decision's waypoints (B, K, 3); returns new waypoints, state, correction."""
        a = min(max(self.config.anchor, 0), wp.shape[1] - 1)
        pos = position.to(self.device, torch.float64)
        yw = yaw.to(self.device, torch.float64)
        z = pos + heading_to_world(wp[:, a].detach().double(), yw)
        x, p, started = state["kf_x"], state["kf_P"], state["kf_started"]
        xp, pp = kf_predict(x, p, self.kf_F, self.kf_Q)
        xu, pu = kf_update(xp, pp, z, self.kf_H, self.kf_R)
        x0 = torch.cat([z, torch.zeros_like(z)], dim=-1)
        s = started[:, None]
        x_new = torch.where(s, xu, x0)
        p_new = torch.where(s[..., None], pu, self._p0(len(z)))
        corr_world = x_new[:, :3] - z
        corr = world_to_heading(corr_world, yw)
        j = torch.arange(wp.shape[1], dtype=torch.float64, device=self.device)
        scale = torch.clamp((j + 1) / (a + 1), max=1.0)
        out = (wp.detach().double() + scale[None, :, None] * corr[:, None, :]).float()
        act = torch.ones_like(started) if active is None else active.to(self.device)
        new = dict(state)
        new["kf_x"] = torch.where(act[:, None], x_new, x)
        new["kf_P"] = torch.where(act[:, None, None], p_new, p)
        new["kf_started"] = started | act
        return out, new, corr_world.norm(dim=-1).float()

    def step(self, obs: Observation, state: State) -> tuple[Action, State, dict[str, torch.Tensor]]:
        action, inner_state, diag = self.inner.step(obs, state["inner"])
        wp, new, corr = self.filter_step(action.waypoints, obs.position, obs.yaw, obs.active, state)
        new["inner"] = inner_state
        return Action(wp, action.stop_logit), new, {**diag, "kf_correction": corr}

    def forward_sequence(self, batch: SequenceBatch) -> SequenceOutput:
        out = self.inner.forward_sequence(batch)
        b, t = batch.position.shape[:2]
        state = {
            "kf_x": torch.zeros(b, 6, dtype=torch.float64, device=self.device),
            "kf_P": self._p0(b),
            "kf_started": torch.zeros(b, dtype=torch.bool, device=self.device),
        }
        wps, corrs = [], []
        for i in range(t):
            wp, state, corr = self.filter_step(
                out.waypoints[:, i], batch.position[:, i], batch.yaw[:, i], batch.mask[:, i], state
            )
            wps.append(wp)
            corrs.append(corr)
        return SequenceOutput(
            waypoints=torch.stack(wps, 1),
            stop_logit=out.stop_logit,
            aux={**out.aux, "inner_waypoints": out.waypoints},
            diag={**out.diag, "kf_correction": torch.stack(corrs, 1)},
        )
