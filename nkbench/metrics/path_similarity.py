"""Path similarity: exact DTW, nDTW and SDTW (Ilharco et al. 2019, google-research r4r).

DTW(P, R) is the exact dynamic-programming alignment cost with Euclidean point cost:
D[0, 0] = |p_0 - r_0|, D[i, j] = |p_i - r_j| + min(D[i-1, j], D[i, j-1], D[i-1, j-1]),
DTW = D[N-1, M-1] (metres). nDTW = exp(-DTW / (M * d_th)) with M = len(reference),
SDTW = success * nDTW. nDTW is in (0, 1], 1 exactly when every aligned pair coincides.

The DP runs row by row with the within-row dependency solved by a prefix-sum / running-min
identity (see :func:`dtw_batch`), so each row is a few vectorised numpy operations, batched
over many episodes at once.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike

NDTW_THRESHOLD_M = 20.0


def _points(x: ArrayLike) -> np.ndarray:
    p = np.asarray(x, dtype=np.float64)
    if p.ndim != 2 or p.shape[0] == 0:
        raise ValueError(f"expected a non-empty (N, dims) path, got shape {p.shape}")
    return p


def dtw_batch(
    paths: Sequence[ArrayLike], references: Sequence[ArrayLike], chunk: int = 32
) -> np.ndarray:
    """Exact DTW (m) of many (path, reference) pairs at once.

    Row by row over the path: with ``E[j] = c[i, j] + min(D[i-1, j], D[i-1, j-1])`` the
    within-row recurrence ``D[i, j] = min(E[j], c[i, j] + D[i, j-1])`` unrolls to
    ``D[i, j] = S[j] + min_{k <= j} (E[k] - S[k])`` with ``S`` the row's prefix sums of
    ``c``, i.e. one ``cumsum`` and one ``minimum.accumulate``, batched over pairs. Pairs are
    grouped by size so padding stays small.

    Args:
        paths: B arrays (N_b, d).
        references: B arrays (M_b, d).
        chunk: Pairs per vectorised group.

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
    order = np.argsort(
        [len(r) * 100_000 + len(p) for p, r in zip(ps, rs, strict=True)], kind="stable"
    )
    for lo in range(0, b, chunk):
        sel = order[lo : lo + chunk]
        out[sel] = _dtw_group([ps[i] for i in sel], [rs[i] for i in sel])
    return out


def _dtw_group(ps: list[np.ndarray], rs: list[np.ndarray]) -> np.ndarray:
    g = len(ps)
    dim = ps[0].shape[1]
    n_len = np.array([len(p) for p in ps])
    m_len = np.array([len(r) for r in rs])
    n, m = int(n_len.max()), int(m_len.max())
    # Padding lies beyond each pair's own (N_b-1, M_b-1) cell: below it or to its right,
    # where neither recurrence can reach back.
    pp = np.zeros((g, n, dim))
    rr = np.zeros((g, m, dim))
    for i, (p, r) in enumerate(zip(ps, rs, strict=True)):
        pp[i, : len(p)] = p
        rr[i, : len(r)] = r
    rows = np.arange(g)
    out = np.empty(g)
    prev = np.empty((g, m))
    d = np.empty((g, m))
    diff = np.empty((g, m, dim))
    c = np.empty((g, m))
    csum = np.empty((g, m))
    e = np.empty((g, m))
    for i in range(n):
        np.subtract(rr, pp[:, i, None, :], out=diff)
        np.einsum("gmd,gmd->gm", diff, diff, out=c)
        np.sqrt(c, out=c)
        np.cumsum(c, axis=1, out=csum)
        if i == 0:
            d[:] = csum
        else:
            e[:, 0] = prev[:, 0]
            np.minimum(prev[:, 1:], prev[:, :-1], out=e[:, 1:])
            e += c
            e -= csum
            np.minimum.accumulate(e, axis=1, out=e)
            np.add(csum, e, out=d)
        done = n_len - 1 == i
        if done.any():
            out[done] = d[rows[done], m_len[done] - 1]
        prev, d = d, prev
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
