"""Write hcviz recordings: MCAP files of standard ROS 2 messages (CDR, ros2msg schemas).

See docs/recording-format.md for the topics, frames and encodings. The file is laid out as
rosbag2's MCAP storage plugin lays out a bag, so that ``ros2 bag info`` / ``ros2 bag play`` (with
``-s mcap``), Foxglove and rosbags read it as a recording of their own: profile ``ros2``, every
channel with its ``offered_qos_profiles`` (``/tf_static`` and ``/map`` transient-local, so that a
late subscriber still gets them) and ``topic_type_hash``, and a ``rosbag2`` metadata record
(``ROS_DISTRO`` and ``serialized_metadata``, the bag's metadata.yaml).

Messages are dicts in the ROS 2 field layout, serialised to CDR by rosbags (the ROS 2 Humble
typestore; the definitions used are the same in every ROS 2 distribution since). The writer finishes
the MCAP chunk in progress at every sweep marker, so a recording cut short (a crash, a full disk)
still holds every sweep completed before the cut, and the marker topic sits in tiny chunks of its
own (the sweep index reads only those). Only the public mcap API is used.
"""

from __future__ import annotations

import functools
import json
from collections.abc import Iterable, Mapping
from pathlib import Path
from types import TracebackType
from typing import Any, Literal

import cv2
import numpy as np
from mcap.well_known import MessageEncoding, Profile, SchemaEncoding
from mcap.writer import LIBRARY_IDENTIFIER, CompressionType
from mcap.writer import Writer as McapWriter

from hcviz.geometry import CameraIntrinsics, matrix_to_quat_xyzw
from hcviz.recording import msgdefs
from hcviz.recording.types import CAMERA_OPTICAL_FRAME, MAP_FRAME, OccupancyMap, StampedTransform

COLOR_TOPIC = "/head_xtion/rgb/image_color"
COLOR_COMPRESSED_TOPIC = "/head_xtion/rgb/image_color/compressed"
DEPTH_TOPIC = "/head_xtion/depth/image_raw"
DEPTH_COMPRESSED_TOPIC = "/head_xtion/depth/image_raw/compressed"
CAMERA_INFO_TOPIC = "/head_xtion/rgb/camera_info"
TF_TOPIC = "/tf"
TF_STATIC_TOPIC = "/tf_static"
MAP_TOPIC = "/map"
SWEEP_TOPIC = "/hcviz/sweep"
SIMULATOR_SOURCE = "simulator"
"""The ``source`` entry of the ``hcviz`` metadata record in recordings of hcviz's office simulator."""

JPEG_FORMAT = "rgb8; jpeg compressed bgr8"
"""image_transport's ``compressed`` format string for an rgb8 image sent as a JPEG."""
DEPTH_PNG_FORMAT = "16UC1; png compressed"
"""A 16-bit single-channel PNG of the depth in millimetres, 0 = no reading."""
SWEEP_STATUS_NAME = "hcviz/sweep"
"""Name of the DiagnosticStatus that carries a sweep marker."""

ColorEncoding = Literal["jpeg", "raw"]
DepthEncoding = Literal["png", "raw16", "raw32"]

ROS_DISTRO = "humble"
"""What the ``rosbag2`` metadata record names as the distribution: the message definitions are
Humble's (identical in every later distribution for the types used)."""
ROSBAG2_VERSION = 8
"""rosbag2 metadata version of ``serialized_metadata``: 8 is the last that stores QoS enums as
integers, which every rosbag2 (Humble's, and Jazzy's for a bag of version ≤ 8 or a bare MCAP) and
rosbags read."""

LATCHED_TOPICS = frozenset({TF_STATIC_TOPIC, MAP_TOPIC})
"""Topics offered transient-local (a late subscriber gets the last message), as tf2's static
broadcaster and map servers publish them."""

