"""Frames, quaternions and path helpers shared by every stage (pure numpy, batched).

Conventions (data_specs/README.md): world ENU, body FLU, metres, seconds, radians,
quaternions ordered w, x, y, z and rotating body vectors into the world frame.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from nkbench.errors import BoundsError

F64 = NDArray[np.float64]

# Resampling may produce at most this many points per input point, plus a fixed allowance:
# a polyline of N vertices never costs more than RESAMPLE_FLOOR + RESAMPLE_PER_POINT * N
# output points, whatever its coordinates (one hostile 1e9 m vertex cannot ask for 1e9).
RESAMPLE_FLOOR = 200_000
RESAMPLE_PER_POINT = 1_000

# ENU <- NED: swaps x/y and flips z. Its own inverse.
NED_TO_ENU = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
# FRD <- FLU (and back): flips y and z.
FLU_TO_FRD = np.diag([1.0, -1.0, -1.0])

WGS84_A = 6378137.0
WGS84_F = 1.0 / 298.257223563
WGS84_E2 = WGS84_F * (2.0 - WGS84_F)


def quat_normalize(q: ArrayLike) -> F64:
    """Unit quaternions (..., 4) with w >= 0 (the canonical sign)."""
    q = np.asarray(q, dtype=np.float64)
    n = np.linalg.norm(q, axis=-1, keepdims=True)
    q = q / np.where(n == 0.0, 1.0, n)
    return np.where(q[..., :1] < 0.0, -q, q)


def quat_multiply(a: ArrayLike, b: ArrayLike) -> F64:
    """Hamilton product a * b of (..., 4) w,x,y,z quaternions."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


def quat_from_euler(roll: ArrayLike, pitch: ArrayLike, yaw: ArrayLike) -> F64:
    """Quaternions from intrinsic Z-Y-X (yaw, then pitch, then roll) angles in radians."""
    roll, pitch, yaw = (np.asarray(v, dtype=np.float64) for v in (roll, pitch, yaw))
    cr, sr = np.cos(roll / 2), np.sin(roll / 2)
    cp, sp = np.cos(pitch / 2), np.sin(pitch / 2)
    cy, sy = np.cos(yaw / 2), np.sin(yaw / 2)
    q = np.stack(
        [
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        ],
        axis=-1,
    )
    return quat_normalize(q)


def quat_from_yaw(yaw: ArrayLike) -> F64:
    """Level-flight quaternions for a heading (ENU yaw, counter-clockwise from +x)."""
    yaw = np.asarray(yaw, dtype=np.float64)
    z = np.zeros_like(yaw)
    return quat_normalize(np.stack([np.cos(yaw / 2), z, z, np.sin(yaw / 2)], axis=-1))


def yaw_from_quat(q: ArrayLike) -> F64:
    """ENU yaw (heading of the body x axis, radians in (-pi, pi]) of (..., 4) quaternions."""
    q = np.asarray(q, dtype=np.float64)
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def quat_to_matrix(q: ArrayLike) -> F64:
    """Rotation matrices (..., 3, 3) of (..., 4) w,x,y,z quaternions (body -> world)."""
    q = quat_normalize(q)
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        axis=-2,
    )


def matrix_to_quat(m: ArrayLike) -> F64:
    """w,x,y,z quaternions (..., 4) of rotation matrices (..., 3, 3) (Shepperd's method)."""
    m = np.asarray(m, dtype=np.float64)
    r00, r01, r02 = m[..., 0, 0], m[..., 0, 1], m[..., 0, 2]
    r10, r11, r12 = m[..., 1, 0], m[..., 1, 1], m[..., 1, 2]
    r20, r21, r22 = m[..., 2, 0], m[..., 2, 1], m[..., 2, 2]
    tr = r00 + r11 + r22
    # Four algebraically equal forms; each is numerically safe where its pivot is largest.
    with np.errstate(divide="ignore", invalid="ignore"):
        s0 = np.sqrt(np.maximum(tr + 1.0, 0.0)) * 2
        q0 = np.stack([0.25 * s0, (r21 - r12) / s0, (r02 - r20) / s0, (r10 - r01) / s0], -1)
        s1 = np.sqrt(np.maximum(1.0 + r00 - r11 - r22, 0.0)) * 2
        q1 = np.stack([(r21 - r12) / s1, 0.25 * s1, (r01 + r10) / s1, (r02 + r20) / s1], -1)
        s2 = np.sqrt(np.maximum(1.0 + r11 - r00 - r22, 0.0)) * 2
        q2 = np.stack([(r02 - r20) / s2, (r01 + r10) / s2, 0.25 * s2, (r12 + r21) / s2], -1)
        s3 = np.sqrt(np.maximum(1.0 + r22 - r00 - r11, 0.0)) * 2
        q3 = np.stack([(r10 - r01) / s3, (r02 + r20) / s3, (r12 + r21) / s3, 0.25 * s3], -1)
    best = np.argmax(np.stack([tr, r00, r11, r22], axis=-1), axis=-1)[..., None]
    q = np.where(best == 0, q0, np.where(best == 1, q1, np.where(best == 2, q2, q3)))
    return quat_normalize(q)


