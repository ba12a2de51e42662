"""Write hcviz recordings: MCAP files of standard ROS 2 messages (CDR, ros2msg schemas).

See docs/recording-format.md for the topics, frames and encodings. The writer finishes the
MCAP chunk in progress at every sweep marker, so a recording cut short (a crash, a full disk)
still holds every sweep completed before the cut, and the marker topic sits in tiny chunks of
its own (the sweep index reads only those).
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path
from types import TracebackType
from typing import Any, Literal

import cv2
import numpy as np
from mcap_ros2.writer import Writer as Ros2Writer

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

JPEG_FORMAT = "rgb8; jpeg compressed bgr8"
"""image_transport's ``compressed`` format string for an rgb8 image sent as a JPEG."""
DEPTH_PNG_FORMAT = "16UC1; png compressed"
"""A 16-bit single-channel PNG of the depth in millimetres, 0 = no reading."""
SWEEP_STATUS_NAME = "hcviz/sweep"
"""Name of the DiagnosticStatus that carries a sweep marker."""

ColorEncoding = Literal["jpeg", "raw"]
DepthEncoding = Literal["png", "raw16", "raw32"]


def stamp_msg(stamp_ns: int) -> dict[str, int]:
    """builtin_interfaces/Time of a nanosecond stamp."""
    sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
    return {"sec": sec, "nanosec": nsec}


def header_msg(stamp_ns: int, frame_id: str) -> dict[str, Any]:
    """std_msgs/Header."""
    return {"stamp": stamp_msg(stamp_ns), "frame_id": frame_id}


def depth_to_mm(depth_m: np.ndarray) -> np.ndarray:
    """Depth in metres (NaN/≤0 = missing) → uint16 millimetres, 0 = missing (or beyond 65.535 m)."""
    d = np.asarray(depth_m, dtype=np.float32)
    mm = np.rint(d * 1000.0)
    ok = np.isfinite(mm) & (mm > 0) & (mm <= 65535)
    return np.where(ok, mm, 0).astype(np.uint16)


def transform_msg(t: StampedTransform) -> dict[str, Any]:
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


def camera_info_msg(stamp_ns: int, frame_id: str, k: CameraIntrinsics) -> dict[str, Any]:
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


