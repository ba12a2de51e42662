"""Frame assembly: the messages of a sweep (colour, depth, camera_info, tf) paired by stamp, the
images decoded and each frame's camera pose resolved through tf, into a :class:`Sweep`."""

from __future__ import annotations

import bisect
import struct
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import numpy as np

from hcviz.errors import RecordingError
from hcviz.geometry import CameraIntrinsics, quat_xyzw_to_matrix
from hcviz.recording import images
from hcviz.recording.msgdefs import (
    CameraInfoMsg,
    CompressedImageMsg,
    ImageMsg,
    TFMessageMsg,
    TimeMsg,
    TransformMsg,
)
from hcviz.recording.tf import TFBuffer
from hcviz.recording.types import Frame, Sweep, SweepInfo

if TYPE_CHECKING:
    from mcap.records import Message, Schema

COMPRESSED_IMAGE = "sensor_msgs/CompressedImage"


def schema_type(schema_name: str) -> str:
    """``pkg/msg/Type`` → ``pkg/Type``."""
    return schema_name.replace("/msg/", "/")


def cdr_header(data: bytes) -> tuple[int, str]:
    """(stamp_ns, frame_id) of a CDR message that starts with a std_msgs/Header."""
    fmt = "<" if data[1] & 1 else ">"
    sec, nsec, n = struct.unpack_from(fmt + "iII", data, 4)
    frame_id = bytes(data[16 : 16 + max(n - 1, 0)]).decode("utf-8", "replace")
    return sec * 1_000_000_000 + nsec, frame_id


def stamp_ns(stamp: TimeMsg) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def intrinsics_of(info: CameraInfoMsg) -> CameraIntrinsics:
    k = list(info.k)
    return CameraIntrinsics(
        int(info.width), int(info.height), float(k[0]), float(k[4]), float(k[2]), float(k[5])
    )


