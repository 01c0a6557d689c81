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

from itertools import islice

import torch
import torch.nn.functional as F
from torch import nn

from nkbench.errors import CheckpointError
from nkbench.model_card import Ablation, Costs, ModelCard
from nkbench.models import neurokalman_memory as memory_bank
from nkbench.models.base import (
    MODELS,
    Action,
    EpisodeContext,
    Observation,
    RealSteps,
    SequenceBatch,
    SequenceOutput,
    State,
)
from nkbench.models.core import NavModule
from nkbench.models.encoders import (
    POSE_FEATURES,
    BagOfWords,
    HintEmbedding,
    ViewEncoder,
    masked_update,
    mlp,
    pose_features,
)
from nkbench.models.neurokalman_config import (
    DIAGNOSTICS,
    GAIN_MODES,
    SIGMA_LOSSES,
    NeuroKalmanConfig,
)
from nkbench.models.neurokalman_prior import PriorRecursion
from nkbench.models.recurrence import PackedSteps, pack_steps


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
            Ablation("sigma_loss", "none", "sigma_loss", "sigma loss", "What sigma is trained on"),
            Ablation(
                "test_gain", None, "test_gain", "K at test", "Gain fixed at test (same weights)"
            ),
        ),
        test_options=("test_gain",),
        diagnostics=DIAGNOSTICS,
        costs=Costs(0.0029, 0.006, 0.0025),
        demo_train_steps=300,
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
        if c.sigma_loss not in SIGMA_LOSSES:
            raise CheckpointError(
                f"neurokalman: sigma_loss must be one of {SIGMA_LOSSES}, not {c.sigma_loss!r}"
            )
        if c.sigma_radius_m <= 0 or c.sigma_weight < 0:
            raise CheckpointError("neurokalman: sigma_radius_m must be > 0, sigma_weight >= 0")
        if c.test_gain is not None and not 0.0 <= c.test_gain <= 1.0:
            raise CheckpointError(f"neurokalman: test_gain must lie in [0, 1], not {c.test_gain}")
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
        return memory_bank.retrieve(f, memory, count)

    def gain(self, r: torch.Tensor, z_prior: torch.Tensor, sigma: torch.Tensor) -> torch.Tensor:
        """K_t in (0, 1)^d (or the fixed ablation value, or the fixed test-time gain)."""
        if self.config.test_gain is not None:
            return torch.full_like(r, float(self.config.test_gain))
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
        """Append f to each row's ring buffer where ``mask``; keeps the last M entries (see
        :func:`nkbench.models.neurokalman_memory.insert`)."""
        return memory_bank.insert(memory, count, f, mask)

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
        hm = torch.relu(pre + z_evi @ w_e.T)
        for layer in islice(self.measure, 2, None):  # measure[2:] without a new Sequential
            hm = layer(hm)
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
            "memory_insert": (new_count > count).float(),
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
        """One decision. Consumes ``state`` (under inference mode its memory bank is written
        in place): go on with the returned state."""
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
        """All steps of a batch with the per-step work of the recursion only.

        Views, context, memory retrieval, the measurement network, the gain's sigma branch and
        the heads run over all (B, T) at once; the loop keeps what depends on the previous
        belief: the prior GRU and MLP, the gain on the innovation and the correction. The
        outputs equal ``forward_sequence_reference`` within float rounding (tests).
        """
        self._check_batch(batch)
        c = self.config
        state = self.init_state(batch.context)
        lead = tuple(batch.position.shape[:2])
        b, t = lead
        mask = batch.mask
        f_all = self.views_enc(batch.views, lead)
        ctx_all = self._context(
            batch.hint, batch.position, batch.yaw, batch.prev_waypoint, state, lead
        )
        pre_all = self._measure_pre(f_all, ctx_all)
        # Batches are built with prefix masks (each episode active from t = 0 until it ends).
        # Then rows sorted by length let step t work on its n_t still-active rows only; a
        # finished episode's later outputs are masked out wherever they are used.
        steps = pack_steps(mask)
        if not steps.dense:
            order = steps.order
            active_rows = list(steps.sizes) + [0] * (t - len(steps.sizes))
            src_p, before_p, after_p = memory_bank.memory_sources(
                self.measure,
                self.sigma_head,
                c,
                pre_all.index_select(0, order),
                f_all.index_select(0, order),
                mask.index_select(0, order),
                active_rows,
            )
            inv = torch.argsort(order)
            src, count_after = src_p.index_select(0, inv), after_p.index_select(0, inv)
            count_before = before_p.index_select(0, inv)
        else:
            src, count_before, count_after = memory_bank.memory_sources(
                self.measure, self.sigma_head, c, pre_all, f_all, mask
            )
        z_evi = memory_bank.retrieve_all(f_all, src)
        x_w = batch.prev_waypoint.float() / c.wp_scale
        # From here on nothing looks across steps but the recursion: with prefix masks it
        # all runs on the packed real steps (N rows) and comes back to (B, T) at the end.
        if steps.dense:
            rows, unpack = (pre_all, z_evi, x_w), lambda x: x
        else:
            rows, unpack = tuple(steps.pick(x) for x in (pre_all, z_evi, x_w)), steps.unpack
        pre, z_evi, x_w = rows
        w_e = self.measure[0].weight[:, c.visual_dim : 2 * c.visual_dim]
        hm = self.measure[2:](torch.relu(pre + z_evi @ w_e.T))
        r = self.r_head(hm)
        sigma_logit = self.sigma_head(hm).squeeze(-1)
        sigma = torch.sigmoid(sigma_logit)
        if self._fixed_gain() is None:
            # gain_net([innovation, phi(sigma)]) = W_i innovation + (W_p phi(sigma) + b).
            gain_pre = self.phi(sigma[..., None]) @ self.gain_net.weight[:, c.d :].T
            gain_pre = gain_pre + self.gain_net.bias
        else:
            gain_pre = None
        if steps.dense:
            h_init = torch.tanh(self.h0(r))  # h_0 of an episode starting at each step
            z, prior, k = self._prior_masked(r, h_init, gain_pre, x_w, mask)
        else:
            z, prior, k = self._prior_sorted(r, gain_pre, x_w, steps)
        # One decoder call for the posterior, prior and measurement beliefs.
        wp_z, wp_prior, wp_r = self._decode(torch.stack([z, prior, r])).unbind(0)
        stop = self.stop_head(z).squeeze(-1)
        extra = {}
        if c.sigma_loss == "calibration" and self.training and batch.lookahead is not None:
            extra["extra_loss"] = self._sigma_calibration(sigma_logit, wp_r, batch, steps)
        real = None
        if not steps.dense:
            aux_real = {"prior_waypoints": wp_prior, "measurement_waypoints": wp_r}
            real = RealSteps(steps.index, wp_z, stop, aux_real)
        return SequenceOutput(
            waypoints=unpack(wp_z),
            stop_logit=unpack(stop),
            real=real,
            aux={
                "prior_waypoints": unpack(wp_prior),
                "measurement_waypoints": unpack(wp_r),
                **extra,
            },
            diag={
                "gain_mean": unpack(k.mean(-1)),
                "sigma": unpack(sigma),
                "memory_size": count_after.clamp(max=c.memory_size).float(),
                "memory_insert": (count_after > count_before).float(),
                "innovation_norm": unpack((r - prior).norm(dim=-1)),
            },
        )

    def _fixed_gain(self) -> float | None:
        """The gain's fixed value (the test-time gain, then the ablation), None if learnt."""
        c = self.config
        if c.test_gain is not None:
            return float(c.test_gain)
        return float(c.gain_value) if c.gain == "fixed" else None

    def _sigma_calibration(self, sigma_logit, wp_r, batch: SequenceBatch, steps) -> torch.Tensor:
        """``sigma_weight`` x BCE(sigma, the measurement's waypoints within ``sigma_radius_m``
        of the label) over the real steps; the target is a fixed label (no gradient into r)."""
        c = self.config
        if steps.dense:
            m = batch.mask
            err = (wp_r - batch.lookahead).norm(dim=-1).mean(-1)[m]
            logit = sigma_logit[m]
        else:
            flat = batch.lookahead.reshape(-1, *batch.lookahead.shape[2:])
            err = (wp_r - flat.index_select(0, steps.index)).norm(dim=-1).mean(-1)
            logit = sigma_logit
        good = (err.detach() <= c.sigma_radius_m).float()
        return c.sigma_weight * F.binary_cross_entropy_with_logits(logit, good)

    def _prior_step(self, z_state, h_state, x_w, r, gain_pre, w_i_t):
        """One step of the recursion: prior GRU + MLP, gain on the innovation, correction.

        ``w_i_t``: the innovation part of the gain weights, transposed once per forward.
        """
        h = self.prior_gru(torch.cat([z_state, x_w], dim=-1), h_state)
        z_prior = self.prior_mlp(h)
        innov = r - z_prior
        if gain_pre is not None:
            k = torch.sigmoid(torch.addmm(gain_pre, innov, w_i_t))
        else:
            k = torch.full_like(r, self._fixed_gain() or 0.0)
        return h, z_prior, k, torch.addcmul(z_prior, k, innov)

    @staticmethod
    def _steps(x: torch.Tensor) -> tuple[torch.Tensor, ...]:
        # One unbind (one backward node) instead of a slice per step and input.
        return x.unbind(1)

    def _prior_sorted(self, r_p, gain_pre, x_w, steps: PackedSteps):
        """The recursion over packed steps (rows sorted by length, step t on its first n_t
        rows) through ``PriorRecursion``: packed (N, d) inputs and outputs.

        Step 0: every row starts, z_0 = r_0 and h_0 = tanh(MLP(r_0)), gain 1.
        """
        c = self.config
        d, n0 = c.d, steps.sizes[0]
        z0 = r_p[:n0]
        zs, priors, gains = [z0], [z0], [torch.ones_like(z0)]
        if len(steps.sizes) > 1:
            gru, l1, l2 = self.prior_gru, self.prior_mlp[0], self.prior_mlp[2]
            assert isinstance(l1, nn.Linear) and isinstance(l2, nn.Linear)
            gx = F.linear(x_w[n0:], gru.weight_ih[:, d:], gru.bias_ih)
            learnable = gain_pre is not None
            z, z_prior, k = PriorRecursion.apply(
                r_p[n0:],
                gx,
                gain_pre[n0:] if learnable else None,
                z0,
                torch.tanh(self.h0(z0)),
                gru.weight_ih[:, :d],
                gru.weight_hh,
                gru.bias_hh,
                l1.weight,
                l1.bias,
                l2.weight,
                l2.bias,
                self.gain_net.weight[:, :d] if learnable else None,
                steps.sizes[1:],
                float(c.gain_value if self._fixed_gain() is None else self._fixed_gain()),
            )
            zs.append(z)
            priors.append(z_prior)
            gains.append(k)
        return torch.cat(zs), torch.cat(priors), torch.cat(gains)

    def _prior_masked(self, r_all, h_init, gain_pre, x_w, mask):
        """The recursion for any masks: all rows every step, inactive rows frozen."""
        b, t, d = r_all.shape
        started = torch.zeros_like(mask)
        started[:, 1:] = torch.cummax(mask.long(), dim=1).values[:, :-1].bool()
        flags = torch.stack([started.any(0), started.all(0), mask.all(0)], 1).tolist()
        r_s, h_s, x_s = (self._steps(x) for x in (r_all, h_init, x_w))
        g_s = None if gain_pre is None else self._steps(gain_pre)
        w_i_t = self.gain_net.weight[:, :d].T
        z_state = r_all.new_zeros(b, d)
        h_state = r_all.new_zeros(b, self.config.gru_hidden)
        zs, priors, gains = [], [], []
        for i in range(t):
            any_started, all_started, all_active = flags[i]
            r = r_s[i]
            if not any_started:
                h, z_prior, k, z = h_s[i], r, torch.ones_like(r), r
            else:
                g = None if g_s is None else g_s[i]
                h, z_prior, k, z = self._prior_step(z_state, h_state, x_s[i], r, g, w_i_t)
                if not all_started:
                    s = started[:, i, None]
                    h = torch.where(s, h, h_s[i])
                    z_prior = torch.where(s, z_prior, r)
                    k = torch.where(s, k, torch.ones_like(k))
                    z = torch.where(s, z, r)
            zs.append(z)
            priors.append(z_prior)
            gains.append(k)
            if all_active:
                z_state, h_state = z, h
            else:
                a = mask[:, i, None]
                z_state = torch.where(a, z, z_state)
                h_state = torch.where(a, h, h_state)
        return torch.stack(zs, 1), torch.stack(priors, 1), torch.stack(gains, 1)

    def forward_sequence_reference(self, batch: SequenceBatch) -> SequenceOutput:
        """``forward_sequence`` one ``_cell`` per step, as ``step`` runs (the tests' oracle)."""
        self._check_batch(batch)
        state = self.init_state(batch.context)
        lead = tuple(batch.position.shape[:2])
        f_all = self.views_enc(batch.views, lead)
        ctx_all = self._context(
            batch.hint, batch.position, batch.yaw, batch.prev_waypoint, state, lead
        )
        w_all = batch.prev_waypoint.float()
        pre_all = self._measure_pre(f_all, ctx_all)
        keys = ("z", "z_prior", "r", *DIAGNOSTICS)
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
