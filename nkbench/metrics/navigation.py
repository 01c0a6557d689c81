"""Navigation metrics: NE, SR, OSR, SPL (TravelUAV and habitat variants), path length.

Units: positions in metres (world ENU), distances in metres; SR/OSR/SPL are in [0, 1]
per episode (tables multiply the mean by 100). Definitions: data_specs/metrics.md.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from nkbench import geometry

SUCCESS_RADIUS_M = 20.0  # TravelUAV: 3-D Euclidean radius around the target object.


def _points(x: ArrayLike) -> np.ndarray:
    p = np.asarray(x, dtype=np.float64)
    if p.ndim == 1:
        p = p.reshape(1, -1)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"expected (N, 3) positions, got shape {p.shape}")
    return p


def navigation_error(path: ArrayLike, reference: ArrayLike) -> float:
    """NE: distance (m) from the final position of ``path`` to the END of ``reference``.

    TravelUAV measures NE to the reference end, not to the target object.

    Args:
        path: (N, 3) executed positions (or a single final position (3,)).
        reference: (M, 3) reference path (or its end point (3,)).
    """
    p, r = _points(path), _points(reference)
    return float(np.linalg.norm(p[-1] - r[-1]))


def success(
    stop_position: ArrayLike | None, target: ArrayLike, radius: float = SUCCESS_RADIUS_M
) -> float:
    """SR of one episode: 1.0 if the FIRST stop is within ``radius`` m of the target, else 0.0.

    Args:
        stop_position: (3,) position at the first stop decision, or None if it never stopped.
        target: (3,) target object position.
        radius: Success radius in metres (20 m in TravelUAV).
    """
    if stop_position is None:
        return 0.0
    s = np.asarray(stop_position, dtype=np.float64).reshape(3)
    if not np.all(np.isfinite(s)):
        return 0.0
    d = float(np.linalg.norm(s - np.asarray(target, dtype=np.float64).reshape(3)))
    return 1.0 if d <= radius else 0.0


def oracle_distance(points: ArrayLike, target: ArrayLike) -> float:
    """Minimum distance (m) from any of ``points`` (N, 3) to the target (oracle NE)."""
    p = _points(points)
    if len(p) == 0:
        return float("inf")
    return float(
        np.linalg.norm(p - np.asarray(target, dtype=np.float64).reshape(1, 3), axis=1).min()
    )


def oracle_success(
    points: ArrayLike,
    target: ArrayLike,
    radius: float = SUCCESS_RADIUS_M,
    commanded: ArrayLike | None = None,
) -> float:
    """OSR of one episode: 1.0 if a point came within ``radius`` m of the target.

    By default over the visited positions ``points`` (nkbench, VLN-CE's sticky oracle
    success). Passing ``commanded`` (the world-frame waypoints sent to the sim) gives the
    TravelUAV-compatible variant, which looks at those instead.
    """
    pts = points if commanded is None else commanded
    p = np.asarray(pts, dtype=np.float64).reshape(-1, 3)
    if len(p) == 0:
        return 0.0
    return 1.0 if oracle_distance(p, target) <= radius else 0.0


def spl(
    sr: float,
    ref_path_length: float,
    path_length: float,
    variant: str = "traveluav",
    radius: float = SUCCESS_RADIUS_M,
) -> float:
    """Success weighted by path length of one episode, in [0, 1].

    ``variant="traveluav"`` (default, the TravelUAV code): L = ref_path_length - radius,
    spl = sr * L / max(L, p), clipped at 0 (0 when both are 0).
    ``variant="habitat"`` (Anderson et al. 2018): spl = sr * l / max(l, p), l = ref_path_length.

    Args:
        sr: Success of the episode (0 or 1).
        ref_path_length: Reference (shortest) path length l in metres.
        path_length: Executed path length p in metres.
        variant: "traveluav" or "habitat".
        radius: Success radius subtracted by the TravelUAV variant.
    """
    if variant == "traveluav":
        ell = float(ref_path_length) - float(radius)
    elif variant == "habitat":
        ell = float(ref_path_length)
    else:
        raise ValueError(f"unknown SPL variant {variant!r}; use 'traveluav' or 'habitat'")
    if not sr:
        return 0.0
    denom = max(ell, float(path_length))
    if denom <= 0.0:
        return 0.0
    return float(min(max(float(sr) * ell / denom, 0.0), 1.0))


def path_length(points: ArrayLike) -> float:
    """Executed path length (m): sum of segment lengths of (N, 3) positions."""
    return geometry.path_length(_points(points))
