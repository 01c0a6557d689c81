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
        # A copy with the inserting rows' slots overwritten: the same values as a masked
        # select over the whole bank, at the cost of one copy.
        rows = mask.nonzero().squeeze(1)
        memory = memory.clone()
        memory[rows, torch.remainder(count[rows], m)] = f.detach()[rows]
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

    def _memory_pass(
        self,
        pre_all: torch.Tensor,
        f_all: torch.Tensor,
        mask: torch.Tensor,
        active_rows: list[int] | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Which step's f fills each memory slot before each step, without gradients.

        The bank holds detached snapshots and an insertion depends on sigma only through a
        threshold, so no gradient flows through the bank's contents: running the measurement
        once without autograd fixes them. Returns the source step of each slot (B, T, M; -1 =
        empty), the bank count before each step (B, T) and after it (B, T). ``active_rows``:
        rows sorted by length with prefix masks, step t touches only its first n_t rows.
        """
        c = self.config
        b, t = mask.shape
        m = c.memory_size
        dev = f_all.device
        src = torch.full((b, t, m), -1, dtype=torch.long, device=dev)
        before = torch.zeros(b, t, dtype=torch.long, device=dev)
        after = torch.zeros(b, t, dtype=torch.long, device=dev)
        if m == 0:
            return src, before, after
        lin1, act1 = self.measure[2], self.measure[3]
        assert isinstance(lin1, nn.Linear) and isinstance(act1, nn.ReLU) and len(self.measure) == 4
        w_e = self.measure[0].weight[:, c.visual_dim : 2 * c.visual_dim]
        slots = torch.arange(m, device=dev)[None, :]
        # sigmoid(x) > threshold  <=>  x > logit(threshold): the decision without the sigmoid.
        thr = c.memory_threshold
        logit_thr = math.inf if thr >= 1 else (-math.inf if thr <= 0 else math.log(thr / (1 - thr)))
        scale = 1.0 / math.sqrt(c.visual_dim)
        with torch.no_grad():
            f_d, pre_d = f_all.detach(), pre_all.detach()
            mem = torch.zeros(b, m, c.visual_dim, device=dev)
            cur = torch.full((b, m), -1, dtype=torch.long, device=dev)
            count = torch.zeros(b, dtype=torch.long, device=dev)
            w_s, b_s = self.sigma_head.weight[0], self.sigma_head.bias[0]
            for i in range(t):
                n = b if active_rows is None else active_rows[i]
                src[:, i] = cur
                before[:, i] = count
                if n == 0:
                    after[:, i] = count
                    continue
                f = f_d[:n, i]
                x = pre_d[:n, i]
                cn = count[:n]
                if i > 0 and bool((cn > 0).any()):
                    # retrieve(): softmax over the valid entries (rows with none get zero).
                    mn = mem[:n]
                    scores = torch.bmm(mn, f[:, :, None]).squeeze(-1) * scale
                    scores = scores.masked_fill(slots >= cn[:, None], -math.inf)
                    z_evi = torch.bmm(torch.softmax(scores, 1)[:, None, :], mn).squeeze(1)
                    z_evi = torch.where((cn > 0)[:, None], z_evi, 0.0)
                    x = torch.addmm(x, z_evi, w_e.T)
                hm = torch.relu(lin1(torch.relu(x)))
                insert = (torch.mv(hm, w_s) + b_s > logit_thr) & mask[:n, i]
                if bool(insert.any()):
                    hit = (slots == torch.remainder(cn, m)[:, None]) & insert[:, None]
                    mem[:n] = torch.where(hit[..., None], f[:, None, :], mem[:n])
                    cur[:n] = torch.where(hit, i, cur[:n])
                    count[:n] = cn + insert.long()
                after[:, i] = count
        return src, before, after

    def _retrieve_all(self, f_all: torch.Tensor, src: torch.Tensor) -> torch.Tensor:
        """``retrieve`` for every step at once from the slots' source steps (B, T, d_f)."""
        b, t, dv = f_all.shape
        m = src.shape[-1]
        if m == 0:
            return torch.zeros_like(f_all)
        flat = f_all.detach().reshape(b * t, dv)
        rows = (src.clamp(min=0) + torch.arange(b, device=src.device)[:, None, None] * t).reshape(
            -1
        )
        mem = flat.index_select(0, rows).reshape(b, t, m, dv)
        valid = src >= 0  # the slots filled before the step (count.clamp(max=M) of them)
        # retrieve() over (B, T) at once, with products and sums instead of tiny batched
        # matrix products: softmax over the valid entries, zero where the bank is empty.
        scores = (mem * f_all[:, :, None, :]).sum(-1) / math.sqrt(dv)
        scores = scores.masked_fill(~valid, float("-inf"))
        has = valid.any(-1, keepdim=True)
        scores = torch.where(has, scores, torch.zeros_like(scores))
        alpha = torch.softmax(scores, dim=-1) * has
        return (alpha[..., None] * mem).sum(-2)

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
        prefix = bool(mask[:, 0].all()) and bool((mask[:, 1:] <= mask[:, :-1]).all())
        order = active_rows = None
        if prefix:
            lengths = mask.sum(1)
            order = torch.argsort(lengths, descending=True, stable=True)
            lsorted = lengths[order]
            active_rows = lsorted[None, :] > torch.arange(t, device=mask.device)[:, None]
            active_rows = active_rows.sum(1).tolist()
            src_p, _before, after_p = self._memory_pass(
                pre_all.index_select(0, order),
                f_all.index_select(0, order),
                mask.index_select(0, order),
                active_rows,
            )
            inv = torch.argsort(order)
            src, count_after = src_p.index_select(0, inv), after_p.index_select(0, inv)
        else:
            src, _before, count_after = self._memory_pass(pre_all, f_all, mask)
        z_evi = self._retrieve_all(f_all, src)
        w_e = self.measure[0].weight[:, c.visual_dim : 2 * c.visual_dim]
        hm = self.measure[2:](torch.relu(pre_all + z_evi @ w_e.T))
        r_all = self.r_head(hm)
        sigma_all = torch.sigmoid(self.sigma_head(hm)).squeeze(-1)
        h_init = torch.tanh(self.h0(r_all))  # h_0 of an episode starting at each step
        if c.gain == "learnable":
            # gain_net([innovation, phi(sigma)]) = W_i innovation + (W_p phi(sigma) + b).
            gain_pre = self.phi(sigma_all[..., None]) @ self.gain_net.weight[:, c.d :].T
            gain_pre = gain_pre + self.gain_net.bias
        else:
            gain_pre = None
        x_w = batch.prev_waypoint.float() / c.wp_scale
        if prefix:
            assert order is not None and active_rows is not None
            z_all, prior_all, k_all = self._prior_sorted(
                r_all, h_init, gain_pre, x_w, order, active_rows
            )
        else:
            z_all, prior_all, k_all = self._prior_masked(r_all, h_init, gain_pre, x_w, mask)
        # One decoder call for the posterior, prior and measurement beliefs.
        wp_z, wp_prior, wp_r = self._decode(torch.stack([z_all, prior_all, r_all])).unbind(0)
        return SequenceOutput(
            waypoints=wp_z,
            stop_logit=self.stop_head(z_all).squeeze(-1),
            aux={"prior_waypoints": wp_prior, "measurement_waypoints": wp_r},
            diag={
                "gain_mean": k_all.mean(-1),
                "sigma": sigma_all,
                "memory_size": count_after.clamp(max=c.memory_size).float(),
                "innovation_norm": (r_all - prior_all).norm(dim=-1),
            },
        )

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
            k = torch.full_like(r, self.config.gain_value)
        return h, z_prior, k, torch.addcmul(z_prior, k, innov)

    @staticmethod
    def _steps(x: torch.Tensor) -> tuple[torch.Tensor, ...]:
        # One unbind (one backward node) instead of a slice per step and input.
        return x.unbind(1)

    def _prior_sorted(self, r_all, h_init, gain_pre, x_w, order, active_rows):
        """The recursion over rows sorted by length, step t on its first n_t rows only.

        Inputs are gathered once into per-step packed chunks and outputs scattered back to
        (B, T) in the original row order (zeros on padding): two gathers and one scatter per
        tensor instead of a slice per step.
        """
        b, t, d = r_all.shape
        sizes = [n for n in active_rows if n > 0]
        steps = len(sizes)
        idx = torch.cat([order[:n] * t + i for i, n in enumerate(sizes)])

        def packed(x):
            return x.reshape(b * t, x.shape[-1]).index_select(0, idx).split(sizes)

        r_p, x_p = packed(r_all), packed(x_w)
        g_p = None if gain_pre is None else packed(gain_pre)
        w_i_t = self.gain_net.weight[:, :d].T
        zs, priors, gains = [], [], []
        # Step 0: every row starts, z_0 = r_0 and h_0 = tanh(MLP(r_0)).
        z_state = r_p[0]
        h_state = h_init[:, 0].index_select(0, order)
        zs.append(z_state)
        priors.append(z_state)
        gains.append(torch.ones_like(z_state))
        for i in range(1, steps):
            n = sizes[i]
            if n != z_state.shape[0]:  # episodes ended: keep the still-active rows
                z_state, h_state = z_state[:n], h_state[:n]
            g = None if g_p is None else g_p[i]
            h_state, z_prior, k, z_state = self._prior_step(
                z_state, h_state, x_p[i], r_p[i], g, w_i_t
            )
            zs.append(z_state)
            priors.append(z_prior)
            gains.append(k)

        def scatter(parts):
            out = r_all.new_zeros(b * t, d)
            return out.index_copy(0, idx, torch.cat(parts)).view(b, t, d)

        return scatter(zs), scatter(priors), scatter(gains)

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