class Assembler:
    """Holds the undecoded messages of the sweep in progress and turns them into a Sweep."""

    MAX_PENDING = 4000

    def __init__(
        self,
        path: Path,
        decode: Callable[[Schema | None, bytes, str], object],
        *,
        map_frame: str,
        tf_tolerance_ns: int,
        tf_max_interp_gap_ns: int,
        pair_tolerance_ns: int,
        margin_ns: int,
    ) -> None:
        self.path = path
        self.decode = decode
        """``decode(schema, data, topic)``: the message, or RecordingError naming the file."""
        self.map_frame = map_frame
        self.tf_tolerance_ns = tf_tolerance_ns
        self.tf_max_interp_gap_ns = tf_max_interp_gap_ns
        self.pair_tolerance_ns = pair_tolerance_ns
        self.margin_ns = margin_ns
        """TF older than a sweep's start by more than this is dropped."""
        self.colors: dict[int, tuple[str, Schema | None, str, bytes]] = {}
        self.depths: dict[int, tuple[Schema | None, str, bytes]] = {}
        self.infos: dict[int, tuple[Schema | None, str, bytes]] = {}
        self.last_info: tuple[Schema | None, str, bytes] | None = None
        self.tf_raw: list[tuple[int, Schema | None, str, bytes]] = []
        self.static: list[tuple[str, str, np.ndarray]] = []

    def feed(self, role: str, schema: Schema | None, topic: str, msg: Message) -> None:
        data = msg.data
        if role == "color":
            stamp, frame_id = cdr_header(data)
            self.colors[stamp] = (frame_id, schema, topic, data)
            if len(self.colors) > self.MAX_PENDING:
                del self.colors[min(self.colors)]
        elif role == "depth":
            self.depths[cdr_header(data)[0]] = (schema, topic, data)
            if len(self.depths) > self.MAX_PENDING:
                del self.depths[min(self.depths)]
        elif role == "camera_info":
            entry = (schema, topic, data)
            self.infos[cdr_header(data)[0]] = entry
            self.last_info = entry
            if len(self.infos) > self.MAX_PENDING:
                del self.infos[min(self.infos)]
        elif role == "tf":
            self.tf_raw.append((msg.log_time, schema, topic, data))
            if len(self.tf_raw) % 2048 == 0:
                oldest = min(self.colors) if self.colors else msg.log_time
                self._prune_tf(oldest - self.margin_ns)
        elif role == "tf_static":
            m = cast(TFMessageMsg, self.decode(schema, data, topic))
            for t in m.transforms:
                self.static.append((t.header.frame_id, t.child_frame_id, transform_matrix(t.transform)))

    def _prune_tf(self, before_ns: int) -> None:
        times = [t for t, *_ in self.tf_raw]
        i = bisect.bisect_left(times, before_ns) if times == sorted(times) else 0
        if i > 0:
            del self.tf_raw[:i]

    def _nearest(self, table: dict[int, Any], stamp: int) -> Any:
        hit = table.get(stamp)
        if hit is not None:
            return hit
        best, best_d = None, self.pair_tolerance_ns + 1
        for s, v in table.items():
            d = abs(s - stamp)
            if d < best_d:
                best, best_d = v, d
        return best

    def _tf_buffer(self, info: SweepInfo) -> TFBuffer:
        buf = TFBuffer(self.tf_tolerance_ns, self.tf_max_interp_gap_ns)
        for parent, child, m in self.static:
            buf.set_static(parent, child, m)
        lo, hi = info.start_ns - self.margin_ns, info.end_ns + self.margin_ns
        for log_time, schema, topic, data in self.tf_raw:
            if not lo <= log_time <= hi:
                continue
            tfm = cast(TFMessageMsg, self.decode(schema, data, topic))
            for t in tfm.transforms:
                tr, q = t.transform.translation, t.transform.rotation
                buf.add(
                    t.header.frame_id,
                    t.child_frame_id,
                    stamp_ns(t.header.stamp),
                    np.array([tr.x, tr.y, tr.z]),
                    np.array([q.x, q.y, q.z, q.w]),
                )
        return buf

    def complete(self, info: SweepInfo, decode: bool) -> Sweep | None:
        """Finish sweep ``info``: build it (``decode``) or drop it; forget what it consumed."""
        stamps = sorted(s for s in self.colors if info.start_ns <= s <= info.end_ns)
        sweep = None
        if decode:
            sweep = Sweep(info.sweep_id, info.waypoint, info.start_ns, info.end_ns, pattern=info.pattern)
            tf = self._tf_buffer(info)
            for idx, stamp in enumerate(stamps):
                frame = self._frame(stamp, idx, tf, sweep.warnings)
                if frame is not None:
                    sweep.frames.append(frame)
            if not stamps:
                sweep.warnings.append(
                    f"sweep {info.sweep_id}: no colour frames between t={info.start_ns / 1e9:.3f} "
                    f"and t={info.end_ns / 1e9:.3f}"
                )
        for table in (self.colors, self.depths, self.infos):
            for s in [s for s in table if s <= info.end_ns]:
                del table[s]
        self._prune_tf(info.end_ns - self.margin_ns)
        return sweep

    def _frame(self, stamp: int, idx: int, tf: TFBuffer, warnings: list[str]) -> Frame | None:
        frame_id, cschema, ctopic, cdata = self.colors[stamp]
        t_s = f"frame {idx} (t={stamp / 1e9:.3f})"
        dep = self._nearest(self.depths, stamp)
        if dep is None:
            warnings.append(f"{t_s}: no depth image within {self.pair_tolerance_ns / 1e6:.0f} ms, skipped")
            return None
        inf = self._nearest(self.infos, stamp) or self.last_info
        if inf is None:
            warnings.append(f"{t_s}: no camera_info, skipped")
            return None
        pose = tf.lookup(self.map_frame, frame_id, stamp)
        if pose is None:
            warnings.append(f"{t_s}: {tf.why_missing(self.map_frame, frame_id, stamp)}, skipped")
            return None
        k = intrinsics_of(cast(CameraInfoMsg, self.decode(inf[0], inf[2], inf[1])))
        try:
            color = self._color(cschema, ctopic, cdata)
            depth = self._depth(*dep)
        except images.ImageDecodeError as e:
            warnings.append(f"{t_s}: {e}, skipped")
            return None
        if color.shape[:2] != depth.shape or (k.width, k.height) != (color.shape[1], color.shape[0]):
            warnings.append(
                f"{t_s}: sizes differ (colour {color.shape[1]}x{color.shape[0]}, depth "
                f"{depth.shape[1]}x{depth.shape[0]}, camera_info {k.width}x{k.height}), skipped"
            )
            return None
        return Frame(stamp, color, depth, k, pose, index=idx, camera_frame=frame_id)

    def _color(self, schema: Schema | None, topic: str, data: bytes) -> np.ndarray:
        m = self.decode(schema, data, topic)
        try:
            if schema is not None and schema_type(schema.name) == COMPRESSED_IMAGE:
                c = cast(CompressedImageMsg, m)
                return images.color_from_compressed(c.format, c.data)
            i = cast(ImageMsg, m)
            return images.color_from_image(i.encoding, i.height, i.width, i.step, i.data)
        except images.UnknownEncodingError as e:
            raise RecordingError(f"{self.path}: {e} on topic {topic}") from None

    def _depth(self, schema: Schema | None, topic: str, data: bytes) -> np.ndarray:
        m = self.decode(schema, data, topic)
        try:
            if schema is not None and schema_type(schema.name) == COMPRESSED_IMAGE:
                c = cast(CompressedImageMsg, m)
                return images.depth_from_compressed(c.format, c.data)
            i = cast(ImageMsg, m)
            return images.depth_from_image(i.encoding, i.height, i.width, i.step, i.is_bigendian, i.data)
        except images.UnknownEncodingError as e:
            raise RecordingError(f"{self.path}: {e} on topic {topic}") from None


def transform_matrix(transform: TransformMsg) -> np.ndarray:
    """The 4 × 4 matrix of a decoded geometry_msgs/Transform."""
    tr, q = transform.translation, transform.rotation
    m = np.eye(4)
    m[:3, :3] = quat_xyzw_to_matrix(np.array([q.x, q.y, q.z, q.w]))
    m[:3, 3] = [tr.x, tr.y, tr.z]
    return m