class RecordingWriter:
    """Writes a recording (context manager; ``close()`` finishes the MCAP summary).

    ``color_encoding``: ``"jpeg"`` (CompressedImage on ``.../image_color/compressed``) or
    ``"raw"`` (Image rgb8). ``depth_encoding``: ``"png"`` (CompressedImage, 16-bit PNG in mm),
    ``"raw16"`` (Image 16UC1 mm) or ``"raw32"`` (Image 32FC1 m).
    """

    def __init__(
        self,
        path: str | Path,
        *,
        color_encoding: ColorEncoding = "jpeg",
        depth_encoding: DepthEncoding = "png",
        jpeg_quality: int = 90,
        png_compression: int = 1,
    ) -> None:
        if color_encoding not in ("jpeg", "raw"):
            raise ValueError(f"color_encoding must be 'jpeg' or 'raw', not {color_encoding!r}")
        if depth_encoding not in ("png", "raw16", "raw32"):
            raise ValueError(f"depth_encoding must be 'png', 'raw16' or 'raw32', not {depth_encoding!r}")
        if not 1 <= int(jpeg_quality) <= 100:
            raise ValueError(f"jpeg_quality must be in 1..100, not {jpeg_quality}")
        self.path = Path(path)
        self.color_encoding = color_encoding
        self.depth_encoding = depth_encoding
        self.jpeg_quality = int(jpeg_quality)
        self.png_compression = int(png_compression)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._fh = open(self.path, "wb")  # noqa: SIM115 - closed in close()
        self._w = Ros2Writer(self._fh)
        self._schemas: dict[str, Any] = {}
        self._pending_static: list[StampedTransform] = []
        self._closed = False
        self.frames_written = 0
        self.sweeps_written = 0
        self._w.add_metadata(
            "hcviz",
            {
                "format": "hcviz-recording",
                "version": "1",
                "color_encoding": color_encoding,
                "depth_encoding": depth_encoding,
                "jpeg_quality": str(self.jpeg_quality),
            },
        )

    # -- plumbing -----------------------------------------------------------------------------

    def _schema(self, name: str) -> Any:
        s = self._schemas.get(name)
        if s is None:
            s = self._w.register_msgdef(name, msgdefs.MSGDEFS[name])
            self._schemas[name] = s
        return s

    def _write(self, topic: str, schema: str, msg: dict[str, Any], log_time: int) -> None:
        if self._closed:
            raise ValueError(f"{self.path}: writer is closed")
        if self._pending_static:
            static, self._pending_static = self._pending_static, []
            self._write_static_now(static, log_time)
        self._w.write_message(topic, self._schema(schema), msg, log_time=int(log_time))

    def _end_chunk(self) -> None:
        """Finish the MCAP chunk in progress and push it to the file."""
        inner = getattr(self._w, "_writer", None)
        if inner is not None and hasattr(inner, "flush"):
            inner.flush()

    def _write_static_now(self, transforms: list[StampedTransform], log_time: int) -> None:
        msg = {"transforms": [transform_msg(t) for t in transforms]}
        self._w.write_message(TF_STATIC_TOPIC, self._schema(msgdefs.TF_MESSAGE), msg, log_time=int(log_time))
        self._end_chunk()

    # -- public API ---------------------------------------------------------------------------

    def write_map(self, occ: OccupancyMap, stamp_ns: int) -> None:
        """Publish the occupancy grid on ``/map`` (nav_msgs/OccupancyGrid, frame ``map``)."""
        data = np.asarray(occ.data)
        if data.ndim != 2:
            raise ValueError(f"occupancy data must be 2D, got shape {data.shape}")
        rows, cols = data.shape
        msg = {
            "header": header_msg(stamp_ns, MAP_FRAME),
            "info": {
                "map_load_time": stamp_msg(stamp_ns),
                "resolution": float(occ.resolution),
                "width": int(cols),
                "height": int(rows),
                "origin": {
                    "position": {"x": float(occ.origin_xy[0]), "y": float(occ.origin_xy[1]), "z": 0.0},
                    "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0},
                },
            },
            "data": data.astype(np.int8).ravel().tolist(),
        }
        self._write(MAP_TOPIC, msgdefs.OCCUPANCY_GRID, msg, stamp_ns)
        self._end_chunk()

    def write_static_transforms(self, transforms: list[StampedTransform]) -> None:
        """Publish static transforms on ``/tf_static`` (one TFMessage).

        Written with the log time of the next message (or each transform's stamp if that is
        later), so that a recording's time range starts at its data, not at stamp 0.
        """
        transforms = list(transforms)
        if not transforms:
            return
        stamp = max(t.stamp_ns for t in transforms)
        if stamp > 0:
            self._write_static_now(transforms, stamp)
        else:
            self._pending_static.extend(transforms)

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
            raise ValueError(
                f"intrinsics are {intrinsics.width}x{intrinsics.height} but images are {w}x{h}"
            )
        stamp_ns = int(stamp_ns)
        header = header_msg(stamp_ns, camera_frame)
        if self.color_encoding == "jpeg":
            ok, buf = cv2.imencode(
                ".jpg", cv2.cvtColor(color, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, self.jpeg_quality]
            )
            if not ok:
                raise ValueError("JPEG encoding failed")
            cmsg = {"header": header, "format": JPEG_FORMAT, "data": buf.tobytes()}
            self._write(COLOR_COMPRESSED_TOPIC, msgdefs.COMPRESSED_IMAGE, cmsg, stamp_ns)
        else:
            cmsg = {
                "header": header, "height": h, "width": w, "encoding": "rgb8", "is_bigendian": 0,
                "step": 3 * w, "data": np.ascontiguousarray(color).tobytes(),
            }
            self._write(COLOR_TOPIC, msgdefs.IMAGE, cmsg, stamp_ns)
        if self.depth_encoding == "png":
            ok, buf = cv2.imencode(".png", depth_to_mm(depth), [cv2.IMWRITE_PNG_COMPRESSION, self.png_compression])
            if not ok:
                raise ValueError("PNG encoding failed")
            dmsg = {"header": header, "format": DEPTH_PNG_FORMAT, "data": buf.tobytes()}
            self._write(DEPTH_COMPRESSED_TOPIC, msgdefs.COMPRESSED_IMAGE, dmsg, stamp_ns)
        else:
            if self.depth_encoding == "raw16":
                enc, step, payload = "16UC1", 2 * w, depth_to_mm(depth).astype("<u2").tobytes()
            else:
                d = np.where(np.isfinite(depth) & (depth > 0), depth, np.nan).astype("<f4")
                enc, step, payload = "32FC1", 4 * w, d.tobytes()
            dmsg = {
                "header": header, "height": h, "width": w, "encoding": enc, "is_bigendian": 0,
                "step": step, "data": payload,
            }
            self._write(DEPTH_TOPIC, msgdefs.IMAGE, dmsg, stamp_ns)
        self._write(CAMERA_INFO_TOPIC, msgdefs.CAMERA_INFO, camera_info_msg(stamp_ns, camera_frame, intrinsics), stamp_ns)
        self.frames_written += 1

    def write_sweep_marker(self, sweep_id: int, waypoint: str, start_ns: int, end_ns: int, pattern: str) -> None:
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

    def write_message(self, topic: str, schema_name: str, msg: dict[str, Any], log_time_ns: int) -> None:
        """Publish any message of a type in :data:`hcviz.recording.msgdefs.MSGDEFS` (a dict in
        the ROS 2 field layout) — for adapters and tests that need other encodings or topics."""
        if schema_name not in msgdefs.MSGDEFS:
            raise ValueError(f"no message definition for {schema_name} (known: {', '.join(msgdefs.MSGDEFS)})")
        self._write(topic, schema_name, msg, log_time_ns)

    def close(self) -> None:
        """Finish the MCAP (summary, indexes, footer) and close the file."""
        if self._closed:
            return
        if self._pending_static:
            static, self._pending_static = self._pending_static, []
            self._write_static_now(static, 0)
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
