"""Teacher-forced sequences as packed steps, and a GRU through them with a hand-written backward.

Training batches pad episodes of 20 to 150 steps to the longest, so about 40% of a (B, T)
batch is padding. :func:`pack_steps` lists the real steps time major, rows sorted by length
(torch's ``PackedSequence`` layout): step t is a contiguous block of its n_t still-running
episodes, and anything without recurrence runs once over the real steps only.

On CPU, autograd through a GRU costs a dozen graph nodes per step, and torch's ``nn.GRU`` has
no fused CPU training kernel (oneDNN's covers the LSTM only). :func:`packed_gru` runs the
forward without a graph and saves what the backward needs; the backward walks the steps in
reverse with four tensor ops each, and the weight gradients are one matrix product over all
steps after the loop. Outputs and gradients equal ``nn.GRU``'s within float rounding (tests).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn


@dataclass(frozen=True)
class PackedSteps:
    """Where the real steps of a (B, T) batch lie, packed time major.

    Attributes:
        index: (N,) flat index ``row * T + t`` of each packed step in the (B, T) batch.
        episode: (N,) batch row of each packed step.
        step: (N,) its decision index t.
        order: (B,) batch rows by decreasing length (step t holds ``order[:n_t]``).
        sizes: n_t per step, non-increasing, zero-length steps dropped.
        shape: (B, T) of the batch.
        previous: (N,) each packed step's previous step (the same episode one step earlier)
            as an index into [the n_0 initial states, the N packed steps].
        dense: The mask had gaps, so every (B, T) step is packed (rows in batch order).
    """

    index: torch.Tensor
    episode: torch.Tensor
    step: torch.Tensor
    order: torch.Tensor
    sizes: tuple[int, ...]
    shape: tuple[int, int]
    previous: torch.Tensor
    dense: bool = False

    def pick(self, x: torch.Tensor | None) -> torch.Tensor | None:
        """The packed steps (N, ...) of a (B, T, ...) tensor (one gather, no copy of a
        trimmed, non-contiguous batch first)."""
        if x is None:
            return None
        if x.is_contiguous():  # the same rows; index_select's backward is an index_add
            return x.reshape(-1, *x.shape[2:]).index_select(0, self.index)
        return x[self.episode, self.step]

    def per_episode(self, x: torch.Tensor) -> torch.Tensor:
        """Each packed step's row of a per-episode (B, ...) tensor."""
        return x.index_select(0, self.episode)

    def unpack(self, x: torch.Tensor) -> torch.Tensor:
        """(B, T, ...) from packed (N, ...): zeros on the steps not packed."""
        b, t = self.shape
        out = x.new_zeros(b * t, *x.shape[1:]).index_copy(0, self.index, x)
        return out.view(b, t, *x.shape[1:])


def pack_steps(mask: torch.Tensor) -> PackedSteps:
    """Pack the real steps of ``mask`` (B, T); any other mask packs every step of every row.

    Batches are built with prefix masks (an episode runs from t = 0 until it ends), so a
    row's packed steps are exactly its real ones and the recurrence over them is the
    recurrence over the padded row up to its end. Masks with gaps keep all (B, T) steps.
    """
    b, t = mask.shape
    dev = mask.device
    prefix = bool(mask[:, 0].all()) and bool((mask[:, 1:] <= mask[:, :-1]).all())
    if prefix:
        lengths = mask.sum(1)
        order = torch.argsort(lengths, descending=True, stable=True)
        counts = (lengths[None, :] > torch.arange(t, device=dev)[:, None]).sum(1).tolist()
        sizes = tuple(int(n) for n in counts if n > 0)
    else:
        order = torch.arange(b, device=dev)
        sizes = (b,) * t
    index = torch.cat([order[:n] * t + i for i, n in enumerate(sizes)])
    episode, step = torch.div(index, t, rounding_mode="floor"), torch.remainder(index, t)
    previous = previous_steps(sizes, sizes[0] if sizes else 0, dev)
    return PackedSteps(index, episode, step, order, sizes, (b, t), previous, dense=not prefix)


def previous_steps(sizes: tuple[int, ...], n_init: int, device: torch.device) -> torch.Tensor:
    """For packed steps of ``sizes``, each one's previous step as an index into [``n_init``
    initial states, the packed steps]: row j of step 0 follows initial state j, row j of step
    i > 0 follows row j of step i - 1."""
    n_t = torch.tensor(sizes, dtype=torch.long, device=device)
    starts = torch.cumsum(n_t, 0) - n_t
    step = torch.repeat_interleave(torch.arange(len(sizes), device=device), n_t)
    pos = torch.arange(int(n_t.sum()), device=device) - starts[step]
    after = n_init + starts[(step - 1).clamp(min=0)] + pos
    return torch.where(step > 0, after, pos)