def world_to_body(vectors: ArrayLike, q: ArrayLike) -> F64:
    """Express world-frame vectors (..., 3) in the body frame of orientations q (..., 4)."""
    r = quat_to_matrix(q)
    return np.einsum("...ji,...j->...i", r, np.asarray(vectors, dtype=np.float64))


def body_to_world(vectors: ArrayLike, q: ArrayLike) -> F64:
    """Rotate body-frame vectors (..., 3) into the world frame by orientations q (..., 4)."""
    r = quat_to_matrix(q)
    return np.einsum("...ij,...j->...i", r, np.asarray(vectors, dtype=np.float64))


def yaw_rotate_to_body(vectors: ArrayLike, yaw: ArrayLike) -> F64:
    """World vectors (..., 3) in a yaw-only body frame (level flight), batched over yaw (...)."""
    v = np.asarray(vectors, dtype=np.float64)
    yaw = np.asarray(yaw, dtype=np.float64)[..., None]
    c, s = np.cos(yaw), np.sin(yaw)
    x = c[..., 0] * v[..., 0] + s[..., 0] * v[..., 1]
    y = -s[..., 0] * v[..., 0] + c[..., 0] * v[..., 1]
    return np.stack([x, y, v[..., 2]], axis=-1)


def yaw_rotate_to_world(vectors: ArrayLike, yaw: ArrayLike) -> F64:
    """Inverse of :func:`yaw_rotate_to_body`: yaw-frame vectors (..., 3) back in the world."""
    v = np.asarray(vectors, dtype=np.float64)
    yaw = np.asarray(yaw, dtype=np.float64)
    c, s = np.cos(yaw), np.sin(yaw)
    return np.stack([c * v[..., 0] - s * v[..., 1], s * v[..., 0] + c * v[..., 1], v[..., 2]], -1)


def ned_to_enu(p: ArrayLike) -> F64:
    """Positions or vectors (..., 3) from NED to ENU: (north, east, down) -> (east, north, up)."""
    p = np.asarray(p, dtype=np.float64)
    return np.stack([p[..., 1], p[..., 0], -p[..., 2]], axis=-1)


enu_to_ned = ned_to_enu  # the axis swap is its own inverse


def quat_ned_frd_to_enu_flu(q: ArrayLike) -> F64:
    """Orientations (FRD body -> NED world, w,x,y,z) as FLU body -> ENU world quaternions."""
    r = quat_to_matrix(q)
    return matrix_to_quat(NED_TO_ENU @ r @ FLU_TO_FRD)


def quat_enu_flu_to_ned_frd(q: ArrayLike) -> F64:
    """Inverse of :func:`quat_ned_frd_to_enu_flu`."""
    r = quat_to_matrix(q)
    return matrix_to_quat(NED_TO_ENU @ r @ FLU_TO_FRD)


def geodetic_to_ecef(lat_deg: ArrayLike, lon_deg: ArrayLike, alt_m: ArrayLike) -> F64:
    """WGS84 geodetic coordinates to ECEF metres (..., 3)."""
    lat = np.radians(np.asarray(lat_deg, dtype=np.float64))
    lon = np.radians(np.asarray(lon_deg, dtype=np.float64))
    alt = np.asarray(alt_m, dtype=np.float64)
    n = WGS84_A / np.sqrt(1.0 - WGS84_E2 * np.sin(lat) ** 2)
    return np.stack(
        [
            (n + alt) * np.cos(lat) * np.cos(lon),
            (n + alt) * np.cos(lat) * np.sin(lon),
            (n * (1.0 - WGS84_E2) + alt) * np.sin(lat),
        ],
        axis=-1,
    )


def geodetic_to_enu(
    lat_deg: ArrayLike, lon_deg: ArrayLike, alt_m: ArrayLike, lat0: float, lon0: float, alt0: float
) -> F64:
    """WGS84 fixes to local ENU metres (..., 3) around the origin (lat0, lon0, alt0)."""
    d = geodetic_to_ecef(lat_deg, lon_deg, alt_m) - geodetic_to_ecef(lat0, lon0, alt0)
    la, lo = np.radians(lat0), np.radians(lon0)
    r = np.array(
        [
            [-np.sin(lo), np.cos(lo), 0.0],
            [-np.sin(la) * np.cos(lo), -np.sin(la) * np.sin(lo), np.cos(la)],
            [np.cos(la) * np.cos(lo), np.cos(la) * np.sin(lo), np.sin(la)],
        ]
    )
    return d @ r.T


