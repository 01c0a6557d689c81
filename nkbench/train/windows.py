"""The batches training draws: a batch's rows with a random ``window``-step crop of each
episode, as one gather per tensor (:func:`draw_batch`), and the reference crop after
``take_rows`` (``_window``) that tests and benchmarks compare it with."""

from __future__ import annotations

import numpy as np
import torch

from nkbench.models import SequenceBatch
from nkbench.models.contract import select_context


def _window_starts(
    lengths: np.ndarray, t: int, window: int, rng: np.random.Generator
) -> np.ndarray | None:
    """Random start of each episode's ``window``-step crop (None: no crop); the one place the
    draw consumes ``rng``, so both draws below make the same draws."""
    if window <= 0 or t <= window:
        return None
    return np.array([rng.integers(0, max(int(n) - window, 0) + 1) for n in lengths])


def _window(batch: SequenceBatch, window: int, rng: np.random.Generator) -> SequenceBatch:
    """Random ``window``-step crop of each episode (episodes shorter than it stay whole).

    The reference draw (after ``take_rows``); training draws with :func:`draw_batch`."""
    t = batch.position.shape[1]
    start = _window_starts(batch.mask.sum(1).cpu().numpy(), t, window, rng)
    if start is None:
        return batch
    idx = torch.as_tensor(start[:, None] + np.arange(window)[None, :], device=batch.mask.device)
    idx = idx.clamp(max=t - 1)

    def g(x):
        if x is None:
            return None
        ix = idx.view(*idx.shape, *([1] * (x.dim() - 2))).expand(-1, -1, *x.shape[2:])
        return torch.gather(x, 1, ix)

    in_range = torch.as_tensor(start[:, None] + np.arange(window)[None, :] < t, device=idx.device)
    return SequenceBatch(
        views=g(batch.views),
        position=g(batch.position),
        yaw=g(batch.yaw),
        hint=g(batch.hint),
        prev_waypoint=g(batch.prev_waypoint),
        mask=g(batch.mask) & in_range,
        context=batch.context,
        lookahead=g(batch.lookahead),
        stop=g(batch.stop),
    )


def draw_batch(
    full: SequenceBatch,
    rows: list[int],
    window: int,
    rng: np.random.Generator,
    hint: torch.Tensor | None = None,
) -> SequenceBatch:
    """``_window(take_rows(full, rows), window, rng)`` (with ``hint`` (B, >= T) replacing the
    rows' hints) as one gather per tensor of the steps it keeps: the same values and the
    same draws from ``rng``, without copying the rows' whole padded episodes first."""
    dev = full.mask.device
    r = torch.as_tensor(rows, dtype=torch.long, device=dev)
    t_all = full.mask.shape[1]
    lengths = full.mask.index_select(0, r).sum(1)
    t = max(int(lengths.max()) if len(rows) else 0, 1)  # take_rows' trim
    start = _window_starts(lengths.cpu().numpy(), t, window, rng)
    if start is None:
        steps = torch.arange(t, device=dev).expand(len(rows), t)
        in_range = None
    else:
        ix = start[:, None] + np.arange(window)[None, :]
        steps = torch.as_tensor(ix, device=dev).clamp(max=t - 1)
        in_range = torch.as_tensor(ix < t, device=dev)
    flat = (r[:, None] * t_all + steps).reshape(-1)
    shape = tuple(steps.shape)

    def g(x):
        if x is None:
            return None
        return x.reshape(-1, *x.shape[2:]).index_select(0, flat).view(*shape, *x.shape[2:])

    mask = g(full.mask)
    hints = g(full.hint) if hint is None else torch.gather(hint[:, :t].to(dev), 1, steps)
    return SequenceBatch(
        views=g(full.views),
        position=g(full.position),
        yaw=g(full.yaw),
        hint=hints,
        prev_waypoint=g(full.prev_waypoint),
        mask=mask if in_range is None else mask & in_range,
        context=select_context(full.context, list(rows)),
        lookahead=g(full.lookahead),
        stop=g(full.stop),
    )