# rmw enums (rmw/types.h): history KEEP_LAST = 1; reliability RELIABLE = 1;
# durability TRANSIENT_LOCAL = 1, VOLATILE = 2; liveliness AUTOMATIC = 1.
_QOS_TEMPLATE = """- history: 1
  depth: {depth}
  reliability: 1
  durability: {durability}
  deadline:
    sec: 0
    nsec: 0
  lifespan:
    sec: 0
    nsec: 0
  liveliness: 1
  liveliness_lease_duration:
    sec: 0
    nsec: 0
  avoid_ros_namespace_conventions: false"""


def offered_qos_profiles(topic: str, latched: Iterable[str] = LATCHED_TOPICS) -> str:
    """The ``offered_qos_profiles`` YAML of a topic, as rosbag2 stores it (one profile, integer enums):
    reliable, keep-last; transient-local with depth 1 for the latched topics (``/tf_static``,
    ``/map``), volatile with depth 10 for the others. Deadline, lifespan and lease are 0 (unspecified:
    the player's defaults)."""
    if topic in set(latched):
        return _QOS_TEMPLATE.format(depth=1, durability=1)
    return _QOS_TEMPLATE.format(depth=10, durability=2)


def _yaml(value: Any, indent: int = 0) -> str:
    """Block-style YAML of nested dicts/lists/scalars (strings as JSON double-quoted scalars, which
    YAML reads as they are); enough for rosbag2's metadata, no YAML library needed."""
    pad = " " * indent
    if isinstance(value, Mapping):
        if not value:
            return "{}"
        lines = []
        for k, v in value.items():
            if isinstance(v, (Mapping, list)) and v:
                lines.append(f"{pad}{k}:\n{_yaml(v, indent + 2)}")
            else:
                lines.append(f"{pad}{k}: {_yaml(v)}")
        return "\n".join(lines)
    if isinstance(value, list):
        if not value:
            return "[]"
        lines = []
        for v in value:
            if isinstance(v, (Mapping, list)) and v:
                inner = _yaml(v, indent + 2)
                lines.append(f"{pad}- {inner[indent + 2 :]}")
            else:
                lines.append(f"{pad}- {_yaml(v)}")
        return "\n".join(lines)
    if isinstance(value, bool):
        return "true" if value else "false"
    if value is None:
        return "~"
    if isinstance(value, (int, float)):
        return repr(value)
    return json.dumps(str(value), ensure_ascii=False)


# -- CDR through rosbags ------------------------------------------------------------------------

_DTYPES = {"bool": np.bool_, "byte": np.uint8, "char": np.uint8, "octet": np.uint8}


@functools.lru_cache(maxsize=1)
def _typestore() -> Any:
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_HUMBLE)


def _field(ts: Any, desc: tuple[Any, Any], value: Any) -> Any:
    kind = int(desc[0])
    if kind == 1:  # BASE
        return value
    if kind == 2:  # NAME
        return _build(ts, desc[1], value)
    sub = desc[1][0]  # ARRAY (3) / SEQUENCE (4)
    if int(sub[0]) == 1 and sub[1][0] not in ("string", "wstring"):
        if isinstance(value, np.ndarray) and value.dtype == np.dtype(_DTYPES.get(sub[1][0], sub[1][0])):
            return np.ascontiguousarray(value).ravel()
        dtype = np.dtype(_DTYPES.get(sub[1][0], sub[1][0]))
        if isinstance(value, (bytes, bytearray, memoryview)):
            return np.frombuffer(value, dtype=dtype)
        return np.ascontiguousarray(np.asarray(value, dtype=dtype).ravel())
    if int(sub[0]) == 1:
        return [str(v) for v in value]
    return [_field(ts, sub, v) for v in value]


def _build(ts: Any, typename: str, value: Any) -> Any:
    if not isinstance(value, Mapping):
        return value  # already a rosbags message
    _consts, fields = ts.fielddefs[typename]
    try:
        return ts.types[typename](**{name: _field(ts, desc, value[name]) for name, desc in fields})
    except KeyError as exc:
        raise ValueError(f"{typename}: field {exc} missing") from None


def _typename(schema_name: str) -> str:
    pkg, _, name = schema_name.replace("/msg/", "/").partition("/")
    return f"{pkg}/msg/{name}"


