"""NeuroKalman's episodic memory bank: retrieval, insertion (a batched ring buffer of
detached snapshots), and the training pass that fixes which earlier step fills each slot.

The model's ``retrieve`` / ``insert`` (one decision) and ``forward_sequence`` (all steps at
once) call these; see :mod:`nkbench.models.neurokalman` for the filter they serve.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from nkbench.models.neurokalman_config import NeuroKalmanConfig


def retrieve(f: torch.Tensor, memory: torch.Tensor, count: torch.Tensor) -> torch.Tensor:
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


def insert(
    memory: torch.Tensor, count: torch.Tensor, f: torch.Tensor, mask: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Append f to each row's ring buffer where ``mask``; keeps the last M entries.

    Entries are fixed snapshots (the paper's k_i = v_i "fixed visual features"): they are
    stored detached, so gradients reach the view encoder through the query f_t only.
    """
    m = memory.shape[1]
    if m == 0 or not bool(mask.any()):
        return memory, count
    # The inserting rows' slots overwritten: the same values as a masked select over the
    # whole bank. States are consumed by ``step``: under inference mode (closed loop)
    # the bank is written in place; otherwise a copy is (autograd may hold the old bank).
    rows = mask.nonzero().squeeze(1)
    if not torch.is_inference_mode_enabled():
        memory = memory.clone()
    memory[rows, torch.remainder(count[rows], m)] = f.detach()[rows]
    return memory, count + mask.long()


def memory_sources(
    measure: nn.Sequential,
    sigma_head: nn.Linear,
    config: NeuroKalmanConfig,
    pre_all: torch.Tensor,
    f_all: torch.Tensor,
    mask: torch.Tensor,
    active_rows: list[int] | None = None,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Which step's f fills each memory slot before each step: NeuroKalman's measurement
    (``measure``, ``sigma_head``) run once without gradients.

    The bank holds detached snapshots and an insertion depends on sigma only through a
    threshold, so no gradient flows through the bank's contents: running the measurement
    once without autograd fixes them. Returns the source step of each slot (B, T, M; -1 =
    empty), the bank count before each step (B, T) and after it (B, T). ``active_rows``:
    rows sorted by length with prefix masks, step t touches only its first n_t rows.
    """
    c = config
    b, t = mask.shape
    m = c.memory_size
    dev = f_all.device
    src = torch.full((b, t, m), -1, dtype=torch.long, device=dev)
    before = torch.zeros(b, t, dtype=torch.long, device=dev)
    after = torch.zeros(b, t, dtype=torch.long, device=dev)
    if m == 0:
        return src, before, after
    lin1, act1 = measure[2], measure[3]
    assert isinstance(lin1, nn.Linear) and isinstance(act1, nn.ReLU) and len(measure) == 4
    w_e = measure[0].weight[:, c.visual_dim : 2 * c.visual_dim]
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
        w_s, b_s = sigma_head.weight[0], sigma_head.bias[0]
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


def retrieve_all(f_all: torch.Tensor, src: torch.Tensor) -> torch.Tensor:
    """:func:`retrieve` for every step at once from the slots' source steps (B, T, d_f).

    The bank's entries are (detached) features of earlier steps of the same episode, so
    every query-entry product is an entry of the episode's Gram matrix f f^T: one
    batched product per batch instead of gathering a (B, T, M, d_f) bank; the softmax
    weights go back onto their source steps for a second product.
    """
    b, t, dv = f_all.shape
    m = src.shape[-1]
    if m == 0:
        return torch.zeros_like(f_all)
    f_bank = f_all.detach()
    valid = src >= 0  # the slots filled before the step (count.clamp(max=M) of them)
    slot_src = src.clamp(min=0)
    scores = torch.bmm(f_all, f_bank.transpose(1, 2)).gather(2, slot_src) / math.sqrt(dv)
    # retrieve(): softmax over the valid entries, zero where the bank is empty.
    scores = scores.masked_fill(~valid, float("-inf"))
    has = valid.any(-1, keepdim=True)
    scores = torch.where(has, scores, torch.zeros_like(scores))
    alpha = torch.softmax(scores, dim=-1) * has
    # A step's bank holds distinct earlier steps, so each weight lands on its own source.
    weights = f_all.new_zeros(b, t, t).scatter_add(2, slot_src, alpha)
    return torch.bmm(weights, f_bank)
