"""Path similarity: exact DTW, nDTW and SDTW (Ilharco et al. 2019, google-research r4r).

DTW(P, R) is the exact dynamic-programming alignment cost with Euclidean point cost:
D[0, 0] = |p_0 - r_0|, D[i, j] = |p_i - r_j| + min(D[i-1, j], D[i, j-1], D[i-1, j-1]),
DTW = D[N-1, M-1] (metres). nDTW = exp(-DTW / (M * d_th)) with M = len(reference),
SDTW = success * nDTW. nDTW is in (0, 1], 1 exactly when every aligned pair coincides.

The DP runs row by row with the within-row dependency solved by a prefix-sum / running-min
identity (see :func:`dtw_batch`), so each row is a few vectorised numpy operations, batched
over many episodes at once, along the shorter sequence of each pair.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from numpy.typing import ArrayLike

NDTW_THRESHOLD_M = 20.0


def _points(x: ArrayLike) -> np.ndarray:
    p = np.asarray(x, dtype=np.float64)
    if p.ndim != 2 or p.shape[0] == 0:
        raise ValueError(f"expected a non-empty (N, dims) path, got shape {p.shape}")
    return p


def dtw_batch(
    paths: Sequence[ArrayLike], references: Sequence[ArrayLike], block_cells: int = 1 << 20
) -> np.ndarray:
    """Exact DTW (m) of many (path, reference) pairs at once.

    Row by row: with ``E[j] = c[i, j] + min(D[i-1, j], D[i-1, j-1])`` the within-row
    recurrence ``D[i, j] = min(E[j], c[i, j] + D[i, j-1])`` unrolls to
    ``D[i, j] = S[j] + min_{k <= j} (E[k] - S[k])`` with ``S`` the row's prefix sums of
    ``c``, i.e. one ``minimum.accumulate`` per row, batched over pairs. DTW is symmetric
    in its two sequences, so each pair's rows run over its SHORTER sequence (fewest
    sequential steps) and its columns over the longer one. Pairs are grouped by column
    count (little padding); inside a group they are sorted by row count, longest first, so
    the pairs still running at row ``i`` are a prefix of the group (slices, no gathers).
    The point costs and their prefix sums are computed for blocks of rows at once.

    Args:
        paths: B arrays (N_b, d).
        references: B arrays (M_b, d).
        block_cells: Cost-matrix cells computed per block (memory bound, not a result knob).

    Returns:
        (B,) DTW costs.
    """
    if len(paths) != len(references):
        raise ValueError("paths and references differ in number")
    b = len(paths)
    out = np.empty(b)
    if b == 0:
        return out
    ps = [_points(p) for p in paths]
    rs = [_points(r) for r in references]
    for p, r in zip(ps, rs, strict=True):
        if p.shape[1] != r.shape[1]:
            raise ValueError(f"path and reference dims differ: {p.shape} vs {r.shape}")
    # rows: the shorter sequence of each pair, cols: the longer one.
    rows_seq = [p if len(p) <= len(r) else r for p, r in zip(ps, rs, strict=True)]
    cols_seq = [r if len(p) <= len(r) else p for p, r in zip(ps, rs, strict=True)]
    n_cols = np.array([len(c) for c in cols_seq])
    order = np.argsort(n_cols, kind="stable")
    lo = 0
    while lo < b:
        # Greedy groups: columns within 1.5x of the group's narrowest pair.
        hi = lo + 1
        limit = 1.5 * n_cols[order[lo]] + 8
        while hi < b and n_cols[order[hi]] <= limit:
            hi += 1
        sel = order[lo:hi]
        out[sel] = _dtw_group([rows_seq[i] for i in sel], [cols_seq[i] for i in sel], block_cells)
        lo = hi
    return out


def _dtw_group(rows_seq: list[np.ndarray], cols_seq: list[np.ndarray], block_cells: int):
    # torch (float64, CPU) rather than numpy: its fused ``cdist`` and ``cummin`` are several
    # times faster than the equivalent chains of numpy passes, and exact just the same.
    g = len(rows_seq)
    dim = rows_seq[0].shape[1]
    n_len = np.array([len(p) for p in rows_seq])
    desc = np.argsort(-n_len, kind="stable")  # longest first: running pairs are a prefix
    n_len = n_len[desc]
    m_len = np.array([len(cols_seq[i]) for i in desc])
    n, m = int(n_len[0]), int(m_len.max())
    # Padding lies beyond each pair's own (N_b-1, M_b-1) cell: below it or to its right,
    # where neither recurrence can reach back.
    pp = np.zeros((g, n, dim))
    rr = np.zeros((g, m, dim))
    for k, i in enumerate(desc):
        pp[k, : n_len[k]] = rows_seq[i]
        rr[k, : m_len[k]] = cols_seq[i]
    pt, rt = torch.from_numpy(pp), torch.from_numpy(rr)
    # running[i]: pairs with more than i rows (a prefix, n_len is descending).
    running = np.searchsorted(-n_len, -np.arange(n), side="left")
    res = np.empty(g)
    prev = torch.empty((g, m), dtype=torch.float64)
    d = torch.empty((g, m), dtype=torch.float64)
    e = torch.empty((g, m), dtype=torch.float64)
    e_min = torch.empty((g, m), dtype=torch.float64)
    e_arg = torch.empty((g, m), dtype=torch.int64)
    nb = max(1, block_cells // max(g * m, 1))
    for i0 in range(0, n, nb):
        i1 = min(n, i0 + nb)
        kb = int(running[i0])
        # Costs |p_i - r_j| of the block (kb, rows, m), differences taken exactly.
        c = torch.cdist(pt[:kb, i0:i1], rt[:kb], compute_mode="donot_use_mm_for_euclid_dist")
        csum = torch.cumsum(c, dim=2)
        c -= csum  # c - S: the E[k] - S[k] offsets
        for i in range(i0, i1):
            k = int(running[i])
            li = i - i0
            dk = d[:k]
            if i == 0:
                dk.copy_(csum[:k, 0])
            else:
                pk, ek = prev[:k], e[:k]
                ek[:, 0] = pk[:, 0]
                torch.minimum(pk[:, 1:], pk[:, :-1], out=ek[:, 1:])
                ek += c[:k, li]
                vals, _ = torch.cummin(ek, dim=1, out=(e_min[:k], e_arg[:k]))
                torch.add(csum[:k, li], vals, out=dk)
            k_next = int(running[i + 1]) if i + 1 < n else 0
            if k_next < k:  # pairs whose last row is i
                fin = np.arange(k_next, k)
                res[fin] = d.numpy()[fin, m_len[fin] - 1]
            prev, d = d, prev
    out = np.empty(g)
    out[desc] = res
    return out


def dtw(path: ArrayLike, reference: ArrayLike) -> float:
    """Exact DTW cost (m) between an (N, d) path and an (M, d) reference (Euclidean cost)."""
    return float(dtw_batch([path], [reference])[0])


def ndtw(path: ArrayLike, reference: ArrayLike, threshold: float = NDTW_THRESHOLD_M) -> float:
    """Normalised DTW in (0, 1]: exp(-DTW / (len(reference) * threshold)).

    >>> round(ndtw([[0, 0], [1, 0], [2, 0], [3, 0]], [[0, 0], [1, 0], [2, 1], [3, 2]], 3.0), 4)
    0.7788
    """
    r = _points(reference)
    return float(np.exp(-dtw(path, r) / (len(r) * float(threshold))))


def ndtw_batch(
    paths: Sequence[ArrayLike], references: Sequence[ArrayLike], threshold: float = NDTW_THRESHOLD_M
) -> np.ndarray:
    """:func:`ndtw` of many pairs at once, (B,)."""
    d = dtw_batch(paths, references)
    m = np.array([len(np.asarray(r)) for r in references], dtype=np.float64)
    return np.exp(-d / (m * float(threshold)))


def sdtw(
    path: ArrayLike, reference: ArrayLike, success: float, threshold: float = NDTW_THRESHOLD_M
) -> float:
    """Success-weighted DTW: success * nDTW (success is the episode's SR, 0 or 1)."""
    if not success:
        return 0.0
    return float(success) * ndtw(path, reference, threshold)
