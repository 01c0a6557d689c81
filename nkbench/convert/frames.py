"""Frame handling for converted logs: everything ends in world ENU, body FLU, w,x,y,z.

Thin, batched wrappers over :mod:`nkbench.geometry` for the conventions logs use:
ROS REP 103 (ENU/FLU, kept), PX4 and AirSim (NED world, FRD body), GNSS fixes (WGS84,
made local ENU around the first fix) and the KITTI camera frame (x right, y down, z forward).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from nkbench.geometry import (
    geodetic_to_enu,
    matrix_to_quat,
    ned_to_enu,
    quat_from_yaw,
    quat_ned_frd_to_enu_flu,
    quat_normalize,
)

F64 = NDArray[np.float64]

# World/body axes of the KITTI camera frame (x right, y down, z forward) in ENU/FLU terms:
# forward -> x, left -> y (= -x_cam), up -> z (= -y_cam).
KITTI_CAM_TO_FLU = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def to_enu(
    positions: F64, quats_wxyz: F64 | None, velocities: F64 | None, frame: str
) -> tuple[F64, F64 | None, F64 | None]:
    """Positions, orientations and velocities from ``frame`` ('enu' or 'ned') into ENU/FLU."""
    p = np.asarray(positions, dtype=np.float64)
    q = None if quats_wxyz is None else np.asarray(quats_wxyz, dtype=np.float64)
    v = None if velocities is None else np.asarray(velocities, dtype=np.float64)
    if frame == "enu":
        return p, (None if q is None else _normalize_keep_nan(q)), v
    if frame != "ned":
        raise ValueError(f"unknown frame {frame!r} (enu or ned)")
    q_out = None
    if q is not None:
        q_out = np.full_like(q, np.nan)
        ok = np.all(np.isfinite(q), axis=1)
        if np.any(ok):
            q_out[ok] = quat_ned_frd_to_enu_flu(q[ok])
    return ned_to_enu(p), q_out, (None if v is None else ned_to_enu(v))


def _normalize_keep_nan(q: F64) -> F64:
    out = np.full_like(q, np.nan)
    ok = np.all(np.isfinite(q), axis=1) & (np.linalg.norm(q, axis=1) > 0)
    out[ok] = quat_normalize(q[ok])
    return out


def geodetic_track(lat: F64, lon: F64, alt: F64, t_ns: NDArray[np.int64]) -> F64:
    """Local ENU metres around the earliest finite fix (NaN rows stay NaN)."""
    lat, lon, alt = (np.asarray(a, dtype=np.float64) for a in (lat, lon, alt))
    ok = np.isfinite(lat) & np.isfinite(lon) & np.isfinite(alt)
    out = np.full((len(lat), 3), np.nan)
    if not np.any(ok):
        return out
    first = np.flatnonzero(ok)[np.argmin(np.asarray(t_ns)[ok])]
    out[ok] = geodetic_to_enu(lat[ok], lon[ok], alt[ok], lat[first], lon[first], alt[first])
    return out


def kitti_to_enu(mats: F64) -> tuple[F64, F64]:
    """KITTI (N, 3, 4) camera poses [R|t] to ENU positions and FLU->ENU quaternions."""
    r = mats[:, :, :3]
    t = mats[:, :, 3]
    c = KITTI_CAM_TO_FLU
    pos = t @ c.T
    rot = c @ r @ c.T
    return pos, matrix_to_quat(rot)


def yaw_from_motion(positions: F64) -> F64:
    """Level orientations facing the direction of horizontal travel (for fixes without attitude).

    Stationary stretches keep the last heading; the first heading is the first movement's.
    """
    p = np.asarray(positions, dtype=np.float64)
    n = len(p)
    if n == 0:
        return np.zeros((0, 4))
    d = np.zeros((n, 2))
    if n > 1:
        d[:-1] = p[1:, :2] - p[:-1, :2]
        d[-1] = d[-2]
    moving = np.linalg.norm(d, axis=1) > 1e-6
    yaw = np.zeros(n)
    if np.any(moving):
        raw = np.arctan2(d[:, 1], d[:, 0])
        idx = np.where(moving, np.arange(n), -1)
        idx = np.maximum.accumulate(idx)
        first = np.flatnonzero(moving)[0]
        idx[idx < 0] = first
        yaw = raw[idx]
    return quat_from_yaw(yaw)


def slerp_many(t_src: F64, q_src: F64, t_dst: F64) -> F64:
    """Orientations at times ``t_dst`` by spherical interpolation of (t_src, q_src)."""
    t_src = np.asarray(t_src, dtype=np.float64)
    q = quat_normalize(q_src)
    if len(q) == 1:
        return np.repeat(q, len(t_dst), axis=0)
    # Make consecutive quaternions lie on the same hemisphere so interpolation is short-way.
    sign = np.ones(len(q))
    dots = np.sum(q[1:] * q[:-1], axis=1)
    sign[1:] = np.cumprod(np.where(dots < 0, -1.0, 1.0))
    q = q * sign[:, None]
    i = np.clip(np.searchsorted(t_src, t_dst, side="right") - 1, 0, len(t_src) - 2)
    span = t_src[i + 1] - t_src[i]
    safe = np.where(span > 0, span, 1.0)
    u = np.clip(np.where(span > 0, (np.asarray(t_dst) - t_src[i]) / safe, 0.0), 0.0, 1.0)
    a, b = q[i], q[i + 1]
    dot = np.clip(np.sum(a * b, axis=1), -1.0, 1.0)
    theta = np.arccos(dot)
    sin = np.sin(theta)
    small = sin < 1e-9
    wa = np.where(small, 1.0 - u, np.sin((1.0 - u) * theta) / np.where(small, 1.0, sin))
    wb = np.where(small, u, np.sin(u * theta) / np.where(small, 1.0, sin))
    return quat_normalize(wa[:, None] * a + wb[:, None] * b)
