"""MCAP log writer: one pose track as the MCAP a ROS 2 or foxglove stack records.

:func:`write_pose_mcap` takes arrays and writes every message type
:mod:`nkbench.convert.sources.mcap.reader` reads (ROS 2 CDR, JSON and protobuf encodings), so
tests, ``examples/make_examples.py`` and ``nkbench synth --logs mcap`` produce real logs.
Inputs are in nkbench frames (world ENU, body FLU, quaternions w,x,y,z).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from nkbench.atomic import atomic_path
from nkbench.convert.sources.mcap.msgdefs import msgdef
from nkbench.convert.sources.traveluav_folder import IMAGE_EVERY
from nkbench.geometry import enu_to_geodetic, enu_to_ned, quat_enu_flu_to_ned_frd, quat_to_matrix

POSE_TOPIC = "/uav/pose"
FEATURE_TOPIC = "/uav/features"
INSTRUCTION_TOPIC = "/uav/instruction"
ORIGIN_LLA = (47.397742, 8.545594, 488.0)  # PX4 SITL default home, for GNSS fixes


def _stamp(t_ns: int) -> dict[str, int]:
    return {"sec": int(t_ns // 1_000_000_000), "nanosec": int(t_ns % 1_000_000_000)}


def _xyz(v) -> dict[str, float]:
    return {"x": float(v[0]), "y": float(v[1]), "z": float(v[2])}


def _quat(q) -> dict[str, float]:
    return {"x": float(q[1]), "y": float(q[2]), "z": float(q[3]), "w": float(q[0])}


def foxglove_proto_class(name: str):
    """The protobuf message class of ``foxglove.PoseInFrame`` or ``foxglove.LocationFix``.

    From Foxglove's published schema package, so logs carry the same descriptors a Foxglove
    stack writes (and no second copy of them lands in protobuf's default pool).
    """
    import importlib

    return getattr(importlib.import_module(f"foxglove_schemas_protobuf.{name}_pb2"), name)


MCAP_MESSAGES = (
    "pose_stamped",
    "pose_with_covariance",
    "odometry",
    "tf",
    "px4_odometry",
    "px4_local_position",
    "navsatfix",
    "pose_in_frame",
    "location_fix",
)
_ROS_TYPES = {
    "pose_stamped": "geometry_msgs/msg/PoseStamped",
    "pose_with_covariance": "geometry_msgs/msg/PoseWithCovarianceStamped",
    "odometry": "nav_msgs/msg/Odometry",
    "tf": "tf2_msgs/msg/TFMessage",
    "px4_odometry": "px4_msgs/msg/VehicleOdometry",
    "px4_local_position": "px4_msgs/msg/VehicleLocalPosition",
    "navsatfix": "sensor_msgs/msg/NavSatFix",
}


def _ros_message(kind: str, t_ns: int, p, q, v, frame_id: str, child: str) -> dict[str, Any]:
    """One ROS 2 message dict of ``kind`` (p, q, v already in the message's frame)."""
    header = {"stamp": _stamp(t_ns), "frame_id": frame_id}
    pose = {"position": _xyz(p), "orientation": _quat(q)}
    if kind == "pose_stamped":
        return {"header": header, "pose": pose}
    if kind == "pose_with_covariance":
        return {"header": header, "pose": {"pose": pose, "covariance": [0.0] * 36}}
    if kind == "odometry":
        return {
            "header": header,
            "child_frame_id": child,
            "pose": {"pose": pose, "covariance": [0.0] * 36},
            "twist": {
                "twist": {"linear": _xyz(v), "angular": _xyz((0, 0, 0))},
                "covariance": [0.0] * 36,
            },
        }
    if kind == "tf":
        other = {
            "header": header,
            "child_frame_id": "camera_link",
            "transform": {"translation": _xyz((0.1, 0, 0)), "rotation": _quat((1, 0, 0, 0))},
        }
        mine = {
            "header": header,
            "child_frame_id": child,
            "transform": {"translation": _xyz(p), "rotation": _quat(q)},
        }
        return {"transforms": [other, mine]}
    if kind == "px4_odometry":
        return {
            "timestamp": t_ns // 1000,
            "timestamp_sample": t_ns // 1000,
            "pose_frame": 1,
            "position": [float(x) for x in p],
            "q": [float(x) for x in q],
            "velocity_frame": 1,
            "velocity": [float(x) for x in v],
            "angular_velocity": [0.0] * 3,
            "position_variance": [0.0] * 3,
            "orientation_variance": [0.0] * 3,
            "velocity_variance": [0.0] * 3,
            "reset_counter": 0,
            "quality": 100,
        }
    if kind == "px4_local_position":
        w, x, y, z = q
        heading = float(np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))
        msg = {
            k: 0
            for k in (
                "xy_reset_counter",
                "z_reset_counter",
                "vxy_reset_counter",
                "vz_reset_counter",
                "heading_reset_counter",
                "ref_timestamp",
                "dist_bottom_sensor_bitfield",
            )
        }
        msg.update(
            {
                k: 0.0
                for k in (
                    "delta_z",
                    "z_deriv",
                    "delta_vz",
                    "ax",
                    "ay",
                    "az",
                    "delta_heading",
                    "ref_lat",
                    "ref_lon",
                    "ref_alt",
                    "dist_bottom",
                    "eph",
                    "epv",
                    "evh",
                    "evv",
                    "vxy_max",
                    "vz_max",
                    "hagl_min",
                    "hagl_max",
                )
            }
        )
        msg.update(
            {
                k: True
                for k in (
                    "xy_valid",
                    "z_valid",
                    "v_xy_valid",
                    "v_z_valid",
                    "heading_good_for_control",
                )
            }
        )
        msg.update(
            {k: False for k in ("xy_global", "z_global", "dist_bottom_valid", "dead_reckoning")}
        )
        msg.update(
            {
                "timestamp": t_ns // 1000,
                "timestamp_sample": t_ns // 1000,
                "x": float(p[0]),
                "y": float(p[1]),
                "z": float(p[2]),
                "delta_xy": [0.0, 0.0],
                "delta_vxy": [0.0, 0.0],
                "vx": float(v[0]),
                "vy": float(v[1]),
                "vz": float(v[2]),
                "heading": heading,
            }
        )
        return msg
    if kind == "navsatfix":
        return {
            "header": header,
            "status": {"status": 0, "service": 1},
            "latitude": float(p[0]),
            "longitude": float(p[1]),
            "altitude": float(p[2]),
            "position_covariance": [0.0] * 9,
            "position_covariance_type": 0,
        }
    raise ValueError(f"unknown message kind {kind!r}")


def write_pose_mcap(
    path: str | Path,
    t_ns: np.ndarray,
    positions: np.ndarray,
    orientations: np.ndarray,
    *,
    message: str = "pose_stamped",
    encoding: str = "cdr",
    topic: str | None = None,
    frame_id: str = "map",
    child_frame: str = "base_link",
    velocities: np.ndarray | None = None,
    features: np.ndarray | None = None,
    views: dict[str, Any] | None = None,
    episode_meta: dict[str, Any] | None = None,
    image_views: list[str] | None = None,
    chunk_size: int = 256 * 1024,
) -> Path:
    """Write one pose track as an MCAP log.

    Args:
        path: Output file.
        t_ns: (N,) int64 nanosecond times (header stamps and log times).
        positions, orientations: ENU metres and FLU->ENU w,x,y,z quaternions. PX4 kinds are
            written in NED/FRD; GNSS kinds as WGS84 fixes around :data:`ORIGIN_LLA`.
        message: One of :data:`MCAP_MESSAGES`.
        encoding: ``cdr`` (ROS 2) or, for ``pose_in_frame`` / ``location_fix``, ``json`` or
            ``protobuf``.
        features: (N, V*D) feature vectors written on :data:`FEATURE_TOPIC`.
        views: Feature layout stored as ``nkbench.views`` metadata.
        episode_meta: instruction / target fields stored as ``nkbench.episode`` metadata (and
            the instruction also as a String message).
        image_views: Views to publish tiny CompressedImage messages for (every 5th pose).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    t_ns = np.asarray(t_ns, dtype=np.int64)
    pos = np.asarray(positions, dtype=np.float64)
    quat = np.asarray(orientations, dtype=np.float64)
    vel = np.zeros_like(pos) if velocities is None else np.asarray(velocities, np.float64)
    if message not in MCAP_MESSAGES:
        raise ValueError(f"unknown message {message!r}; choose from {MCAP_MESSAGES}")
    if message.startswith("px4"):
        pos, quat, vel = enu_to_ned(pos), quat_enu_flu_to_ned_frd(quat), enu_to_ned(vel)
    if message in ("navsatfix", "location_fix"):
        pos = enu_to_geodetic(pos, *ORIGIN_LLA)
    if message == "odometry":  # nav_msgs twist is in the child (body) frame
        vel = np.einsum("nji,nj->ni", quat_to_matrix(quat), vel)
    topic = topic or {
        "tf": "/tf",
        "px4_odometry": "/fmu/out/vehicle_odometry",
        "px4_local_position": "/fmu/out/vehicle_local_position",
        "navsatfix": "/uav/fix",
        "location_fix": "/uav/fix",
    }.get(message, POSE_TOPIC)
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        if encoding == "cdr":
            _write_ros2(
                f,
                message,
                topic,
                t_ns,
                pos,
                quat,
                vel,
                frame_id,
                child_frame,
                features,
                views,
                episode_meta,
                image_views,
                chunk_size,
            )
        elif encoding in ("json", "protobuf") and message in ("pose_in_frame", "location_fix"):
            _write_foxglove(
                f, message, encoding, topic, t_ns, pos, quat, frame_id, episode_meta, chunk_size
            )
        else:
            raise ValueError(f"cannot write {message} as {encoding}")
    return path


def _metadata_records(views, episode_meta) -> list[tuple[str, dict[str, str]]]:
    out = []
    if views is not None:
        out.append(
            (
                "nkbench.views",
                {
                    "names": json.dumps(list(views["names"])),
                    "feature_dim": str(int(views["feature_dim"])),
                    "channels": json.dumps(views.get("channels", [])),
                },
            )
        )
    if episode_meta:
        meta = {}
        for k, v in episode_meta.items():
            if v is None:
                continue
            meta[k] = json.dumps(np.asarray(v).tolist()) if k == "target_position" else str(v)
        out.append(("nkbench.episode", meta))
    return out


def _write_ros2(
    f,
    message,
    topic,
    t_ns,
    pos,
    quat,
    vel,
    frame_id,
    child,
    features,
    views,
    episode_meta,
    image_views,
    chunk_size,
) -> None:
    from mcap_ros2.writer import Writer

    w = Writer(f, chunk_size=chunk_size)
    ros_type = _ROS_TYPES[message]
    schema = w.register_msgdef(ros_type, msgdef(ros_type))
    feat_schema = str_schema = img_schema = None
    if features is not None:
        feat_schema = w.register_msgdef(
            "std_msgs/msg/Float32MultiArray", msgdef("std_msgs/msg/Float32MultiArray")
        )
    instr = (episode_meta or {}).get("instruction")
    if instr:
        str_schema = w.register_msgdef("std_msgs/msg/String", msgdef("std_msgs/msg/String"))
        w.write_message(INSTRUCTION_TOPIC, str_schema, {"data": str(instr)}, log_time=int(t_ns[0]))
    if image_views:
        img_schema = w.register_msgdef(
            "sensor_msgs/msg/CompressedImage", msgdef("sensor_msgs/msg/CompressedImage")
        )
    if features is not None:
        v = len(views["names"]) if views else 1
        d = features.shape[1] // v
        layout = {
            "dim": [
                {"label": "view", "size": v, "stride": v * d},
                {"label": "feature", "size": d, "stride": d},
            ],
            "data_offset": 0,
        }
    for i in range(len(t_ns)):
        t = int(t_ns[i])
        w.write_message(
            topic,
            schema,
            _ros_message(message, t, pos[i], quat[i], vel[i], frame_id, child),
            log_time=t,
            publish_time=t,
        )
        if features is not None:
            w.write_message(
                FEATURE_TOPIC,
                feat_schema,
                {"layout": layout, "data": [float(x) for x in features[i]]},
                log_time=t,
                publish_time=t,
            )
        if image_views and i % IMAGE_EVERY == 0:
            for view in image_views:
                w.write_message(
                    f"/uav/{view}/image/compressed",
                    img_schema,
                    {
                        "header": {"stamp": _stamp(t), "frame_id": view},
                        "format": "jpeg",
                        "data": b"\xff\xd8\xff\xd9",
                    },
                    log_time=t,
                    publish_time=t,
                )
    for name, meta in _metadata_records(views, episode_meta):
        w.add_metadata(name, meta)
    w.finish()


def _write_foxglove(
    f, message, encoding, topic, t_ns, pos, quat, frame_id, episode_meta, chunk_size
) -> None:
    from mcap.writer import Writer

    w = Writer(f, chunk_size=chunk_size)
    w.start(profile="", library="nkbench")
    name = "foxglove.PoseInFrame" if message == "pose_in_frame" else "foxglove.LocationFix"
    if encoding == "json":
        sid = w.register_schema(name, "jsonschema", json.dumps({"title": name}).encode())
        cid = w.register_channel(topic, "json", sid)
    else:
        from mcap_protobuf.schema import build_file_descriptor_set

        cls = foxglove_proto_class(name.split(".")[1])
        sid = w.register_schema(
            name, "protobuf", build_file_descriptor_set(cls).SerializeToString()
        )
        cid = w.register_channel(topic, "protobuf", sid)
    for i in range(len(t_ns)):
        t = int(t_ns[i])
        sec, nsec = t // 1_000_000_000, t % 1_000_000_000
        if encoding == "json":
            if message == "pose_in_frame":
                obj = {
                    "timestamp": {"sec": sec, "nsec": nsec},
                    "frame_id": frame_id,
                    "pose": {"position": _xyz(pos[i]), "orientation": _quat(quat[i])},
                }
            else:
                obj = {
                    "timestamp": {"sec": sec, "nsec": nsec},
                    "frame_id": frame_id,
                    "latitude": pos[i, 0],
                    "longitude": pos[i, 1],
                    "altitude": pos[i, 2],
                }
            data = json.dumps(obj).encode()
        else:
            m = cls()
            m.timestamp.seconds, m.timestamp.nanos = sec, nsec
            m.frame_id = frame_id
            if message == "pose_in_frame":
                p, q = m.pose.position, m.pose.orientation
                p.x, p.y, p.z = (float(x) for x in pos[i])
                q.w, q.x, q.y, q.z = (float(x) for x in quat[i])
            else:
                m.latitude, m.longitude, m.altitude = (float(x) for x in pos[i])
            data = m.SerializeToString()
        w.add_message(cid, log_time=t, data=data, publish_time=t)
    for mname, meta in _metadata_records(None, episode_meta):
        w.add_metadata(mname, meta)
    w.finish()
