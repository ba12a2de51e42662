"""ROS 2 message definitions (``ros2msg`` schema text) of the standard types a recording uses.

Each text is the full definition as rosbag2 / mcap-ros2-support store it: the main message,
then every dependent definition after a line of 80 ``=`` and a ``MSG: pkg/Name`` line.
Only standard ROS 2 (Humble) types are used, so rosbags, Foxglove and ``ros2 bag`` read them.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import Protocol

_SEP = "=" * 80

_DEFS: dict[str, str] = {
    "builtin_interfaces/Time": "int32 sec\nuint32 nanosec\n",
    "std_msgs/Header": "builtin_interfaces/Time stamp\nstring frame_id\n",
    "sensor_msgs/Image": (
        "std_msgs/Header header\n"
        "uint32 height\n"
        "uint32 width\n"
        "string encoding\n"
        "uint8 is_bigendian\n"
        "uint32 step\n"
        "uint8[] data\n"
    ),
    "sensor_msgs/CompressedImage": "std_msgs/Header header\nstring format\nuint8[] data\n",
    "sensor_msgs/RegionOfInterest": (
        "uint32 x_offset\nuint32 y_offset\nuint32 height\nuint32 width\nbool do_rectify\n"
    ),
    "sensor_msgs/CameraInfo": (
        "std_msgs/Header header\n"
        "uint32 height\n"
        "uint32 width\n"
        "string distortion_model\n"
        "float64[] d\n"
        "float64[9] k\n"
        "float64[9] r\n"
        "float64[12] p\n"
        "uint32 binning_x\n"
        "uint32 binning_y\n"
        "RegionOfInterest roi\n"
    ),
    "geometry_msgs/Vector3": "float64 x\nfloat64 y\nfloat64 z\n",
    "geometry_msgs/Point": "float64 x\nfloat64 y\nfloat64 z\n",
    "geometry_msgs/Quaternion": "float64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n",
    "geometry_msgs/Transform": "Vector3 translation\nQuaternion rotation\n",
    "geometry_msgs/TransformStamped": (
        "std_msgs/Header header\nstring child_frame_id\nTransform transform\n"
    ),
    "geometry_msgs/Pose": "Point position\nQuaternion orientation\n",
    "tf2_msgs/TFMessage": "geometry_msgs/TransformStamped[] transforms\n",
    "nav_msgs/MapMetaData": (
        "builtin_interfaces/Time map_load_time\n"
        "float32 resolution\n"
        "uint32 width\n"
        "uint32 height\n"
        "geometry_msgs/Pose origin\n"
    ),
    "nav_msgs/OccupancyGrid": "std_msgs/Header header\nnav_msgs/MapMetaData info\nint8[] data\n",
    "diagnostic_msgs/KeyValue": "string key\nstring value\n",
    "diagnostic_msgs/DiagnosticStatus": (
        "byte OK=0\n"
        "byte WARN=1\n"
        "byte ERROR=2\n"
        "byte STALE=3\n"
        "byte level\n"
        "string name\n"
        "string message\n"
        "string hardware_id\n"
        "KeyValue[] values\n"
    ),
    "diagnostic_msgs/DiagnosticArray": "std_msgs/Header header\nDiagnosticStatus[] status\n",
}

_DEPS: dict[str, list[str]] = {
    "std_msgs/Header": ["builtin_interfaces/Time"],
    "sensor_msgs/Image": ["std_msgs/Header"],
    "sensor_msgs/CompressedImage": ["std_msgs/Header"],
    "sensor_msgs/CameraInfo": ["std_msgs/Header", "sensor_msgs/RegionOfInterest"],
    "geometry_msgs/Transform": ["geometry_msgs/Vector3", "geometry_msgs/Quaternion"],
    "geometry_msgs/TransformStamped": ["std_msgs/Header", "geometry_msgs/Transform"],
    "geometry_msgs/Pose": ["geometry_msgs/Point", "geometry_msgs/Quaternion"],
    "tf2_msgs/TFMessage": ["geometry_msgs/TransformStamped"],
    "nav_msgs/MapMetaData": ["builtin_interfaces/Time", "geometry_msgs/Pose"],
    "nav_msgs/OccupancyGrid": ["std_msgs/Header", "nav_msgs/MapMetaData"],
    "diagnostic_msgs/DiagnosticStatus": ["diagnostic_msgs/KeyValue"],
    "diagnostic_msgs/DiagnosticArray": ["std_msgs/Header", "diagnostic_msgs/DiagnosticStatus"],
}


def _closure(name: str) -> list[str]:
    """Dependencies of ``name`` (depth first, each once, without ``name`` itself)."""
    out: list[str] = []

    def visit(n: str) -> None:
        for d in _DEPS.get(n, []):
            if d not in out:
                out.append(d)
                visit(d)

    visit(name)
    return out


def full_msgdef(name: str) -> str:
    """The full ros2msg schema text of ``pkg/Name`` (or ``pkg/msg/Name``) with its dependencies."""
    short = name.replace("/msg/", "/")
    if short not in _DEFS:
        raise KeyError(f"no message definition for {name}")
    parts = [_DEFS[short]]
    for dep in _closure(short):
        parts.append(f"{_SEP}\nMSG: {dep}\n{_DEFS[dep]}")
    return "\n".join(parts)


IMAGE = "sensor_msgs/msg/Image"
COMPRESSED_IMAGE = "sensor_msgs/msg/CompressedImage"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"
OCCUPANCY_GRID = "nav_msgs/msg/OccupancyGrid"
SWEEP_MARKER = "diagnostic_msgs/msg/DiagnosticArray"
"""The sweep marker: one DiagnosticStatus named ``hcviz/sweep`` whose key/values are
``sweep_id, waypoint, start_ns, end_ns, pattern`` (see docs/recording-format.md)."""

IMAGE_MSGDEF = full_msgdef(IMAGE)
COMPRESSED_IMAGE_MSGDEF = full_msgdef(COMPRESSED_IMAGE)
CAMERA_INFO_MSGDEF = full_msgdef(CAMERA_INFO)
TF_MESSAGE_MSGDEF = full_msgdef(TF_MESSAGE)
OCCUPANCY_GRID_MSGDEF = full_msgdef(OCCUPANCY_GRID)
SWEEP_MARKER_MSGDEF = full_msgdef(SWEEP_MARKER)

MSGDEFS: dict[str, str] = {
    IMAGE: IMAGE_MSGDEF,
    COMPRESSED_IMAGE: COMPRESSED_IMAGE_MSGDEF,
    CAMERA_INFO: CAMERA_INFO_MSGDEF,
    TF_MESSAGE: TF_MESSAGE_MSGDEF,
    OCCUPANCY_GRID: OCCUPANCY_GRID_MSGDEF,
    SWEEP_MARKER: SWEEP_MARKER_MSGDEF,
}
"""Schema name (``pkg/msg/Name``) → full ros2msg text."""


# What the readers use of a decoded message (mcap-ros2's and rosbags' message objects alike).
class TimeMsg(Protocol):
    """builtin_interfaces/Time."""

    sec: int
    nanosec: int


class HeaderMsg(Protocol):
    """std_msgs/Header."""

    stamp: TimeMsg
    frame_id: str


class CameraInfoMsg(Protocol):
    """sensor_msgs/CameraInfo (the fields read)."""

    header: HeaderMsg
    width: int
    height: int
    k: Iterable[float]
    """The 3 × 3 camera matrix, row-major."""


class ImageMsg(Protocol):
    """sensor_msgs/Image."""

    header: HeaderMsg
    height: int
    width: int
    encoding: str
    is_bigendian: int
    step: int
    data: bytes


class CompressedImageMsg(Protocol):
    """sensor_msgs/CompressedImage."""

    header: HeaderMsg
    format: str
    data: bytes


class Vector3Msg(Protocol):
    """geometry_msgs/Vector3."""

    x: float
    y: float
    z: float


class QuaternionMsg(Protocol):
    """geometry_msgs/Quaternion."""

    x: float
    y: float
    z: float
    w: float


class TransformMsg(Protocol):
    """geometry_msgs/Transform."""

    translation: Vector3Msg
    rotation: QuaternionMsg


class TransformStampedMsg(Protocol):
    """geometry_msgs/TransformStamped."""

    header: HeaderMsg
    child_frame_id: str
    transform: TransformMsg


class TFMessageMsg(Protocol):
    """tf2_msgs/TFMessage."""

    transforms: Sequence[TransformStampedMsg]