def encode_message(schema_name: str, msg: Mapping[str, object]) -> bytes:
    """CDR bytes (little-endian, as ROS 2 publishes) of a message given as a dict in the ROS 2 field
    layout (``data`` fields may be bytes or numpy arrays). Raises ValueError on a missing field."""
    ts = _typestore()
    typename = _typename(schema_name)
    if typename not in ts.fielddefs:
        raise ValueError(f"unknown message type {schema_name}")
    return bytes(ts.serialize_cdr(_build(ts, typename, msg), typename))


def type_hash(schema_name: str) -> str:
    """The RIHS01 type hash of a message type (what Iron and later store as ``topic_type_hash``)."""
    try:
        return str(_typestore().hash_rihs01(_typename(schema_name)))
    except Exception:  # noqa: BLE001 - an older rosbags without the hash: leave it empty
        return ""


def stamp_msg(stamp_ns: int) -> dict[str, int]:
    """builtin_interfaces/Time of a nanosecond stamp."""
    sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
    return {"sec": sec, "nanosec": nsec}


def header_msg(stamp_ns: int, frame_id: str) -> dict[str, object]:
    """std_msgs/Header."""
    return {"stamp": stamp_msg(stamp_ns), "frame_id": frame_id}


def depth_to_mm(depth_m: np.ndarray) -> np.ndarray:
    """Depth in metres (NaN/≤0 = missing) → uint16 millimetres, 0 = missing (or beyond 65.535 m)."""
    d = np.asarray(depth_m, dtype=np.float32)
    mm = np.rint(d * 1000.0)
    ok = np.isfinite(mm) & (mm > 0) & (mm <= 65535)
    return np.where(ok, mm, 0).astype(np.uint16)


def transform_msg(t: StampedTransform) -> dict[str, object]:
    """geometry_msgs/TransformStamped of a StampedTransform."""
    m = np.asarray(t.matrix, dtype=np.float64)
    q = matrix_to_quat_xyzw(m[:3, :3])
    return {
        "header": header_msg(t.stamp_ns, t.parent),
        "child_frame_id": t.child,
        "transform": {
            "translation": {"x": float(m[0, 3]), "y": float(m[1, 3]), "z": float(m[2, 3])},
            "rotation": {"x": float(q[0]), "y": float(q[1]), "z": float(q[2]), "w": float(q[3])},
        },
    }


