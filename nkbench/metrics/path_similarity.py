"""Path similarity: exact DTW, nDTW and SDTW (Ilharco et al. 2019, google-research r4r).

DTW(P, R) is the exact dynamic-programming alignment cost with Euclidean point cost:
D[0, 0] = |p_0 - r_0|, D[i, j] = |p_i - r_j| + min(D[i-1, j], D[i, j-1], D[i-1, j-1]),
DTW = D[N-1, M-1] (metres). nDTW = exp(-DTW / (M * d_th)) with M = len(reference),
SDTW = success * nDTW. nDTW is in (0, 1], 1 exactly when every aligned pair coincides.

The DP runs over anti-diagonals (cells with i + j = k depend only on diagonals k-1 and k-2),
so each diagonal is one vectorised numpy operation, batched over many episodes at once.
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


def dtw_batch(paths: Sequence[ArrayLike], references: Sequence[ArrayLike]) -> np.ndarray:
    """Exact DTW (m) of many (path, reference) pairs at once.

    Args:
        paths: B arrays (N_b, d).
        references: B arrays (M_b, d).

    Returns:
        (B,) DTW costs.
    """
    if len(paths) != len(references):
        raise ValueError("paths and references differ in number")
    b = len(paths)
    if b == 0:
        return np.zeros(0)
    ps = [_points(p) for p in paths]
    rs = [_points(r) for r in references]
    dim = ps[0].shape[1]
    n_len = np.array([len(p) for p in ps])
    m_len = np.array([len(r) for r in rs])
    n, m = int(n_len.max()), int(m_len.max())
    # Padding cells only feed cells beyond each pair's own (N_b-1, M_b-1); never read back.
    pp = np.zeros((b, n, dim))
    rr = np.zeros((b, m, dim))
    for i, (p, r) in enumerate(zip(ps, rs, strict=True)):
        pp[i, : len(p)] = p
        rr[i, : len(r)] = r
    rr_rev = rr[:, ::-1]  # j = k - i runs backwards as i grows
    inf = np.inf
    out = np.empty(b)
    end_diag = n_len + m_len - 2
    # prev2/prev1 hold diagonals k-2 and k-1, indexed by row i (inf outside the band).
    prev2 = np.full((b, n), inf)
    prev1 = np.full((b, n), inf)
    for k in range(n + m - 1):
        i0, i1 = max(0, k - m + 1), min(k, n - 1) + 1  # rows on this diagonal
        # rows i0..i1-1 pair with columns j = k - i, i.e. reversed columns m-1-k+i.
        j_rev0 = m - 1 - k + i0
        cost = np.linalg.norm(pp[:, i0:i1] - rr_rev[:, j_rev0 : j_rev0 + (i1 - i0)], axis=-1)
        cur = np.full((b, n), inf)
        if k == 0:
            cur[:, 0] = cost[:, 0]
        else:
            up = (
                prev1[:, i0 - 1 : i1 - 1]
                if i0 > 0
                else np.concatenate([np.full((b, 1), inf), prev1[:, : i1 - 1]], axis=1)
            )  # D[i-1, j]
            left = prev1[:, i0:i1]  # D[i, j-1]
            if i0 > 0:
                diag = prev2[:, i0 - 1 : i1 - 1]
            else:
                diag = np.concatenate([np.full((b, 1), inf), prev2[:, : i1 - 1]], axis=1)
            cur[:, i0:i1] = cost + np.minimum(np.minimum(up, left), diag)
        done = end_diag == k
        if done.any():
            idx = np.nonzero(done)[0]
            out[idx] = cur[idx, n_len[idx] - 1]
        prev2, prev1 = prev1, cur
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
