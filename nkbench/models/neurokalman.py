"""[neurokalman] NeuroKalman (paper section 3) at CPU scale.

One decision t, batched over B episodes (d = latent size, f = visual feature):

- Measurement (Update block): f_t = ViewEncoder(v_t). Retrieval over the episodic memory bank
  M = {f_i}: alpha_i = softmax_i(f_t . f_i / sqrt(d_f)), z_evi = sum_i alpha_i f_i (zero when
  the bank is empty). An MLP over [f_t, z_evi, instruction, position, hint] gives the latent
  measurement r_t and a confidence sigma_t = sigmoid(.) in [0, 1].
- Prior (Prediction block, blind to o_t): h_t = GRU([z_{t-1}, w_{t-1}], h_{t-1}),
  z~_t = MLP_prior(h_t). Initialisation at t = 0: z_0 = r_0, h_0 = tanh(MLP(z_0)).
- Correction: K_t = sigmoid(W_g [(r_t - z~_t); phi(sigma_t)] + b_g) element-wise
  (or a fixed value for the ablation), z_t = z~_t + K_t * (r_t - z~_t).
- Memory insertion, post-correction: f_t is appended (as a fixed, detached snapshot) when
  sigma_t > threshold; the bank is a batched ring buffer keeping the last M entries.
- Heads on z_t: K waypoints (heading frame) and a stop logit; the same waypoint head decodes
  z~_t and r_t for the auxiliary loss (``aux["prior_waypoints"]``, ``aux["measurement_waypoints"]``).

At t = 0 no prior exists: the outputs use z_0 = r_0, and the prior prediction reported for the
auxiliary loss is r_0 itself (gain 1).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import nn

from nkbench.errors import CheckpointError
from nkbench.model_card import Ablation, ModelCard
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
from nkbench.models.encoders import (
    POSE_FEATURES,
    BagOfWords,
    HintEmbedding,
    InputConfig,
    ViewEncoder,
    masked_update,
    mlp,
    pose_features,
)

GAIN_MODES = ("learnable", "fixed")


# Per-step diagnostics it reports (optional run_steps columns, data_specs/run_steps.json).
DIAGNOSTICS = ("gain_mean", "sigma", "memory_size", "innovation_norm")


@dataclass
class NeuroKalmanConfig(InputConfig):
    """NeuroKalman widths and the paper's ablation knobs.

    Attributes:
        d: Size of the latent belief z (and of r, z~, K).
        gain: ``learnable`` (the gain network) or ``fixed`` (K = ``gain_value`` everywhere).
        gain_value: The fixed gain of the ablation (paper: 0.1, 0.5, 0.9).
        memory_size: Memory bank capacity M (paper default 10; 0 disables retrieval).
        memory_threshold: Insert f_t only when sigma_t exceeds this (paper 0.5).
    """

    d: int = 64
    view_dim: int = 32
    visual_dim: int = 64
    text_embed: int = 32
    text_dim: int = 64
    hint_dim: int = 16
    hidden: int = 128
    gru_hidden: int = 64
    gain: str = "learnable"
    gain_value: float = 0.5
    memory_size: int = 10
    memory_threshold: float = 0.5


@MODELS.register(
    "neurokalman", "NeuroKalman: GRU prior + memory-augmented measurement + learned gain"
)
class NeuroKalman(NavModule):
    """Learned Kalman filtering in a latent belief space (section 3 of the paper)."""

    name = "neurokalman"
    card = ModelCard(
        "NeuroKalman",
        paper_name="NeuroKalman",
        rank=70,
        proposed=True,
        ablations=(
            Ablation(
                "gain", "learnable", "gain", "K", "Fixed vs learnable Kalman gain", "gain_value"
            ),
            Ablation("memory", 10, "memory_size", "M", "Memory history length M"),
            Ablation("threshold", 0.5, "memory_threshold", "sigma", "Memory insertion threshold"),
        ),
        diagnostics=DIAGNOSTICS,
        demo_train_steps=600,
    )
    config_class = NeuroKalmanConfig
    default_train_steps = 700

    def __init__(self, config: NeuroKalmanConfig) -> None:
        super().__init__(config)
        c = config
        if c.gain not in GAIN_MODES:
            raise CheckpointError(f"neurokalman: gain must be one of {GAIN_MODES}, not {c.gain!r}")
        if not 0.0 <= c.gain_value <= 1.0:
            raise CheckpointError(f"neurokalman: gain_value must lie in [0, 1], not {c.gain_value}")
        if c.memory_size < 0:
            raise CheckpointError("neurokalman: memory_size must be >= 0")
        self.views_enc = ViewEncoder(c.n_views, c.feature_dim, c.view_dim, c.visual_dim)
        self.text_enc = BagOfWords(len(c.vocab), c.text_embed, c.text_dim)
        self.hint_enc = HintEmbedding(c.hint_dim)
        n_ctx = c.text_dim + c.hint_dim + POSE_FEATURES
        # Update block: memory-augmented visual input + instruction + position + hint.
        self.measure = mlp([2 * c.visual_dim + n_ctx, c.hidden, c.hidden], last_act=True)
        self.r_head = nn.Linear(c.hidden, c.d)
        self.sigma_head = nn.Linear(c.hidden, 1)
        # Prediction block.
        self.h0 = nn.Linear(c.d, c.gru_hidden)
        self.prior_gru = nn.GRUCell(c.d + 3, c.gru_hidden)
        self.prior_mlp = mlp([c.gru_hidden, c.d, c.d])
        # Kalman correction.
        self.phi = mlp([1, c.d, c.d])
        self.gain_net = nn.Linear(2 * c.d, c.d)
        # Heads on the belief.
        self.wp_head = mlp([c.d, c.hidden, c.k * 3])
        self.stop_head = mlp([c.d, c.hidden // 2, 1])

    # -- state
    def init_state(self, context: EpisodeContext) -> State:
        c = self.config
        ep = self.episode_inputs(context)
        b, dev = len(context), self.device
        ep["text"] = self.text_enc(ep["tokens"], ep["token_mask"], ep["angle"])
        ep["z"] = torch.zeros(b, c.d, device=dev)
        ep["h"] = torch.zeros(b, c.gru_hidden, device=dev)
        ep["memory"] = torch.zeros(b, c.memory_size, c.visual_dim, device=dev)
        ep["memory_count"] = torch.zeros(b, dtype=torch.long, device=dev)
        ep["started"] = torch.zeros(b, dtype=torch.bool, device=dev)
        return ep

    # -- pieces (public so tests can probe the filter's semantics)
    def retrieve(self, f: torch.Tensor, memory: torch.Tensor, count: torch.Tensor) -> torch.Tensor:
        """Nadaraya-Watson retrieval z_evi (B, d_f) over the valid bank entries."""
        m = memory.shape[1]
        if m == 0:
            return torch.zeros_like(f)
        valid = torch.arange(m, device=f.device)[None, :] < count.clamp(max=m)[:, None]
        scores = (memory @ f[:, :, None]).squeeze(-1) / math.sqrt(f.shape[-1])
        scores = scores.masked_fill(~valid, float("-inf"))
        has = valid.any(1)
        # Rows with an empty bank would be all -inf; give them finite scores, then zero them.
        scores = torch.where(has[:, None], scores, torch.zeros_like(scores))
        alpha = torch.softmax(scores, dim=1) * has[:, None]
        return (alpha[:, None, :] @ memory).squeeze(1)

    def gain(self, r: torch.Tensor, z_prior: torch.Tensor, sigma: torch.Tensor) -> torch.Tensor:
        """K_t in (0, 1)^d (or the fixed ablation value)."""
        if self.config.gain == "fixed":
            return torch.full_like(r, self.config.gain_value)
        x = torch.cat([r - z_prior, self.phi(sigma[:, None])], dim=-1)
        return torch.sigmoid(self.gain_net(x))

    @staticmethod
    def correct(z_prior: torch.Tensor, r: torch.Tensor, k: torch.Tensor) -> torch.Tensor:
        """Posterior z = z~ + K * (r - z~)."""
        return z_prior + k * (r - z_prior)

    def insert(
        self, memory: torch.Tensor, count: torch.Tensor, f: torch.Tensor, mask: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Append f to each row's ring buffer where ``mask``; keeps the last M entries.

        Entries are fixed snapshots (the paper's k_i = v_i "fixed visual features"): they are
        stored detached, so gradients reach the view encoder through the query f_t only.
        """
        m = memory.shape[1]
        if m == 0 or not bool(mask.any()):
            return memory, count
        f = f.detach()
        slot = torch.remainder(count, m)
        hit = (torch.arange(m, device=f.device)[None, :] == slot[:, None]) & mask[:, None]
        memory = torch.where(hit[..., None], f[:, None, :], memory)
        return memory, count + mask.long()

    def _measure_pre(self, f: torch.Tensor, ctx: torch.Tensor) -> torch.Tensor:
        """First measurement layer on [f, 0, ctx]; the retrieved z_evi is added per step.

        Split this way the observation part runs over all steps at once in training.
        """
        lin = self.measure[0]
        dv = self.config.visual_dim
        w_f, w_c = lin.weight[:, :dv], lin.weight[:, 2 * dv :]
        return f @ w_f.T + ctx @ w_c.T + lin.bias

    def _cell(
        self,
        pre: torch.Tensor,
        f: torch.Tensor,
        w_prev: torch.Tensor,
        state: State,
        active: torch.Tensor | None,
    ) -> tuple[dict[str, torch.Tensor], State]:
        c = self.config
        mem, count, started = state["memory"], state["memory_count"], state["started"]
        z_evi = self.retrieve(f, mem, count)
        w_e = self.measure[0].weight[:, c.visual_dim : 2 * c.visual_dim]
        hm = self.measure[2:](torch.relu(pre + z_evi @ w_e.T))
        r = self.r_head(hm)
        sigma = torch.sigmoid(self.sigma_head(hm)).squeeze(-1)
        any_started, all_started = bool(started.any()), bool(started.all())
        ones = torch.ones_like(r)
        # t = 0: z_0 = r_0, h_0 = tanh(MLP(z_0)); no prior step yet.
        if not any_started:
            h, z_prior, k, z = torch.tanh(self.h0(r)), r, ones, r
        else:
            x = torch.cat([state["z"], w_prev / c.wp_scale], dim=-1)
            h = self.prior_gru(x, state["h"])
            z_prior = self.prior_mlp(h)
            k = self.gain(r, z_prior, sigma)
            z = self.correct(z_prior, r, k)
            if not all_started:
                s = started[:, None]
                h = torch.where(s, h, torch.tanh(self.h0(r)))
                z_prior = torch.where(s, z_prior, r)
                k = torch.where(s, k, ones)
                z = torch.where(s, z, r)
        insert = sigma > c.memory_threshold
        if active is not None:
            insert = insert & active
        new_mem, new_count = self.insert(mem, count, f, insert)
        new = dict(state)
        new["z"] = masked_update(active, z, state["z"])
        new["h"] = masked_update(active, h, state["h"])
        new["memory"] = new_mem
        new["memory_count"] = new_count
        new["started"] = masked_update(active, torch.ones_like(started), started)
        out = {
            "z": z,
            "z_prior": z_prior,
            "r": r,
            "gain_mean": k.mean(-1),
            "sigma": sigma,
            "memory_size": new_count.clamp(max=c.memory_size).float(),
            "innovation_norm": (r - z_prior).norm(dim=-1),
        }
        return out, new

    def _context(self, hint, position, yaw, prev_wp, state: State, lead) -> torch.Tensor:
        c = self.config
        pose = pose_features(
            position,
            yaw,
            prev_wp,
            state["start_position"],
            state["start_yaw"],
            state["angle"],
            c.pos_scale,
            c.wp_scale,
        )
        text = state["text"]
        if len(lead) == 2:
            text = text[:, None].expand(*lead, text.shape[-1])
        return torch.cat([text, self.hint_enc(hint), pose], dim=-1)

    def _decode(self, z: torch.Tensor) -> torch.Tensor:
        return self.wp_head(z).view(*z.shape[:-1], self.config.k, 3) * self.config.wp_scale

    def step(self, obs: Observation, state: State) -> tuple[Action, State, dict[str, torch.Tensor]]:
        dev = self.device
        lead = (obs.position.shape[0],)
        f = self.views_enc(None if obs.views is None else obs.views.to(dev), lead)
        ctx = self._context(
            obs.hint.to(dev),
            obs.position.to(dev),
            obs.yaw.to(dev),
            obs.prev_waypoint.to(dev),
            state,
            lead,
        )
        active = None if obs.active is None else obs.active.to(dev)
        pre = self._measure_pre(f, ctx)
        out, state = self._cell(pre, f, obs.prev_waypoint.to(dev).float(), state, active)
        action = Action(self._decode(out["z"]), self.stop_head(out["z"]).squeeze(-1))
        diag = {k: out[k] for k in DIAGNOSTICS}
        return action, state, diag

    def forward_sequence(self, batch: SequenceBatch) -> SequenceOutput:
        self._check_batch(batch)
        state = self.init_state(batch.context)
        lead = tuple(batch.position.shape[:2])
        f_all = self.views_enc(batch.views, lead)
        ctx_all = self._context(
            batch.hint, batch.position, batch.yaw, batch.prev_waypoint, state, lead
        )
        w_all = batch.prev_waypoint.float()
        pre_all = self._measure_pre(f_all, ctx_all)
        keys = ("z", "z_prior", "r", "gain_mean", "sigma", "memory_size", "innovation_norm")
        acc: dict[str, list[torch.Tensor]] = {k: [] for k in keys}
        for t in range(lead[1]):
            out, state = self._cell(
                pre_all[:, t], f_all[:, t], w_all[:, t], state, batch.mask[:, t]
            )
            for key in keys:
                acc[key].append(out[key])
        st = {k: torch.stack(v, dim=1) for k, v in acc.items()}
        return SequenceOutput(
            waypoints=self._decode(st["z"]),
            stop_logit=self.stop_head(st["z"]).squeeze(-1),
            aux={
                "prior_waypoints": self._decode(st["z_prior"]),
                "measurement_waypoints": self._decode(st["r"]),
            },
            diag={k: st[k] for k in DIAGNOSTICS},
        )
