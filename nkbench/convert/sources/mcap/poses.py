"""Pose-bearing message types: how to pull time, position, orientation out of each.

Every kind has two extractors that must agree: ``fast`` over the vectorised CDR walker's
field arrays (ROS 2 CDR only) and ``generic`` over one decoded message object (mcap_ros2
dynamic objects, protobuf messages or JSON dicts, which all use the same field names).
Results are in the message's own frame; :mod:`nkbench.convert.frames` converts afterwards.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from nkbench.convert.sources.mcap.cdr import strings_equal
from nkbench.geometry import quat_from_yaw

NAN3 = (np.nan, np.nan, np.nan)


@dataclass(frozen=True)
class PoseKind:
    """One pose-bearing message type.

    Attributes:
        schemas: Schema names that carry this kind (ROS 2 and foxglove spellings).
        klass: ``pose`` (a local pose) or ``geodetic`` (a GNSS fix).
        frame: ``enu`` (ROS REP 103 / foxglove) or ``ned`` (PX4 FRD -> NED).
        fast_fields: Field paths the CDR walker extracts, or () when there is no fast path.
        stamp_unit_ns: Nanoseconds per unit of an integer ``timestamp`` field (PX4: 1000).
        needs_child: TFMessage: a child frame must be named.
    """

    name: str
    schemas: tuple[str, ...]
    klass: str
    frame: str
    fast_fields: tuple[str, ...] = ()
    needs_child: bool = False


def _stamp_fields(prefix: str = "header.stamp") -> tuple[str, str]:
    return (f"{prefix}.sec", f"{prefix}.nanosec")


def _pose_fields(prefix: str) -> tuple[str, ...]:
    return tuple(f"{prefix}.position.{a}" for a in "xyz") + tuple(
        f"{prefix}.orientation.{a}" for a in "xyzw"
    )


KINDS: dict[str, PoseKind] = {
    k.name: k
    for k in [
        PoseKind(
            "pose_stamped",
            ("geometry_msgs/msg/PoseStamped", "geometry_msgs/PoseStamped"),
            "pose",
            "enu",
            _stamp_fields() + _pose_fields("pose"),
        ),
        PoseKind(
            "pose_with_covariance",
            (
                "geometry_msgs/msg/PoseWithCovarianceStamped",
                "geometry_msgs/PoseWithCovarianceStamped",
            ),
            "pose",
            "enu",
            _stamp_fields() + _pose_fields("pose.pose"),
        ),
        PoseKind(
            "odometry",
            ("nav_msgs/msg/Odometry", "nav_msgs/Odometry"),
            "pose",
            "enu",
            _stamp_fields()
            + _pose_fields("pose.pose")
            + tuple(f"twist.twist.linear.{a}" for a in "xyz"),
        ),
        PoseKind(
            "tf",
            ("tf2_msgs/msg/TFMessage", "tf2_msgs/TFMessage"),
            "pose",
            "enu",
            (
                "transforms[].header.stamp.sec",
                "transforms[].header.stamp.nanosec",
                "transforms[].child_frame_id",
            )
            + tuple(f"transforms[].transform.translation.{a}" for a in "xyz")
            + tuple(f"transforms[].transform.rotation.{a}" for a in "xyzw"),
            needs_child=True,
        ),
        PoseKind(
            "px4_odometry",
            ("px4_msgs/msg/VehicleOdometry",),
            "pose",
            "ned",
            ("timestamp", "position", "q", "velocity_frame", "velocity"),
        ),
        PoseKind(
            "px4_local_position",
            ("px4_msgs/msg/VehicleLocalPosition",),
            "pose",
            "ned",
            ("timestamp", "x", "y", "z", "heading", "vx", "vy", "vz"),
        ),
        PoseKind("pose_in_frame", ("foxglove.PoseInFrame",), "pose", "enu"),
        PoseKind(
            "navsatfix",
            ("sensor_msgs/msg/NavSatFix", "sensor_msgs/NavSatFix"),
            "geodetic",
            "enu",
        ),
        PoseKind("location_fix", ("foxglove.LocationFix",), "geodetic", "enu"),
    ]
}
SCHEMA_TO_KIND = {s: k for k in KINDS.values() for s in k.schemas}
# The fast path covers the common fixed-layout types; others use the generic decoder.
FAST_KINDS = (
    "pose_stamped",
    "pose_with_covariance",
    "odometry",
    "tf",
    "px4_odometry",
    "px4_local_position",
)


@dataclass
class PoseBatch:
    """Poses decoded from a batch of messages (in the message's own frame).

    ``values`` holds, for pose kinds, x y z qw qx qy qz vx vy vz (NaN where absent); for
    geodetic kinds lat lon alt and NaNs. ``stamp_ns`` is the message's own time (0 if none).
    """

    log_ns: np.ndarray
    stamp_ns: np.ndarray
    values: np.ndarray  # (N, 10)
    child_frames: set[str] | None = None


def _xyzw_to_wxyz(x, y, z, w) -> np.ndarray:
    return np.stack([w, x, y, z], axis=-1)


# ---------------------------------------------------------------- fast (vectorised) extractors


def _stamp_ns(f: dict, sec: str, nsec: str) -> np.ndarray:
    return f[sec].astype(np.int64) * 1_000_000_000 + f[nsec].astype(np.int64)


def fast_extract(kind: PoseKind, f: dict, buf, log_ns: np.ndarray, child: str | None) -> PoseBatch:
    """Poses from the CDR walker's field arrays ``f`` for ``log_ns`` messages."""
    n = len(log_ns)
    vals = np.full((n, 10), np.nan)
    if kind.name in ("pose_stamped", "pose_with_covariance", "odometry"):
        p = "pose" if kind.name == "pose_stamped" else "pose.pose"
        stamp = _stamp_ns(f, "header.stamp.sec", "header.stamp.nanosec")
        for i, a in enumerate("xyz"):
            vals[:, i] = f[f"{p}.position.{a}"]
        vals[:, 3:7] = _xyzw_to_wxyz(*(f[f"{p}.orientation.{a}"] for a in "xyzw"))
        if kind.name == "odometry":
            for i, a in enumerate("xyz"):
                vals[:, 7 + i] = f[f"twist.twist.linear.{a}"]
        return PoseBatch(log_ns, stamp, vals)
    if kind.name == "tf":
        count = f.get("transforms#count", np.zeros(n, dtype=np.uint32)).astype(np.int64)
        stamp = np.zeros(n, dtype=np.int64)
        found = np.zeros(n, dtype=bool)
        seen: set[str] = set()
        for i in range(int(count.max()) if n else 0):
            key = f"transforms[{i}]"
            off, ln = f[f"{key}.child_frame_id"], f[f"{key}.child_frame_id#len"]
            has = count > i
            if child is None:
                from nkbench.convert.sources.mcap.cdr import string_values

                seen.update(string_values(buf, off[has], ln[has]))
                continue
            m = has & ~found & strings_equal(buf, off, ln, child)
            if not np.any(m):
                continue
            found |= m
            tr = f"{key}.transform"
            stamp[m] = _stamp_ns(f, f"{key}.header.stamp.sec", f"{key}.header.stamp.nanosec")[m]
            for j, a in enumerate("xyz"):
                vals[m, j] = f[f"{tr}.translation.{a}"][m]
            q = _xyzw_to_wxyz(*(f[f"{tr}.rotation.{a}"] for a in "xyzw"))
            vals[m, 3:7] = q[m]
        return PoseBatch(log_ns[found], stamp[found], vals[found], seen or None)
    if kind.name == "px4_odometry":
        stamp = f["timestamp"].astype(np.int64) * 1000
        vals[:, 0:3] = f["position"]
        vals[:, 3:7] = f["q"]
        vals[:, 7:10] = _px4_velocity(f["velocity"], f["velocity_frame"], f["q"])
        return PoseBatch(log_ns, stamp, vals)
    if kind.name == "px4_local_position":
        stamp = f["timestamp"].astype(np.int64) * 1000
        for i, a in enumerate("xyz"):
            vals[:, i] = f[a]
        heading = f["heading"].astype(np.float64)
        vals[:, 3:7] = quat_from_yaw(heading)  # NaN heading gives NaN orientation
        for i, a in enumerate(("vx", "vy", "vz")):
            vals[:, 7 + i] = f[a]
        return PoseBatch(log_ns, stamp, vals)
    raise KeyError(kind.name)


def _px4_velocity(v: np.ndarray, frame: np.ndarray, q: np.ndarray) -> np.ndarray:
    from nkbench.geometry import body_to_world

    v = np.asarray(v, dtype=np.float64).copy()
    body = np.asarray(frame) == 3  # VELOCITY_FRAME_BODY_FRD
    if np.any(body):
        v[body] = body_to_world(v[body], q[body])
    v[np.asarray(frame) == 0] = np.nan
    return v


# ---------------------------------------------------------------- generic (per object) extractors


def attr(obj: Any, path: str) -> Any:
    """``obj.a.b`` for dotted ``path`` over attribute objects or dicts (None when missing)."""
    for part in path.split("."):
        if obj is None:
            return None
        obj = obj.get(part) if isinstance(obj, dict) else getattr(obj, part, None)
    return obj


def _num(v: Any) -> float:
    return float("nan") if v is None else float(v)


def _generic_stamp(obj: Any) -> int:
    """Nanoseconds of a ROS header stamp or a foxglove timestamp (JSON or protobuf)."""
    for base, sec, nsec in (
        ("header.stamp", "sec", "nanosec"),
        ("timestamp", "sec", "nsec"),
        ("timestamp", "seconds", "nanos"),
    ):
        s = attr(obj, f"{base}.{sec}")
        if s is not None:
            ns = attr(obj, f"{base}.{nsec}") or 0
            return int(s) * 1_000_000_000 + int(ns)
    return 0


def _pose_values(pose: Any) -> list[float]:
    pos = [_num(attr(pose, f"position.{a}")) for a in "xyz"]
    q = [attr(pose, f"orientation.{a}") for a in "xyzw"]
    if all(v is None for v in q):
        quat = [np.nan] * 4
    else:
        # Absent quaternion fields default like ROS messages do (x = y = z = 0, w = 1).
        x, y, z = (0.0 if v is None else float(v) for v in q[:3])
        w = 1.0 if q[3] is None else float(q[3])
        quat = [w, x, y, z]
    return pos + quat


def generic_extract(kind: PoseKind, obj: Any, child: str | None, seen: set[str]):
    """(stamp_ns, values) of one decoded message, or None when it carries no usable pose."""
    n3 = [np.nan] * 3
    k = kind.name
    if k in ("pose_stamped", "pose_in_frame"):
        return _generic_stamp(obj), _pose_values(attr(obj, "pose")) + n3
    if k == "pose_with_covariance":
        return _generic_stamp(obj), _pose_values(attr(obj, "pose.pose")) + n3
    if k == "odometry":
        vel = [_num(attr(obj, f"twist.twist.linear.{a}")) for a in "xyz"]
        return _generic_stamp(obj), _pose_values(attr(obj, "pose.pose")) + vel
    if k == "tf":
        for tr in attr(obj, "transforms") or []:
            name = attr(tr, "child_frame_id")
            if child is None:
                seen.add(str(name))
                continue
            if name == child:
                t = attr(tr, "transform")
                vals = [_num(attr(t, f"translation.{a}")) for a in "xyz"]
                x, y, z, w = (_num(attr(t, f"rotation.{a}")) for a in "xyzw")
                return _generic_stamp(tr), vals + [w, x, y, z] + n3
        return None
    if k == "px4_odometry":
        q = np.asarray(attr(obj, "q"), dtype=np.float64)
        v = np.asarray(attr(obj, "velocity"), dtype=np.float64)[None]
        vf = np.array([int(attr(obj, "velocity_frame") or 0)])
        vel = _px4_velocity(v, vf, q[None])[0]
        pos = list(np.asarray(attr(obj, "position"), dtype=np.float64))
        return int(attr(obj, "timestamp")) * 1000, pos + list(q) + list(vel)
    if k == "px4_local_position":
        heading = _num(attr(obj, "heading"))
        q = quat_from_yaw(heading) if np.isfinite(heading) else np.full(4, np.nan)
        pos = [_num(attr(obj, a)) for a in "xyz"]
        vel = [_num(attr(obj, a)) for a in ("vx", "vy", "vz")]
        return int(attr(obj, "timestamp")) * 1000, pos + list(q) + vel
    if k == "navsatfix":
        status = attr(obj, "status.status")
        if status is not None and int(status) < 0:  # STATUS_NO_FIX
            return None
        fix = [_num(attr(obj, a)) for a in ("latitude", "longitude", "altitude")]
        return _generic_stamp(obj), fix + [np.nan] * 7
    if k == "location_fix":
        fix = [_num(attr(obj, a)) for a in ("latitude", "longitude", "altitude")]
        return _generic_stamp(obj), fix + [np.nan] * 7
    raise KeyError(k)
