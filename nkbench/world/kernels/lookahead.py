"""The assistant's reference look-ahead per row (numba; see :mod:`nkbench.world.kernels`)."""

from __future__ import annotations

import math

import numpy as np

from nkbench.world.jit_cache import configure

configure()  # the cache folder, before the decorators below pick it
from numba import njit  # noqa: E402


@njit(cache=True, nogil=True)
def look_ahead_rows(
    px: np.ndarray,
    py: np.ndarray,
    x: np.ndarray,
    y: np.ndarray,
    width: int,
    lengths: np.ndarray,
    chunk: int,
    ccx: np.ndarray,
    ccy: np.ndarray,
    rad: np.ndarray,
    chunk_valid: np.ndarray,
    look_m: float,
    out: np.ndarray,
) -> None:
    """Per row: the first reference point at or after the nearest (xy, lowest index on ties)
    farther than ``look_m`` (xy), else the last point.

    Points of row ``r`` are ``x/y[r * width + j]`` for ``j < lengths[r]``; chunks of ``chunk``
    points have bounding circles (``ccx``, ``ccy``, ``rad``) that lower-bound the distance
    to their points, so only chunks that can hold the nearest point are measured: the
    result is the full scan's. Distances are ``hypot`` of the coordinate differences.
    """
    nc = ccx.shape[1]
    lb = np.empty(nc)
    for r in range(len(px)):
        base = r * width
        n = lengths[r]
        c0 = 0
        for c in range(nc):
            if chunk_valid[r, c]:
                dx = ccx[r, c] - px[r]
                dy = ccy[r, c] - py[r]
                lb[c] = math.sqrt(dx * dx + dy * dy) - rad[r, c]
            else:
                lb[c] = np.inf
            if lb[c] < lb[c0]:
                c0 = c
        best = np.inf
        idx = n
        for i in range(nc + 1):
            c = c0 if i == 0 else i - 1
            if i > 0 and (c == c0 or not lb[c] <= best):
                continue
            for j in range(c * chunk, min((c + 1) * chunk, n)):
                d = math.hypot(x[base + j] - px[r], y[base + j] - py[r])
                if d < best or (d == best and j < idx):
                    best = d
                    idx = j
        tgt = n - 1
        for j in range(idx, n):
            if math.hypot(x[base + j] - px[r], y[base + j] - py[r]) > look_m:
                tgt = j
                break
        out[r] = tgt