def camera_info_msg(stamp_ns: int, frame_id: str, k: CameraIntrinsics) -> dict[str, object]:
    """sensor_msgs/CameraInfo of pinhole intrinsics (no distortion)."""
    return {
        "header": header_msg(stamp_ns, frame_id),
        "height": int(k.height),
        "width": int(k.width),
        "distortion_model": "plumb_bob",
        "d": [0.0] * 5,
        "k": [k.fx, 0.0, k.cx, 0.0, k.fy, k.cy, 0.0, 0.0, 1.0],
        "r": [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        "p": [k.fx, 0.0, k.cx, 0.0, 0.0, k.fy, k.cy, 0.0, 0.0, 0.0, 1.0, 0.0],
        "binning_x": 0,
        "binning_y": 0,
        "roi": {"x_offset": 0, "y_offset": 0, "height": 0, "width": 0, "do_rectify": False},
    }


def occupancy_grid_msg(
    data: np.ndarray,
    resolution: float,
    origin_xy: tuple[float, float],
    stamp_ns: int,
    frame_id: str = MAP_FRAME,
) -> dict[str, object]:
    """nav_msgs/OccupancyGrid of a 2D int8 grid (row 0 at ``origin_xy``, rows along y, columns
    along x; values 0–100, −1 unknown)."""
    grid = np.asarray(data)
    if grid.ndim != 2:
        raise ValueError(f"occupancy data must be 2D, got shape {grid.shape}")
    rows, cols = grid.shape
    return {
        "header": header_msg(stamp_ns, frame_id),
        "info": {
            "map_load_time": stamp_msg(stamp_ns),
            "resolution": float(resolution),
            "width": int(cols),
            "height": int(rows),
            "origin": {
                "position": {"x": float(origin_xy[0]), "y": float(origin_xy[1]), "z": 0.0},
                "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0},
            },
        },
        "data": np.ascontiguousarray(grid, dtype=np.int8).ravel(),
    }


class RecordingWriter:
    """Writes a recording (context manager; ``close()`` finishes the MCAP summary).

    ``color_encoding``: ``"jpeg"`` (CompressedImage on ``.../image_color/compressed``) or
    ``"raw"`` (Image rgb8). ``depth_encoding``: ``"png"`` (CompressedImage, 16-bit PNG in mm),
    ``"raw16"`` (Image 16UC1 mm) or ``"raw32"`` (Image 32FC1 m). ``latched_topics``: the topics
    offered transient-local (default ``/tf_static`` and ``/map``). ``custom``: the ``hcviz`` metadata
    record's entries in place of the encodings (for a recording of messages another source
    serialised, :meth:`write_serialized`). ``source``: what made the data, in that record
    (``simulator`` for hcviz's office simulator: ``--detector auto`` reads it).
    """

    def __init__(
        self,
        path: str | Path,
        *,
        color_encoding: ColorEncoding = "jpeg",
        depth_encoding: DepthEncoding = "png",
        jpeg_quality: int = 90,
        png_compression: int = 1,
        latched_topics: Iterable[str] = LATCHED_TOPICS,
        file_name: str | None = None,
        custom: Mapping[str, str] | None = None,
        source: str | None = None,
    ) -> None:
        if color_encoding not in ("jpeg", "raw"):
            raise ValueError(f"color_encoding must be 'jpeg' or 'raw', not {color_encoding!r}")
        if depth_encoding not in ("png", "raw16", "raw32"):
            raise ValueError(f"depth_encoding must be 'png', 'raw16' or 'raw32', not {depth_encoding!r}")
        if not 1 <= int(jpeg_quality) <= 100:
            raise ValueError(f"jpeg_quality must be in 1..100, not {jpeg_quality}")
        self.path = Path(path)
        self.file_name = file_name or self.path.name
        """The name the rosbag2 metadata record lists: the file's final name when ``path`` is a
        temporary one that is renamed once complete."""
        self.color_encoding = color_encoding
        self.depth_encoding = depth_encoding
        self.jpeg_quality = int(jpeg_quality)
        self.png_compression = int(png_compression)
        self.latched_topics = frozenset(latched_topics)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._fh = open(self.path, "wb")  # noqa: SIM115 - closed in close()
        self._w = McapWriter(self._fh, compression=CompressionType.ZSTD)
        self._w.start(profile=Profile.ROS2, library=f"{LIBRARY_IDENTIFIER}; hcviz")
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, tuple[int, str]] = {}
        self._counts: dict[str, int] = {}
        self._t_min: int | None = None
        self._t_max: int | None = None
        self._static: dict[str, StampedTransform] = {}
        self._pending_static = False
        self._closed = False
        self.frames_written = 0
        self.sweeps_written = 0
        self._custom = {
            "format": "hcviz-recording",
            "version": "1",
            "color_encoding": color_encoding,
            "depth_encoding": depth_encoding,
            "jpeg_quality": str(self.jpeg_quality),
        }
        if custom is not None:  # a recording of what another source sent: its own description
            self._custom = {
                "format": "hcviz-recording",
                "version": "1",
                **{str(k): str(v) for k, v in custom.items()},
            }
        if source is not None:  # what made the data: ``simulator`` for hcviz's office simulator
            self._custom["source"] = str(source)
        self._w.add_metadata("hcviz", dict(self._custom))

    # -- plumbing -----------------------------------------------------------------------------

    def _channel(self, topic: str, schema: str, schema_text: bytes | None = None) -> int:
        known = self._channels.get(topic)
        if known is not None:
            if known[1] != schema:
                raise ValueError(f"{self.path}: topic {topic} has type {known[1]}, not {schema}")
            return known[0]
        sid = self._schemas.get(schema)
        if sid is None:
            text = msgdefs.MSGDEFS[schema].encode() if schema_text is None else schema_text
            sid = self._w.register_schema(schema, SchemaEncoding.ROS2, text)
            self._schemas[schema] = sid
        meta = {
            "offered_qos_profiles": offered_qos_profiles(topic, self.latched_topics),
            "topic_type_hash": type_hash(schema),
        }
        cid = self._w.register_channel(topic, MessageEncoding.CDR, sid, meta)
        self._channels[topic] = (cid, schema)
        self._counts[topic] = 0
        return cid

    def _add(self, topic: str, schema: str, msg: Mapping[str, object], log_time: int) -> None:
        self._add_data(topic, schema, encode_message(schema, msg), log_time)

    def _add_data(
        self, topic: str, schema: str, data: bytes, log_time: int, schema_text: bytes | None = None
    ) -> None:
        cid = self._channel(topic, schema, schema_text)
        log_time = int(log_time)
        self._w.add_message(cid, log_time=log_time, data=data, publish_time=log_time)
        self._counts[topic] += 1
        self._t_min = log_time if self._t_min is None else min(self._t_min, log_time)
        self._t_max = log_time if self._t_max is None else max(self._t_max, log_time)

    def _write(self, topic: str, schema: str, msg: Mapping[str, object], log_time: int) -> None:
        if self._closed:
            raise ValueError(f"{self.path}: writer is closed")
        if self._pending_static:
            self._pending_static = False
            self._write_static_now(log_time)
        self._add(topic, schema, msg, log_time)

    def _end_chunk(self) -> None:
        """Finish the MCAP chunk in progress and push it to the file."""
        self._w.flush()

    def _write_static_now(self, log_time: int) -> None:
        """One TFMessage with every static transform so far (as tf2's static broadcaster sends
        them: a late subscriber to the transient-local topic gets them all in the last message)."""
        msg = {"transforms": [transform_msg(t) for t in self._static.values()]}
        self._add(TF_STATIC_TOPIC, msgdefs.TF_MESSAGE, msg, log_time)
        self._end_chunk()

    # -- public API ---------------------------------------------------------------------------

    def write_map(self, occ: OccupancyMap, stamp_ns: int) -> None:
        """Publish the occupancy grid on ``/map`` (nav_msgs/OccupancyGrid, frame ``map``)."""
        msg = occupancy_grid_msg(occ.data, occ.resolution, occ.origin_xy, stamp_ns)
        self._write(MAP_TOPIC, msgdefs.OCCUPANCY_GRID, msg, stamp_ns)
        self._end_chunk()

    def write_static_transforms(self, transforms: list[StampedTransform]) -> None:
        """Publish static transforms on ``/tf_static``: one TFMessage holding these and every static
        transform published before (a transform of the same child frame is replaced).

        Written with the log time of the next message (or each transform's stamp if that is
        later), so that a recording's time range starts at its data, not at stamp 0.
        """
        transforms = list(transforms)
        if not transforms:
            return
        for t in transforms:
            self._static[t.child] = t
        stamp = max(t.stamp_ns for t in transforms)
        if self._closed:
            raise ValueError(f"{self.path}: writer is closed")
        if stamp > 0:
            self._pending_static = False
            self._write_static_now(stamp)
        else:
            self._pending_static = True

    def write_transforms(self, transforms: Iterable[StampedTransform]) -> None:
        """Publish transforms on ``/tf``: one TFMessage per distinct stamp, in stamp order."""
        by_stamp: dict[int, list[StampedTransform]] = {}
        for t in transforms:
            by_stamp.setdefault(int(t.stamp_ns), []).append(t)
        for stamp in sorted(by_stamp):
            msg = {"transforms": [transform_msg(t) for t in by_stamp[stamp]]}
            self._write(TF_TOPIC, msgdefs.TF_MESSAGE, msg, stamp)

    def write_frame(
        self,
        stamp_ns: int,
        color_rgb: np.ndarray,
        depth_m: np.ndarray,
        intrinsics: CameraIntrinsics,
        camera_frame: str = CAMERA_OPTICAL_FRAME,
    ) -> None:
        """Publish one RGB-D frame: colour, depth (registered to colour) and camera_info."""
        color = np.asarray(color_rgb)
        depth = np.asarray(depth_m)
        if color.ndim != 3 or color.shape[2] != 3 or color.dtype != np.uint8:
            raise ValueError(f"color must be (H, W, 3) uint8, got {color.shape} {color.dtype}")
        if depth.shape != color.shape[:2]:
            raise ValueError(f"depth shape {depth.shape} differs from colour {color.shape[:2]}")
        h, w = depth.shape
        if (intrinsics.width, intrinsics.height) != (w, h):
            raise ValueError(f"intrinsics are {intrinsics.width}x{intrinsics.height} but images are {w}x{h}")
        stamp_ns = int(stamp_ns)
        header = header_msg(stamp_ns, camera_frame)
        if self.color_encoding == "jpeg":
            ok, buf = cv2.imencode(
                ".jpg", cv2.cvtColor(color, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, self.jpeg_quality]
            )
            if not ok:
                raise ValueError("JPEG encoding failed")
            cmsg: dict[str, object] = {"header": header, "format": JPEG_FORMAT, "data": buf.tobytes()}
            self._write(COLOR_COMPRESSED_TOPIC, msgdefs.COMPRESSED_IMAGE, cmsg, stamp_ns)
        else:
            cmsg = {
                "header": header,
                "height": h,
                "width": w,
                "encoding": "rgb8",
                "is_bigendian": 0,
                "step": 3 * w,
                "data": np.ascontiguousarray(color).tobytes(),
            }
            self._write(COLOR_TOPIC, msgdefs.IMAGE, cmsg, stamp_ns)
        if self.depth_encoding == "png":
            ok, buf = cv2.imencode(
                ".png", depth_to_mm(depth), [cv2.IMWRITE_PNG_COMPRESSION, self.png_compression]
            )
            if not ok:
                raise ValueError("PNG encoding failed")
            dmsg: dict[str, object] = {"header": header, "format": DEPTH_PNG_FORMAT, "data": buf.tobytes()}
            self._write(DEPTH_COMPRESSED_TOPIC, msgdefs.COMPRESSED_IMAGE, dmsg, stamp_ns)
        else:
            if self.depth_encoding == "raw16":
                enc, step, payload = "16UC1", 2 * w, depth_to_mm(depth).astype("<u2").tobytes()
            else:
                d = np.where(np.isfinite(depth) & (depth > 0), depth, np.nan).astype("<f4")
                enc, step, payload = "32FC1", 4 * w, d.tobytes()
            dmsg = {
                "header": header,
                "height": h,
                "width": w,
                "encoding": enc,
                "is_bigendian": 0,
                "step": step,
                "data": payload,
            }
            self._write(DEPTH_TOPIC, msgdefs.IMAGE, dmsg, stamp_ns)
        self._write(
            CAMERA_INFO_TOPIC,
            msgdefs.CAMERA_INFO,
            camera_info_msg(stamp_ns, camera_frame, intrinsics),
            stamp_ns,
        )
        self.frames_written += 1

    def write_sweep_marker(
        self, sweep_id: int, waypoint: str, start_ns: int, end_ns: int, pattern: str
    ) -> None:
        """Publish the end-of-sweep marker on ``/hcviz/sweep`` (diagnostic_msgs/DiagnosticArray,
        stamp = ``end_ns``). The sweep is the frames whose stamps lie in [start_ns, end_ns]."""
        if int(end_ns) < int(start_ns):
            raise ValueError(f"sweep {sweep_id}: end_ns {end_ns} < start_ns {start_ns}")
        values = {
            "sweep_id": str(int(sweep_id)),
            "waypoint": str(waypoint),
            "start_ns": str(int(start_ns)),
            "end_ns": str(int(end_ns)),
            "pattern": str(pattern),
        }
        msg = {
            "header": header_msg(end_ns, MAP_FRAME),
            "status": [
                {
                    "level": 0,
                    "name": SWEEP_STATUS_NAME,
                    "message": f"sweep {int(sweep_id)} at {waypoint} ({pattern})",
                    "hardware_id": "hcviz",
                    "values": [{"key": k, "value": v} for k, v in values.items()],
                }
            ],
        }
        self._end_chunk()
        self._write(SWEEP_TOPIC, msgdefs.SWEEP_MARKER, msg, end_ns)
        self._end_chunk()
        self.sweeps_written += 1

    def write_message(
        self, topic: str, schema_name: str, msg: Mapping[str, object], log_time_ns: int
    ) -> None:
        """Publish any message of a type in :data:`hcviz.recording.msgdefs.MSGDEFS` (a dict in
        the ROS 2 field layout) — for adapters and tests that need other encodings or topics."""
        if schema_name not in msgdefs.MSGDEFS:
            raise ValueError(f"no message definition for {schema_name} (known: {', '.join(msgdefs.MSGDEFS)})")
        self._write(topic, schema_name, msg, log_time_ns)

    def write_serialized(
        self, topic: str, schema_name: str, data: bytes, log_time_ns: int, *, schema_text: bytes | None = None
    ) -> None:
        """Publish a message already serialised as CDR (as a robot or a stream delivered it), stored
        byte for byte. ``schema_text``: its ``ros2msg`` definition as the source gave it (needed for
        a type outside :data:`hcviz.recording.msgdefs.MSGDEFS`); the first one given for a type is
        kept."""
        if self._closed:
            raise ValueError(f"{self.path}: writer is closed")
        if schema_text is None and schema_name not in msgdefs.MSGDEFS:
            raise ValueError(f"no message definition for {schema_name}: pass schema_text")
        self._add_data(topic, schema_name, bytes(data), log_time_ns, schema_text)

    def end_chunk(self) -> None:
        """Finish the MCAP chunk in progress and flush it to the file, so that a reader following
        the growing file sees every message written so far."""
        self._end_chunk()

    def rosbag2_metadata(self) -> dict[str, object]:
        """The bag's metadata as rosbag2 writes it to metadata.yaml (``rosbag2_bagfile_information``),
        of what has been written so far; the ``rosbag2`` metadata record holds it serialised."""
        start = self._t_min or 0
        duration = (self._t_max or 0) - start
        count = sum(self._counts.values())
        return {
            "version": ROSBAG2_VERSION,
            "storage_identifier": "mcap",
            "relative_file_paths": [self.file_name],
            "duration": {"nanoseconds": duration},
            "starting_time": {"nanoseconds_since_epoch": start},
            "message_count": count,
            "topics_with_message_count": [
                {
                    "topic_metadata": {
                        "name": topic,
                        "type": schema,
                        "serialization_format": MessageEncoding.CDR,
                        "offered_qos_profiles": offered_qos_profiles(topic, self.latched_topics),
                        "type_description_hash": type_hash(schema),
                    },
                    "message_count": self._counts[topic],
                }
                for topic, (_cid, schema) in self._channels.items()
            ],
            "compression_format": "",
            "compression_mode": "",
            "files": [
                {
                    "path": self.path.name,
                    "starting_time": {"nanoseconds_since_epoch": start},
                    "duration": {"nanoseconds": duration},
                    "message_count": count,
                }
            ],
            "custom_data": dict(self._custom),
            "ros_distro": ROS_DISTRO,
        }

    def close(self) -> None:
        """Write the ``rosbag2`` metadata record, finish the MCAP (summary, indexes, footer) and
        close the file."""
        if self._closed:
            return
        try:
            if self._pending_static:
                self._pending_static = False
                self._write_static_now(self._t_max or 0)
            self._w.add_metadata(
                "rosbag2", {"ROS_DISTRO": ROS_DISTRO, "serialized_metadata": _yaml(self.rosbag2_metadata())}
            )
        finally:
            self._closed = True
            try:
                self._w.finish()
            finally:
                self._fh.close()

    def __enter__(self) -> RecordingWriter:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()
