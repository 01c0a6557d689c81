"""ROS 2 message definitions (``ros2msg`` text, as rosbag2 stores them in MCAP schemas).

Used by the log writers and tests to produce files the way ROS 2 tools do: each schema is
the message's own definition followed by its dependencies, separated by ``=`` lines and
``MSG: pkg/msg/Type`` headers. Field lists match the upstream ROS 2 (Humble+) and px4_msgs
(PX4 v1.14/v1.15) definitions; comments are trimmed.
"""

from __future__ import annotations

_SEP = "=" * 80

_DEFS = {
    "builtin_interfaces/msg/Time": "int32 sec\nuint32 nanosec\n",
    "std_msgs/msg/Header": "builtin_interfaces/Time stamp\nstring frame_id\n",
    "geometry_msgs/msg/Point": "float64 x\nfloat64 y\nfloat64 z\n",
    "geometry_msgs/msg/Vector3": "float64 x\nfloat64 y\nfloat64 z\n",
    "geometry_msgs/msg/Quaternion": ("float64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n"),
    "geometry_msgs/msg/Pose": "Point position\nQuaternion orientation\n",
    "geometry_msgs/msg/PoseStamped": "std_msgs/Header header\nPose pose\n",
    "geometry_msgs/msg/PoseWithCovariance": "Pose pose\nfloat64[36] covariance\n",
    "geometry_msgs/msg/PoseWithCovarianceStamped": (
        "std_msgs/Header header\nPoseWithCovariance pose\n"
    ),
    "geometry_msgs/msg/Twist": "Vector3 linear\nVector3 angular\n",
    "geometry_msgs/msg/TwistWithCovariance": "Twist twist\nfloat64[36] covariance\n",
    "geometry_msgs/msg/Transform": "Vector3 translation\nQuaternion rotation\n",
    "geometry_msgs/msg/TransformStamped": (
        "std_msgs/Header header\nstring child_frame_id\nTransform transform\n"
    ),
    "nav_msgs/msg/Odometry": (
        "std_msgs/Header header\nstring child_frame_id\n"
        "geometry_msgs/PoseWithCovariance pose\ngeometry_msgs/TwistWithCovariance twist\n"
    ),
    "tf2_msgs/msg/TFMessage": "geometry_msgs/TransformStamped[] transforms\n",
    "sensor_msgs/msg/NavSatStatus": (
        "int8 STATUS_NO_FIX = -1\nint8 STATUS_FIX = 0\nint8 status\n"
        "uint16 SERVICE_GPS = 1\nuint16 service\n"
    ),
    "sensor_msgs/msg/NavSatFix": (
        "std_msgs/Header header\nNavSatStatus status\nfloat64 latitude\nfloat64 longitude\n"
        "float64 altitude\nfloat64[9] position_covariance\n"
        "uint8 COVARIANCE_TYPE_UNKNOWN = 0\nuint8 position_covariance_type\n"
    ),
    "sensor_msgs/msg/CompressedImage": "std_msgs/Header header\nstring format\nuint8[] data\n",
    "std_msgs/msg/String": "string data\n",
    "std_msgs/msg/MultiArrayDimension": "string label\nuint32 size\nuint32 stride\n",
    "std_msgs/msg/MultiArrayLayout": "MultiArrayDimension[] dim\nuint32 data_offset\n",
    "std_msgs/msg/Float32MultiArray": "MultiArrayLayout layout\nfloat32[] data\n",
    "px4_msgs/msg/VehicleOdometry": (
        "uint32 MESSAGE_VERSION = 0\n"
        "uint64 timestamp\nuint64 timestamp_sample\n"
        "uint8 POSE_FRAME_UNKNOWN = 0\nuint8 POSE_FRAME_NED = 1\nuint8 POSE_FRAME_FRD = 2\n"
        "uint8 pose_frame\nfloat32[3] position\nfloat32[4] q\n"
        "uint8 VELOCITY_FRAME_UNKNOWN = 0\nuint8 VELOCITY_FRAME_NED = 1\n"
        "uint8 VELOCITY_FRAME_FRD = 2\nuint8 VELOCITY_FRAME_BODY_FRD = 3\n"
        "uint8 velocity_frame\nfloat32[3] velocity\nfloat32[3] angular_velocity\n"
        "float32[3] position_variance\nfloat32[3] orientation_variance\n"
        "float32[3] velocity_variance\nuint8 reset_counter\nint8 quality\n"
    ),
    "px4_msgs/msg/VehicleLocalPosition": (
        "uint64 timestamp\nuint64 timestamp_sample\n"
        "bool xy_valid\nbool z_valid\nbool v_xy_valid\nbool v_z_valid\n"
        "float32 x\nfloat32 y\nfloat32 z\nfloat32[2] delta_xy\nuint8 xy_reset_counter\n"
        "float32 delta_z\nuint8 z_reset_counter\n"
        "float32 vx\nfloat32 vy\nfloat32 vz\nfloat32 z_deriv\nfloat32[2] delta_vxy\n"
        "uint8 vxy_reset_counter\nfloat32 delta_vz\nuint8 vz_reset_counter\n"
        "float32 ax\nfloat32 ay\nfloat32 az\n"
        "float32 heading\nfloat32 delta_heading\nuint8 heading_reset_counter\n"
        "bool heading_good_for_control\nbool xy_global\nbool z_global\n"
        "uint64 ref_timestamp\nfloat64 ref_lat\nfloat64 ref_lon\nfloat32 ref_alt\n"
        "float32 dist_bottom\nbool dist_bottom_valid\nuint8 dist_bottom_sensor_bitfield\n"
        "float32 eph\nfloat32 epv\nfloat32 evh\nfloat32 evv\nbool dead_reckoning\n"
        "float32 vxy_max\nfloat32 vz_max\nfloat32 hagl_min\nfloat32 hagl_max\n"
    ),
}

