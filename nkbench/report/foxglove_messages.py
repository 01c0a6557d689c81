"""Foxglove protobuf messages built from numpy data for the MCAP export: the schema classes
(imported on use), poses, frame transforms, logs and the scene's lines, spheres and texts."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from nkbench.errors import ReportError

# RGBA of the scene lines (Foxglove draws them as given).
COLORS = {
    "reference": (0.2, 0.8, 0.2, 1.0),
    "flown": (0.15, 0.45, 1.0, 1.0),
    "estimated": (1.0, 0.6, 0.1, 1.0),
    "target": (1.0, 0.1, 0.1, 0.9),
    "start": (1.0, 1.0, 1.0, 0.9),
    "stop": (0.8, 0.1, 0.8, 0.9),
    "target_object": (1.0, 0.15, 0.15, 0.6),
}


def foxglove_classes() -> Any:
    """The Foxglove protobuf classes (imported on use: only the export needs them)."""
    try:
        import foxglove_schemas_protobuf as fg  # noqa: F401
        from foxglove_schemas_protobuf import (
            Color_pb2,
            CubePrimitive_pb2,
            CylinderPrimitive_pb2,
            FrameTransform_pb2,
            Grid_pb2,
            KeyValuePair_pb2,
            LinePrimitive_pb2,
            Log_pb2,
            PackedElementField_pb2,
            Point3_pb2,
            Pose_pb2,
            PoseInFrame_pb2,
            PosesInFrame_pb2,
            Quaternion_pb2,
            RawImage_pb2,
            SceneEntity_pb2,
            SceneEntityDeletion_pb2,
            SceneUpdate_pb2,
            SpherePrimitive_pb2,
            TextPrimitive_pb2,
            Vector2_pb2,
            Vector3_pb2,
        )
    except ImportError:
        raise ReportError(
            "the mcap export needs foxglove-schemas-protobuf (pip install foxglove-schemas-protobuf)"
        ) from None
    return {
        "Color": Color_pb2.Color,
        "Cube": CubePrimitive_pb2.CubePrimitive,
        "Cylinder": CylinderPrimitive_pb2.CylinderPrimitive,
        "FrameTransform": FrameTransform_pb2.FrameTransform,
        "Grid": Grid_pb2.Grid,
        "KeyValuePair": KeyValuePair_pb2.KeyValuePair,
        "Line": LinePrimitive_pb2.LinePrimitive,
        "Log": Log_pb2.Log,
        "Point3": Point3_pb2.Point3,
        "Pose": Pose_pb2.Pose,
        "PoseInFrame": PoseInFrame_pb2.PoseInFrame,
        "PackedElementField": PackedElementField_pb2.PackedElementField,
        "PosesInFrame": PosesInFrame_pb2.PosesInFrame,
        "Quaternion": Quaternion_pb2.Quaternion,
        "RawImage": RawImage_pb2.RawImage,
        "SceneEntity": SceneEntity_pb2.SceneEntity,
        "SceneEntityDeletion": SceneEntityDeletion_pb2.SceneEntityDeletion,
        "SceneUpdate": SceneUpdate_pb2.SceneUpdate,
        "Sphere": SpherePrimitive_pb2.SpherePrimitive,
        "Text": TextPrimitive_pb2.TextPrimitive,
        "Vector2": Vector2_pb2.Vector2,
        "Vector3": Vector3_pb2.Vector3,
    }


def yaw_quaternion(yaw: float) -> tuple[float, float, float, float]:
    """(x, y, z, w) of a rotation by ``yaw`` about +z (ENU, counter-clockwise from +x)."""
    return (0.0, 0.0, math.sin(yaw / 2.0), math.cos(yaw / 2.0))


class MessageBuilder:
    """Small constructors of Foxglove messages over numpy data."""

    def __init__(self) -> None:
        self.m = foxglove_classes()

    def stamp(self, msg: Any, t_ns: int) -> Any:
        msg.timestamp.FromNanoseconds(int(t_ns))
        return msg

    def pose(self, p: np.ndarray, yaw: float) -> Any:
        x, y, z, w = yaw_quaternion(float(yaw))
        m = self.m
        return m["Pose"](
            position=m["Vector3"](x=float(p[0]), y=float(p[1]), z=float(p[2])),
            orientation=m["Quaternion"](x=x, y=y, z=z, w=w),
        )

    def pose_in_frame(self, t_ns: int, frame: str, p: np.ndarray, yaw: float) -> Any:
        msg = self.m["PoseInFrame"](frame_id=frame, pose=self.pose(p, yaw))
        return self.stamp(msg, t_ns)

    def poses(self, t_ns: int, frame: str, pts: np.ndarray, yaws: np.ndarray) -> Any:
        msg = self.m["PosesInFrame"](
            frame_id=frame, poses=[self.pose(p, y) for p, y in zip(pts, yaws, strict=True)]
        )
        return self.stamp(msg, t_ns)

    def transform(self, t_ns: int, p: np.ndarray, yaw: float) -> Any:
        x, y, z, w = yaw_quaternion(float(yaw))
        m = self.m
        msg = m["FrameTransform"](
            parent_frame_id="world",
            child_frame_id="drone",
            translation=m["Vector3"](x=float(p[0]), y=float(p[1]), z=float(p[2])),
            rotation=m["Quaternion"](x=x, y=y, z=z, w=w),
        )
        return self.stamp(msg, t_ns)

    def log(self, t_ns: int, name: str, text: str, level: int = 2) -> Any:
        # Log.Level: 1 DEBUG, 2 INFO, 3 WARNING.
        return self.stamp(self.m["Log"](level=level, message=text, name=name), t_ns)

    def color(self, key: str) -> Any:
        r, g, b, a = COLORS[key]
        return self.m["Color"](r=r, g=g, b=b, a=a)

    def line(self, pts: np.ndarray, key: str, thickness: float) -> Any:
        m = self.m
        return m["Line"](
            type=0,  # LINE_STRIP
            thickness=thickness,
            scale_invariant=True,
            points=[m["Point3"](x=float(p[0]), y=float(p[1]), z=float(p[2])) for p in pts],
            color=self.color(key),
        )

    def sphere(self, p: np.ndarray, key: str, size: float) -> Any:
        m = self.m
        return m["Sphere"](
            pose=self.pose(p, 0.0),
            size=m["Vector3"](x=size, y=size, z=size),
            color=self.color(key),
        )

    def text(self, p: np.ndarray, text: str) -> Any:
        m = self.m
        return m["Text"](
            pose=self.pose(p + np.array([0.0, 0.0, 3.0]), 0.0),
            billboard=True,
            font_size=14.0,
            scale_invariant=True,
            color=m["Color"](r=1.0, g=1.0, b=1.0, a=1.0),
            text=text,
        )