def path_length(points: ArrayLike) -> float:
    """Sum of segment lengths of an (N, 3) polyline (0 for fewer than two points)."""
    p = np.asarray(points, dtype=np.float64)
    if len(p) < 2:
        return 0.0
    return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum())


def cumulative_arclength(points: ArrayLike) -> F64:
    """Arc length at each vertex of an (N, 3) polyline, starting at 0."""
    p = np.asarray(points, dtype=np.float64)
    if len(p) == 0:
        return np.zeros(0)
    seg = np.linalg.norm(np.diff(p, axis=0), axis=1)
    return np.concatenate([[0.0], np.cumsum(seg)])


def resample_budget(n_points: int) -> int:
    """Most output points resampling an input of ``n_points`` vertices may produce."""
    return RESAMPLE_FLOOR + RESAMPLE_PER_POINT * max(int(n_points), 0)


def resample_count(extent: float, spacing: float, n_points: int, what: str = "path") -> int:
    """Intervals of ``spacing`` in ``extent`` (at least 1), checked against the input's budget.

    Raises:
        BoundsError: ``extent`` is not finite, ``spacing`` not positive, or the count would
            exceed :func:`resample_budget` of ``n_points``.
    """
    if not np.isfinite(extent) or extent < 0:
        raise BoundsError(f"{what} extent {extent} is not a finite length")
    if not np.isfinite(spacing) or spacing <= 0:
        raise BoundsError(f"resampling spacing {spacing} must be a positive number")
    count = float(np.ceil(extent / spacing))
    budget = resample_budget(n_points)
    if count > budget:
        raise BoundsError(
            f"{what} of {extent:.6g} at spacing {spacing:g} needs {count:.3g} points, more "
            f"than the {budget} allowed for {n_points} input points"
        )
    return max(int(count), 1)


def interpolate_along(points: ArrayLike, s: ArrayLike, arclength: ArrayLike | None = None) -> F64:
    """Points at arc lengths ``s`` (clamped to [0, L]) along an (N, 3) polyline."""
    p = np.asarray(points, dtype=np.float64)
    s_all = cumulative_arclength(p) if arclength is None else np.asarray(arclength, np.float64)
    if len(p) == 0:
        raise BoundsError("cannot interpolate along an empty path")
    if not np.isfinite(s_all[-1]):
        raise BoundsError("path length is not finite (coordinates too large)")
    s = np.clip(np.asarray(s, dtype=np.float64), 0.0, s_all[-1])
    if len(p) == 1:
        return np.broadcast_to(p[0], (*s.shape, 3)).copy()
    return np.stack([np.interp(s, s_all, p[:, i]) for i in range(3)], axis=-1)


def resample_path(points: ArrayLike, spacing: float = 1.0) -> F64:
    """Resample an (N, 3) polyline by arc length at ``spacing`` metres, keeping both ends.

    Raises:
        BoundsError: the result would need more than :func:`resample_budget` points.
    """
    p = np.asarray(points, dtype=np.float64)
    if len(p) < 2:
        return p.copy()
    with np.errstate(over="ignore", invalid="ignore"):  # overflow -> inf, refused below
        s_all = cumulative_arclength(p)
    total = s_all[-1]
    if total <= 0.0:
        return p[:1].copy()
    n = resample_count(float(total), spacing, len(p), "path length (m)")
    s = np.linspace(0.0, total, n + 1)
    return interpolate_along(p, s, s_all)


def enu_to_geodetic(enu: np.ndarray, lat0: float, lon0: float, alt0: float) -> np.ndarray:
    """Inverse of :func:`nkbench.geometry.geodetic_to_enu`: (N, 3) ENU -> lat, lon, alt."""
    la, lo = np.radians(lat0), np.radians(lon0)
    r = np.array(
        [
            [-np.sin(lo), np.cos(lo), 0.0],
            [-np.sin(la) * np.cos(lo), -np.sin(la) * np.sin(lo), np.cos(la)],
            [np.cos(la) * np.cos(lo), np.cos(la) * np.sin(lo), np.sin(la)],
        ]
    )
    ecef = np.asarray(enu, dtype=np.float64) @ r + geodetic_to_ecef(lat0, lon0, alt0)
    x, y, z = ecef[:, 0], ecef[:, 1], ecef[:, 2]
    lon = np.arctan2(y, x)
    p = np.hypot(x, y)
    lat = np.arctan2(z, p * (1.0 - WGS84_E2))
    for _ in range(10):  # fixed-point iteration; converges far below a micrometre
        n = WGS84_A / np.sqrt(1.0 - WGS84_E2 * np.sin(lat) ** 2)
        alt = p / np.cos(lat) - n
        lat = np.arctan2(z, p * (1.0 - WGS84_E2 * n / (n + alt)))
    n = WGS84_A / np.sqrt(1.0 - WGS84_E2 * np.sin(lat) ** 2)
    alt = p / np.cos(lat) - n
    return np.stack([np.degrees(lat), np.degrees(lon), alt], axis=1)