_DEPS = {
    "std_msgs/msg/Header": ["builtin_interfaces/msg/Time"],
    "geometry_msgs/msg/Pose": ["geometry_msgs/msg/Point", "geometry_msgs/msg/Quaternion"],
    "geometry_msgs/msg/PoseStamped": ["std_msgs/msg/Header", "geometry_msgs/msg/Pose"],
    "geometry_msgs/msg/PoseWithCovariance": ["geometry_msgs/msg/Pose"],
    "geometry_msgs/msg/PoseWithCovarianceStamped": [
        "std_msgs/msg/Header",
        "geometry_msgs/msg/PoseWithCovariance",
    ],
    "geometry_msgs/msg/Twist": ["geometry_msgs/msg/Vector3"],
    "geometry_msgs/msg/TwistWithCovariance": ["geometry_msgs/msg/Twist"],
    "geometry_msgs/msg/Transform": ["geometry_msgs/msg/Vector3", "geometry_msgs/msg/Quaternion"],
    "geometry_msgs/msg/TransformStamped": ["std_msgs/msg/Header", "geometry_msgs/msg/Transform"],
    "nav_msgs/msg/Odometry": [
        "std_msgs/msg/Header",
        "geometry_msgs/msg/PoseWithCovariance",
        "geometry_msgs/msg/TwistWithCovariance",
    ],
    "tf2_msgs/msg/TFMessage": ["geometry_msgs/msg/TransformStamped"],
    "sensor_msgs/msg/NavSatFix": ["std_msgs/msg/Header", "sensor_msgs/msg/NavSatStatus"],
    "sensor_msgs/msg/CompressedImage": ["std_msgs/msg/Header"],
    "std_msgs/msg/MultiArrayLayout": ["std_msgs/msg/MultiArrayDimension"],
    "std_msgs/msg/Float32MultiArray": ["std_msgs/msg/MultiArrayLayout"],
}


def _closure(name: str) -> list[str]:
    out: list[str] = []

    def visit(n: str) -> None:
        for d in _DEPS.get(n, []):
            if d not in out:
                out.append(d)
                visit(d)

    visit(name)
    return out


def msgdef(name: str) -> str:
    """The ``ros2msg`` schema text of ``name`` with its dependencies appended."""
    if name not in _DEFS:
        raise KeyError(f"no bundled message definition for {name}")
    parts = [_DEFS[name].rstrip("\n")]
    for dep in _closure(name):
        short = dep.replace("/msg/", "/")
        parts.append(f"{_SEP}\nMSG: {short}\n{_DEFS[dep].rstrip(chr(10))}")
    return "\n".join(parts) + "\n"


def names() -> list[str]:
    """Message types with a bundled definition."""
    return sorted(_DEFS)
