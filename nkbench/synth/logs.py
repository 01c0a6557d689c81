"""Raw flight-log writers: turn episodes into the logs a real drone stack records.

``write_logs(dataset, out_dir, kind)`` writes one log per episode of an nkbench dataset:
``mcap`` (ROS 2 CDR, rosbag2-style), ``traveluav`` (TravelUAV episode folders, AirSim NED),
and the plain formats ``ulog``, ``tum``, ``euroc``, ``kitti``. The lower-level writers
(:func:`write_pose_mcap`, :func:`write_ulog`, ...) take arrays and are what tests and
``examples/make_examples.py`` use to produce every message type the converter reads.
All inputs are in nkbench frames (world ENU, body FLU, quaternions w,x,y,z).
"""

from __future__ import annotations

import json
import os
import struct
from pathlib import Path
from typing import Any

import numpy as np

from nkbench.convert.sources.mcap.msgdefs import msgdef
from nkbench.geometry import (
    WGS84_A,
    WGS84_E2,
    enu_to_ned,
    geodetic_to_ecef,
    path_length,
    quat_enu_flu_to_ned_frd,
    quat_to_matrix,
    yaw_from_quat,
)

LOG_KINDS = ("mcap", "traveluav", "ulog", "tum", "euroc", "kitti")
POSE_TOPIC = "/uav/pose"
FEATURE_TOPIC = "/uav/features"
INSTRUCTION_TOPIC = "/uav/instruction"
ORIGIN_LLA = (47.397742, 8.545594, 488.0)  # PX4 SITL default home, for GNSS fixes
IMAGE_EVERY = 5  # TravelUAV logs images about every 5th frame


# ------------------------------------------------------------------ small helpers


def _atomic_write_bytes(path: Path, data: bytes) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    tmp.write_bytes(data)
    os.replace(tmp, path)


def _atomic_write_text(path: Path, text: str) -> None:
    _atomic_write_bytes(path, text.encode("utf-8"))