def gru_grad_coefficients(
    r: torch.Tensor, z: torch.Tensor, n: torch.Tensor, gh_n: torch.Tensor, h_prev: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-row factors turning d h into d pre-activation of a GRU cell's gates.

    The chain rule of h = n + z (h_prev - n), n = tanh(gi_n + r gh_n), r, z = sigmoid(gi + gh):
    n: (1 - z)(1 - n^2); z: (h_prev - n) z (1 - z); r: n's * gh_n r (1 - r); the hidden
    side's n gate is n's times r. Returns ``c_gh`` (rows, 3, hid) in gate order (r, z, n) and
    ``c_n``, the input side's n-gate factor (it lacks the hidden side's r).
    """
    one_z = 1 - z
    c_n = one_z * (1 - n * n)
    c_gh = n.new_empty(n.shape[0], 3, n.shape[1])
    torch.mul(c_n * gh_n, r * (1 - r), out=c_gh[:, 0])
    torch.mul((h_prev - n) * z, one_z, out=c_gh[:, 1])
    torch.mul(c_n, r, out=c_gh[:, 2])
    return c_gh, c_n


class _PackedGRU(torch.autograd.Function):
    """h = GRU(gi, h_prev) over packed steps, given gi = W_ih x + b_ih of every step."""

    @staticmethod
    def forward(ctx, gi, h0, w_hh, b_hh, steps):  # type: ignore[override]
        # gi (N, 3H) packed; h0 (n_0, H). Gates in torch's order r, z, n.
        hid = w_hh.shape[1]
        sizes = steps.sizes
        gi, h0 = gi.detach(), h0.detach()  # views of these would carry autograd metadata
        # One product per step gives [gi_rz + gh_rz, gh_n]: the input side of r and z and
        # both biases join the product's addend, prepared for all steps at once.
        acc = gi.new_empty(gi.shape[0], 3 * hid)  # filled in place: no temporaries
        torch.add(gi[:, : 2 * hid], b_hh[: 2 * hid], out=acc[:, : 2 * hid])
        acc[:, 2 * hid :] = b_hh[2 * hid :]
        n = gi[:, 2 * hid :].clone()
        hs = torch.empty_like(n)
        # Per-step views, made once (a split is one call for all steps).
        acc_s, rz_s, n_s, hs_s = (
            acc.split(sizes),
            acc[:, : 2 * hid].split(sizes),
            n.split(sizes),
            hs.split(sizes),
        )
        r_s, z_s, ghn_s = (acc[:, i * hid : (i + 1) * hid].split(sizes) for i in range(3))
        w_t = w_hh.t()
        h = h0
        for i, size in enumerate(sizes):
            if size != h.shape[0]:
                h = h[:size]
            torch.addmm(acc_s[i], h, w_t, out=acc_s[i])
            rz_s[i].sigmoid_()
            n_s[i].addcmul_(r_s[i], ghn_s[i]).tanh_()
            h = torch.lerp(n_s[i], h, z_s[i], out=hs_s[i])  # n + z (h - n)
        ctx.steps = steps
        ctx.save_for_backward(h0, w_hh, hs, acc, n)
        return hs

    @staticmethod
    def backward(ctx, d_hs):  # type: ignore[override]
        h0, w_hh, hs, acc, n = ctx.saved_tensors
        sizes = ctx.steps.sizes
        n_all, hid = hs.shape
        h_prev = torch.cat([h0, hs]).index_select(0, ctx.steps.previous)
        r, z, gh_n = acc[:, :hid], acc[:, hid : 2 * hid], acc[:, 2 * hid :]
        c_gh, c_n = gru_grad_coefficients(r, z, n, gh_n, h_prev)
        dh_all = d_hs.clone()  # + the gradient through the next step, added below
        d_gh = torch.empty_like(c_gh)
        d_h0 = torch.zeros_like(h0)
        dh_s, dh3_s = dh_all.split(sizes), dh_all[:, None, :].split(sizes)
        c_s, dg_s, dgf_s = (
            c_gh.split(sizes),
            d_gh.split(sizes),
            d_gh.view(n_all, 3 * hid).split(sizes),
        )
        z_s = z.split(sizes)
        for i in range(len(sizes) - 1, -1, -1):
            torch.mul(dh3_s[i], c_s[i], out=dg_s[i])
            # d h_prev += dh z + d_gh W_hh (rows past n_i ended at the previous step)
            prev = dh_s[i - 1] if i else d_h0
            if prev.shape[0] != sizes[i]:
                prev = prev[: sizes[i]]
            prev.addcmul_(dh_s[i], z_s[i])
            prev.addmm_(dgf_s[i], w_hh)
        d_gh2 = d_gh.view(n_all, 3 * hid)
        d_w_hh, d_b_hh = d_gh2.t() @ h_prev, d_gh2.sum(0)
        # d_gh becomes the input side's gradient in place (its n gate has no r): no copy.
        torch.mul(dh_all, c_n, out=d_gh[:, 2])
        return d_gh2, d_h0, d_w_hh, d_b_hh, None


def packed_gru(gru: nn.GRU, x: torch.Tensor, steps: PackedSteps, h0: torch.Tensor | None = None):
    """Outputs (N, H) of the one-layer ``gru`` over packed inputs ``x`` (N, I) of ``steps``,
    from ``h0`` (1, B, H) in batch order or zeros: ``gru``'s outputs on those steps."""
    gi = torch.nn.functional.linear(x, gru.weight_ih_l0, gru.bias_ih_l0)
    return packed_gru_gates(gru, gi, steps, h0)


def packed_gru_gates(
    gru: nn.GRU, gi: torch.Tensor, steps: PackedSteps, h0: torch.Tensor | None = None
) -> torch.Tensor:
    """:func:`packed_gru` given the input side of the gates, ``gi`` = W_ih x + b_ih (N, 3H)
    (callers that compute it another way: blocks of the input folded into other products)."""
    if gru.num_layers != 1 or gru.bidirectional or not gru.bias:
        raise ValueError("packed_gru: one unidirectional layer with biases only")
    n0 = steps.sizes[0] if steps.sizes else 0
    h = gi.new_zeros(n0, gru.hidden_size) if h0 is None else h0[0].index_select(0, steps.order[:n0])
    if not steps.sizes:
        return gi.new_zeros(0, gru.hidden_size)
    return _PackedGRU.apply(gi, h, gru.weight_hh_l0, gru.bias_hh_l0, steps)
