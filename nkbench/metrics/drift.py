"""Drift metrics: per-step position error and ATE with optional Umeyama alignment (evo APE).

Units: metres. ``estimate`` and ``reference`` are time-associated (N, 3) positions: row i of
both belongs to the same moment (the same decision step).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
from numpy.typing import ArrayLike

ALIGNMENTS = (None, "se3", "sim3")
STATS = ("rmse", "mean", "median", "std", "min", "max")


@dataclass(frozen=True)
class AteResult:
    """Absolute trajectory error statistics (m) over N associated positions.

    ``rotation`` (3, 3), ``translation`` (3,) and ``scale`` are the alignment applied to the
    estimate (identity when ``align`` is None).
    """

    rmse: float
    mean: float
    median: float
    std: float
    min: float
    max: float
    n: int
    align: str | None
    scale: float
    rotation: np.ndarray
    translation: np.ndarray

    def __float__(self) -> float:
        return self.rmse

    def stats(self) -> dict[str, float]:
        """The six statistics as a dict (rmse, mean, median, std, min, max)."""
        d = asdict(self)
        return {k: float(d[k]) for k in STATS}


def umeyama(
    source: ArrayLike, target: ArrayLike, with_scale: bool = False
) -> tuple[np.ndarray, np.ndarray, float]:
    """Least-squares similarity (R, t, c) minimising sum |target_i - (c R source_i + t)|^2.

    Umeyama (1991), as used by evo. Needs at least 2 points (3 non-collinear for a unique
    rotation; degenerate inputs still give a valid minimiser).

    Returns:
        rotation (3, 3), translation (3,), scale.
    """
    x = np.asarray(source, dtype=np.float64)
    y = np.asarray(target, dtype=np.float64)
    if x.shape != y.shape or x.ndim != 2:
        raise ValueError(f"umeyama needs equal (N, d) arrays, got {x.shape} and {y.shape}")
    n, d = x.shape
    mx, my = x.mean(0), y.mean(0)
    xc, yc = x - mx, y - my
    sigma_x = (xc**2).sum() / n
    cov = yc.T @ xc / n
    u, s, vt = np.linalg.svd(cov)
    sign = np.eye(d)
    if np.linalg.det(u) * np.linalg.det(vt) < 0:
        sign[-1, -1] = -1.0
    r = u @ sign @ vt
    c = float(np.trace(np.diag(s) @ sign) / sigma_x) if with_scale and sigma_x > 0 else 1.0
    t = my - c * r @ mx
    return r, t, c


def step_errors(estimate: ArrayLike, reference: ArrayLike) -> np.ndarray:
    """Per-step L2 error (m), (N,). A shorter reference is clamped to its last point.

    This is the drift curve of the paper's Fig. 4 when ``reference`` holds the expert
    positions of the same steps.
    """
    e = np.asarray(estimate, dtype=np.float64).reshape(-1, 3)
    r = np.asarray(reference, dtype=np.float64).reshape(-1, 3)
    if len(r) == 0:
        raise ValueError("empty reference")
    idx = np.minimum(np.arange(len(e)), len(r) - 1)
    return np.linalg.norm(e - r[idx], axis=1)


def ate(
    estimate: ArrayLike,
    reference: ArrayLike,
    align: str | None = None,
    stat: str | None = None,
) -> AteResult | float:
    """Absolute trajectory error of associated positions, after optional alignment.

    Args:
        estimate: (N, 3) estimated positions.
        reference: (N, 3) reference positions at the same moments.
        align: None (raw), "se3" (rotation + translation) or "sim3" (plus scale), Umeyama.
        stat: When given ("rmse", "mean", ...), return that statistic as a float.

    Returns:
        An :class:`AteResult` (``float(result)`` is the RMSE), or one statistic.
    """
    if align not in ALIGNMENTS:
        raise ValueError(f"unknown alignment {align!r}; use None, 'se3' or 'sim3'")
    e = np.asarray(estimate, dtype=np.float64).reshape(-1, 3)
    r = np.asarray(reference, dtype=np.float64).reshape(-1, 3)
    if e.shape != r.shape:
        raise ValueError(f"estimate {e.shape} and reference {r.shape} differ")
    if len(e) == 0:
        raise ValueError("ATE of an empty trajectory")
    rot, trans, scale = np.eye(3), np.zeros(3), 1.0
    if align is not None and len(e) >= 2:
        rot, trans, scale = umeyama(e, r, with_scale=align == "sim3")
        e = scale * e @ rot.T + trans
    err = np.linalg.norm(e - r, axis=1)
    res = AteResult(
        rmse=float(np.sqrt(np.mean(err**2))),
        mean=float(err.mean()),
        median=float(np.median(err)),
        std=float(err.std()),
        min=float(err.min()),
        max=float(err.max()),
        n=len(err),
        align=align,
        scale=float(scale),
        rotation=rot,
        translation=trans,
    )
    if stat is None:
        return res
    if stat not in STATS:
        raise ValueError(f"unknown statistic {stat!r}; use one of {', '.join(STATS)}")
    return float(getattr(res, stat))