def _stamp(t_ns: int) -> dict[str, int]:
    return {"sec": int(t_ns // 1_000_000_000), "nanosec": int(t_ns % 1_000_000_000)}


def _xyz(v) -> dict[str, float]:
    return {"x": float(v[0]), "y": float(v[1]), "z": float(v[2])}


def _quat(q) -> dict[str, float]:
    return {"x": float(q[1]), "y": float(q[2]), "z": float(q[3]), "w": float(q[0])}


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


# ------------------------------------------------------------------ protobuf schemas


def foxglove_proto_class(name: str):
    """A protobuf message class for ``foxglove.PoseInFrame`` or ``foxglove.LocationFix``.

    Built from a descriptor (field numbers as in foxglove's published .proto files) so no
    generated code or extra package is needed.
    """
    from google.protobuf import (
        descriptor_pb2,
        descriptor_pool,
        message_factory,
        timestamp_pb2,  # noqa: F401  (registers Timestamp)
    )

    pool = descriptor_pool.Default()
    fname = "nkbench/foxglove_subset.proto"
    try:
        pool.FindFileByName(fname)
    except KeyError:
        fdp = descriptor_pb2.FileDescriptorProto(
            name=fname,
            package="foxglove",
            syntax="proto3",
            dependency=["google/protobuf/timestamp.proto"],
        )
        dbl = descriptor_pb2.FieldDescriptorProto.TYPE_DOUBLE
        msg = descriptor_pb2.FieldDescriptorProto.TYPE_MESSAGE
        stt = descriptor_pb2.FieldDescriptorProto.TYPE_STRING
        opt = descriptor_pb2.FieldDescriptorProto.LABEL_OPTIONAL

        def add(mname, fields):
            m = fdp.message_type.add(name=mname)
            for fnm, num, typ, tname in fields:
                f = m.field.add(name=fnm, number=num, type=typ, label=opt)
                if tname:
                    f.type_name = tname

        add("Vector3", [("x", 1, dbl, None), ("y", 2, dbl, None), ("z", 3, dbl, None)])
        add(
            "Quaternion",
            [("x", 1, dbl, None), ("y", 2, dbl, None), ("z", 3, dbl, None), ("w", 4, dbl, None)],
        )
        add(
            "Pose",
            [
                ("position", 1, msg, ".foxglove.Vector3"),
                ("orientation", 2, msg, ".foxglove.Quaternion"),
            ],
        )
        add(
            "PoseInFrame",
            [
                ("timestamp", 1, msg, ".google.protobuf.Timestamp"),
                ("frame_id", 2, stt, None),
                ("pose", 3, msg, ".foxglove.Pose"),
            ],
        )
        add(
            "LocationFix",
            [
                ("latitude", 1, dbl, None),
                ("longitude", 2, dbl, None),
                ("altitude", 3, dbl, None),
                ("timestamp", 6, msg, ".google.protobuf.Timestamp"),
                ("frame_id", 7, stt, None),
            ],
        )
        pool.Add(fdp)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(f"foxglove.{name}"))


# ------------------------------------------------------------------ MCAP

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
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    with open(tmp, "wb") as f:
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
    os.replace(tmp, path)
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


# ------------------------------------------------------------------ ULog (written from the spec)

_ULOG_MAGIC = b"ULog\x01\x12\x35"


def _ulog_msg(kind: bytes, payload: bytes) -> bytes:
    # Every ULog message: uint16 size of the payload, uint8 type, payload.
    return struct.pack("<HB", len(payload), kind[0]) + payload


def write_ulog(
    path: str | Path, t_ns: np.ndarray, positions: np.ndarray, orientations: np.ndarray
) -> Path:
    """Write a minimal PX4 ULog with ``vehicle_local_position`` and ``vehicle_attitude``.

    Format (docs.px4.io "ULog File Format", version 1): a 16-byte header (magic
    ``ULog\\x01\\x12\\x35``, version byte 1, uint64 start time in us), a Flag Bits message
    ('B': 8 compat + 8 incompat flag bytes + 3 uint64 appended offsets), Format messages
    ('F': ``name:type field;...``), an Info message ('I': ``char[N] sys_name``), then per topic
    an Add Logged message ('A': uint8 multi id, uint16 msg id, name) and Data messages
    ('D': uint16 msg id + the packed fields, first field ``uint64_t timestamp``).
    Inputs are ENU/FLU; the log holds NED/FRD as PX4 does.
    """
    path = Path(path)
    t_us = (np.asarray(t_ns, dtype=np.int64) // 1000).astype(np.uint64)
    ned = enu_to_ned(np.asarray(positions, dtype=np.float64))
    q = quat_enu_flu_to_ned_frd(np.asarray(orientations, dtype=np.float64))
    heading = yaw_from_quat(q)  # yaw about the NED down axis
    out = bytearray()
    out += _ULOG_MAGIC + bytes([1]) + struct.pack("<Q", int(t_us[0]) if len(t_us) else 0)
    out += _ulog_msg(b"B", bytes(8) + bytes(8) + struct.pack("<3Q", 0, 0, 0))
    fmt_lp = (
        b"vehicle_local_position:uint64_t timestamp;bool xy_valid;bool z_valid;"
        b"float x;float y;float z;float vx;float vy;float vz;float heading;"
    )
    fmt_att = b"vehicle_attitude:uint64_t timestamp;float[4] q;"
    out += _ulog_msg(b"F", fmt_lp)
    out += _ulog_msg(b"F", fmt_att)
    key = b"char[7] sys_name"
    out += _ulog_msg(b"I", bytes([len(key)]) + key + b"nkbench")
    out += _ulog_msg(b"A", struct.pack("<BH", 0, 0) + b"vehicle_local_position")
    out += _ulog_msg(b"A", struct.pack("<BH", 0, 1) + b"vehicle_attitude")
    vel = np.zeros_like(ned)
    if len(ned) > 1:
        dt = np.diff(t_us.astype(np.float64)) / 1e6
        vel[:-1] = np.diff(ned, axis=0) / np.where(dt > 0, dt, 1.0)[:, None]
        vel[-1] = vel[-2]
    for i in range(len(t_us)):
        lp = struct.pack("<QBB7f", int(t_us[i]), 1, 1, *ned[i], *vel[i], heading[i])
        out += _ulog_msg(b"D", struct.pack("<H", 0) + lp)
        out += _ulog_msg(b"D", struct.pack("<H", 1) + struct.pack("<Q4f", int(t_us[i]), *q[i]))
    _atomic_write_bytes(path, bytes(out))
    return path


# ------------------------------------------------------------------ text trajectories


def write_tum(path: str | Path, t_ns, positions, orientations) -> Path:
    """TUM: ``timestamp tx ty tz qx qy qz qw`` per line (seconds)."""
    lines = ["# timestamp tx ty tz qx qy qz qw"]
    for t, p, q in zip(np.asarray(t_ns), positions, orientations, strict=True):
        lines.append(
            f"{int(t) // 10**9}.{int(t) % 10**9:09d} "
            + " ".join(repr(float(v)) for v in (*p, q[1], q[2], q[3], q[0]))
        )
    _atomic_write_text(Path(path), "\n".join(lines) + "\n")
    return Path(path)


def write_euroc(path: str | Path, t_ns, positions, orientations) -> Path:
    """EuRoC ground-truth CSV (ns timestamps; velocity and bias columns zero)."""
    head = (
        "#timestamp, p_RS_R_x [m], p_RS_R_y [m], p_RS_R_z [m], q_RS_w [], q_RS_x [], "
        "q_RS_y [], q_RS_z [], v_RS_R_x [m s^-1], v_RS_R_y [m s^-1], v_RS_R_z [m s^-1], "
        "b_w_RS_S_x [rad s^-1], b_w_RS_S_y [rad s^-1], b_w_RS_S_z [rad s^-1], "
        "b_a_RS_S_x [m s^-2], b_a_RS_S_y [m s^-2], b_a_RS_S_z [m s^-2]"
    )
    lines = [head]
    for t, p, q in zip(np.asarray(t_ns), positions, orientations, strict=True):
        vals = [repr(float(v)) for v in (*p, *q)] + ["0.0"] * 9
        lines.append(f"{int(t)}," + ",".join(vals))
    _atomic_write_text(Path(path), "\n".join(lines) + "\n")
    return Path(path)


def write_kitti(path: str | Path, t_ns, positions, orientations, times: bool = True) -> Path:
    """KITTI poses (camera frame 3x4 [R|t] per line) and, optionally, ``<stem>_times.txt``."""
    from nkbench.convert.frames import KITTI_CAM_TO_FLU

    c = KITTI_CAM_TO_FLU
    r = quat_to_matrix(np.asarray(orientations, dtype=np.float64))
    rc = np.einsum("ji,njk,kl->nil", c, r, c)  # C^T R C
    tc = np.asarray(positions, dtype=np.float64) @ c  # C^T t
    lines = [
        " ".join(repr(float(v)) for v in np.concatenate([rc[i], tc[i][:, None]], 1).ravel())
        for i in range(len(tc))
    ]
    path = Path(path)
    _atomic_write_text(path, "\n".join(lines) + "\n")
    if times:
        t0 = int(np.asarray(t_ns)[0])
        _atomic_write_text(
            path.with_name(f"{path.stem}_times.txt"),
            "\n".join(f"{(int(t) - t0) / 1e9:.9f}" for t in np.asarray(t_ns)) + "\n",
        )
    return path


# ------------------------------------------------------------------ TravelUAV folders


def write_traveluav_episode(
    folder: str | Path,
    t_ns: np.ndarray,
    positions: np.ndarray,
    orientations: np.ndarray,
    *,
    instruction: str = "",
    target_category: str | None = None,
    target_description: str | None = None,
    target_position: np.ndarray | None = None,
    features: np.ndarray | None = None,
    views: dict[str, Any] | None = None,
) -> Path:
    """Write one TravelUAV episode folder (AirSim NED; quaternions stored x, y, z, w).

    View features, which TravelUAV does not log, go into an ``nkbench`` key of each log
    frame (TravelUAV's own readers ignore unknown keys).
    """
    folder = Path(folder)
    ned = enu_to_ned(np.asarray(positions, dtype=np.float64))
    q = quat_enu_flu_to_ned_frd(np.asarray(orientations, dtype=np.float64))
    q_xyzw = q[:, [1, 2, 3, 0]]
    for i in range(len(ned)):
        frame = {
            "timestamp": int(t_ns[i]),
            "sensors": {"state": {"position": ned[i].tolist(), "orientation": q_xyzw[i].tolist()}},
        }
        if features is not None:
            frame["nkbench"] = {"features": np.asarray(features[i], np.float64).ravel().tolist()}
        _atomic_write_text(folder / "log" / f"{i:06d}.json", json.dumps(frame))
    mark = {
        "object_name": target_category or "",
        "target": {
            "position": None
            if target_position is None
            else enu_to_ned(np.asarray(target_position, np.float64)).tolist()
        },
    }
    _atomic_write_text(folder / "mark.json", json.dumps(mark))
    _atomic_write_text(
        folder / "object_description.json",
        json.dumps([target_description] if target_description else []),
    )
    idx = list(range(0, len(ned), IMAGE_EVERY))
    if idx[-1] != len(ned) - 1:
        idx.append(len(ned) - 1)
    yaw0 = float(yaw_from_quat(q[0]))
    c, s = np.cos(yaw0), np.sin(yaw0)
    rel = []
    for i in idx:
        d = ned[i] - ned[0]
        rel.append(
            [
                c * d[0] + s * d[1],
                -s * d[0] + c * d[1],
                d[2],
                0.0,
                0.0,
                float(yaw_from_quat(q[i])) - yaw0,
            ]
        )
    raw = [[*ned[i].tolist(), *q_xyzw[i].tolist()] for i in range(len(ned))]
    merged = {
        "trajectory": rel,
        "trajectory_raw": [raw[i] for i in idx],
        "trajectory_raw_detailed": raw,
        "index": idx,
        "length": path_length(ned),
        "conversations": [
            {"from": "human", "value": "<image>\n" + instruction},
            {"from": "gpt", "value": ""},
        ],
    }
    if views is not None and features is not None:
        merged["nkbench_views"] = views
    _atomic_write_text(folder / "merged_data.json", json.dumps(merged))
    return folder


# ------------------------------------------------------------------ from a dataset


def write_logs(
    dataset,
    out_dir: str | Path,
    kind: str,
    split: str | None = None,
    limit: int | None = None,
) -> list[Path]:
    """Write each episode of ``dataset`` as a raw flight log of ``kind``.

    Args:
        dataset: An :class:`nkbench.dataset.Dataset`.
        out_dir: Output directory (created).
        kind: One of :data:`LOG_KINDS`.
        split: Only this split.
        limit: At most this many episodes.

    Returns:
        The written files (TravelUAV: episode folders ``<scene>/<episode_id>``).
    """
    if kind not in LOG_KINDS:
        raise ValueError(f"unknown log kind {kind!r}; choose from {LOG_KINDS}")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    idx = dataset.episodes(split)["episode_index"].tolist()
    if limit is not None:
        idx = idx[:limit]
    views = dataset.info.get("views")
    written = []
    for ep in (e for i in range(0, len(idx), 64) for e in dataset.load_episodes(idx[i : i + 64])):
        m = ep.meta
        t_ns = np.round(np.asarray(ep.timestamps) * 1e9).astype(np.int64)
        feats = None if ep.features is None else ep.features.reshape(ep.n_steps, -1)
        tp = m.get("target_position")
        tp = None if tp is None else np.asarray(tp, dtype=np.float64)
        meta = {
            "episode_id": m["episode_id"],
            "instruction": m.get("instruction") or "",
            "target_category": m.get("target_category"),
            "target_description": m.get("target_description"),
            "target_position": tp,
            "scene_id": m.get("scene_id"),
        }
        stem = str(m["episode_id"])
        if kind == "mcap":
            written.append(
                write_pose_mcap(
                    out_dir / f"{stem}.mcap",
                    t_ns,
                    ep.positions,
                    ep.orientations,
                    features=feats,
                    views=views if feats is not None else None,
                    episode_meta=meta,
                )
            )
        elif kind == "traveluav":
            scene = str(m.get("scene_id") or "map")
            written.append(
                write_traveluav_episode(
                    out_dir / scene / stem,
                    t_ns,
                    ep.positions,
                    ep.orientations,
                    instruction=meta["instruction"],
                    target_category=meta["target_category"],
                    target_description=meta["target_description"],
                    target_position=tp,
                    features=feats,
                    views=views if feats is not None else None,
                )
            )
        elif kind == "ulog":
            written.append(write_ulog(out_dir / f"{stem}.ulg", t_ns, ep.positions, ep.orientations))
        elif kind == "tum":
            written.append(write_tum(out_dir / f"{stem}.txt", t_ns, ep.positions, ep.orientations))
        elif kind == "euroc":
            written.append(
                write_euroc(out_dir / f"{stem}.csv", t_ns, ep.positions, ep.orientations)
            )
        else:
            written.append(
                write_kitti(out_dir / f"{stem}.txt", t_ns, ep.positions, ep.orientations)
            )
    return written
