"""Read hcviz (and compatible ROS 2) MCAP recordings as a stream of sweeps.

Streaming: :meth:`RecordingReader.sweeps` walks the file once, record by record (mcap's
non-seeking ``StreamReader``), keeps only the undecoded messages of the sweep in progress, and
decodes images only for the sweeps asked for. A file without a summary (a recording cut short)
still reads up to the break. With a summary, :meth:`read_sweep` and ``sweeps(ids)`` seek to a
sweep's time range through the MCAP chunk index. See docs/recording-format.md.

The file's chunks and records are read by :mod:`hcviz.recording.chunks`, the sweep index comes
from :mod:`hcviz.recording.sweep_index`, frames are put together by :mod:`hcviz.recording.assembly`.

Damage is contained: a chunk that fails its CRC or does not decompress costs only the sweeps whose
time range it overlaps (:attr:`RecordingReader.unreadable`); the chunks after it are read (through
the chunk index when the summary is intact, else by scanning forward for the next chunk record that
parses, decompresses and passes its CRC).
"""

from __future__ import annotations

import struct
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from mcap.records import Channel, DataEnd, Message, Schema
from mcap.stream_reader import StreamReader
from mcap_ros2.decoder import DecoderFactory

from hcviz.errors import RecordingError
from hcviz.recording.assembly import COMPRESSED_IMAGE, Assembler, cdr_header, schema_type
from hcviz.recording.chunks import BrokenRecord, ChunkScanner, Damage, RecoveredIndex
from hcviz.recording.sweep_index import gap_sweeps, marker_info
from hcviz.recording.types import MAP_FRAME, OccupancyMap, Sweep, SweepInfo
from hcviz.recording.writer import (
    CAMERA_INFO_TOPIC,
    COLOR_TOPIC,
    DEPTH_TOPIC,
    MAP_TOPIC,
    SWEEP_TOPIC,
    TF_STATIC_TOPIC,
    TF_TOPIC,
)

__all__ = [
    "MCAP_MAGIC",
    "Damage",
    "RecordingReader",
    "RecordingTopics",
    "RecordingTruncated",
    "gap_sweeps",
    "parse_occupancy_grid",
]

MCAP_MAGIC = b"\x89MCAP0\r\n"

_IMAGE = "sensor_msgs/Image"
_CAMERA_INFO = "sensor_msgs/CameraInfo"
_TF = "tf2_msgs/TFMessage"
_GRID = "nav_msgs/OccupancyGrid"
_DIAG = "diagnostic_msgs/DiagnosticArray"


@dataclass(frozen=True)
class RecordingTopics:
    """Topic names a reader looks for. ``color``/``depth`` match the raw topic or its
    ``/compressed`` sibling (sensor_msgs/Image or CompressedImage)."""

    color: str = COLOR_TOPIC
    depth: str = DEPTH_TOPIC
    camera_info: str = CAMERA_INFO_TOPIC
    tf: str = TF_TOPIC
    tf_static: str = TF_STATIC_TOPIC
    sweep: str = SWEEP_TOPIC
    map: str = MAP_TOPIC


class RecordingTruncated(RecordingError):
    """An MCAP that breaks off before the first complete sweep (before even the channels it needs):
    no other reader can do better with it (rosbags needs the file's end)."""


class _Unreadable(Exception):
    """A sweep overlaps a corrupt chunk."""

    def __init__(self, damage: Damage) -> None:
        super().__init__(damage.describe())
        self.damage = damage


def parse_occupancy_grid(data: bytes) -> OccupancyMap:
    """Decode a CDR nav_msgs/OccupancyGrid quickly (the int8[] payload as one numpy view)."""
    fmt = "<" if data[1] & 1 else ">"
    body = memoryview(data)[4:]
    off = 0

    def align(n: int) -> None:
        nonlocal off
        off = (off + n - 1) // n * n

    def take(code: str, size: int, n: int = 1) -> tuple[Any, ...]:
        nonlocal off
        align(size)
        v = struct.unpack_from(fmt + code * n, body, off)
        off += size * n
        return v

    take("i", 4)
    take("I", 4)
    (slen,) = take("I", 4)
    off += slen
    take("i", 4)
    take("I", 4)
    (res,) = take("f", 4)
    (width,) = take("I", 4)
    (height,) = take("I", 4)
    px, py, _pz, _qx, _qy, _qz, _qw = take("d", 8, 7)
    (n,) = take("I", 4)
    if n != width * height or off + n > len(body):
        raise ValueError(f"occupancy grid of {width}x{height} has {n} cells")
    grid = np.frombuffer(body[off : off + n], dtype=np.int8).reshape(height, width).copy()
    return OccupancyMap(grid, float(res), (float(px), float(py)))


class RecordingReader:
    """Reads sweeps of RGB-D frames with poses from an MCAP recording.

    ``tf_tolerance_s``: how far from a frame stamp the nearest TF sample may be when it cannot be
    interpolated. ``pair_tolerance_s``: colour, depth and camera_info of one frame are paired by
    header stamp (exactly, else nearest within this). ``sweep_gap_s``: without a sweep marker
    topic, frames separated by more than this start a new sweep.
    """

    def __init__(
        self,
        path: str | Path,
        *,
        topics: RecordingTopics = RecordingTopics(),
        map_frame: str = MAP_FRAME,
        tf_tolerance_s: float = 0.5,
        tf_max_interp_gap_s: float = 2.0,
        pair_tolerance_s: float = 0.02,
        sweep_gap_s: float = 8.0,
    ) -> None:
        self.path = Path(path)
        self.topics_config = topics
        self.map_frame = map_frame
        self.tf_tolerance_ns = int(tf_tolerance_s * 1e9)
        self.tf_max_interp_gap_ns = int(tf_max_interp_gap_s * 1e9)
        self.pair_tolerance_ns = int(pair_tolerance_s * 1e9)
        self.sweep_gap_ns = int(sweep_gap_s * 1e9)
        self._margin_ns = max(self.tf_tolerance_ns, self.tf_max_interp_gap_ns) + 1_000_000_000
        self._decoders = DecoderFactory()
        self._index: list[SweepInfo] | None = None
        self._static: list[tuple[str, str, np.ndarray]] | None = None
        self.truncation: str | None = None
        """Set when a scan met the end of a truncated/corrupt file (a one-line description)."""
        self.unreadable: dict[int, str] = {}
        """Sweeps asked for that overlap a corrupt chunk (not yielded) → why, one line."""
        if not self.path.is_file():
            raise RecordingError(f"{self.path}: no such recording file")
        with open(self.path, "rb") as fh:
            magic = fh.read(8)
        if magic != MCAP_MAGIC:
            raise RecordingError(f"{self.path}: not an MCAP file (starts with {magic!r})")
        self._chunks = ChunkScanner(self.path)
        self._summary = self._chunks.summary
        self.damage: list[Damage] = self._chunks.damage
        """Corrupt chunks met so far (skipped; the reading went on after them)."""
        if self._summary is not None:
            chans = {
                c.id: (c.topic, self._summary.schemas[c.schema_id].name if c.schema_id else "")
                for c in self._summary.channels.values()
            }
        else:
            chans = self._scan_channels()
        self.topics: dict[str, str] = {t: s for t, s in chans.values()}
        """Every topic in the recording → its schema name."""
        self._role_topic = self._resolve_roles(self.topics)
        self._check_required()

    # -- opening -----------------------------------------------------------------------------

    @property
    def role_topics(self) -> dict[str, str]:
        """Role (``color``, ``depth``, ``camera_info``, ``tf``, ``tf_static``, ``sweep``, ``map``) →
        the topic that plays it in this recording."""
        return dict(self._role_topic)

    def _assembler(self) -> Assembler:
        return Assembler(
            self.path,
            self._decode,
            map_frame=self.map_frame,
            tf_tolerance_ns=self.tf_tolerance_ns,
            tf_max_interp_gap_ns=self.tf_max_interp_gap_ns,
            pair_tolerance_ns=self.pair_tolerance_ns,
            margin_ns=self._margin_ns,
        )

    def adopt_index(self, chunk_index: RecoveredIndex, sweeps: list[SweepInfo]) -> None:
        """Read through a chunk index and a sweep index built elsewhere (by
        :class:`hcviz.recording.follow.RecordingFollower` while the file grows): ``read_sweep``
        and ``read_map`` seek through them; the static transforms are read again."""
        self._chunks.seek_index = chunk_index
        self._index = list(sweeps)
        self._static = None

    @property
    def has_index(self) -> bool:
        """Whether the file has an MCAP summary (chunk index) for random access."""
        return self._summary is not None

    def _color_candidates(self, base: str) -> list[str]:
        if base.endswith("/compressed"):
            return [base, base[: -len("/compressed")]]
        return [base, base + "/compressed"]

    def _resolve_roles(self, topics: dict[str, str]) -> dict[str, str]:
        cfg = self.topics_config
        roles: dict[str, str] = {}
        for role, base in (("color", cfg.color), ("depth", cfg.depth)):
            for cand in self._color_candidates(base):
                if cand in topics and schema_type(topics[cand]) in (_IMAGE, COMPRESSED_IMAGE):
                    roles[role] = cand
                    break
        for role, name, typ in (
            ("camera_info", cfg.camera_info, _CAMERA_INFO),
            ("tf", cfg.tf, _TF),
            ("tf_static", cfg.tf_static, _TF),
            ("sweep", cfg.sweep, _DIAG),
            ("map", cfg.map, _GRID),
        ):
            if name in topics and schema_type(topics[name]) == typ:
                roles[role] = name
        return roles

    def _missing(self, roles: dict[str, str]) -> list[str]:
        cfg = self.topics_config
        out = []
        if "color" not in roles:
            out.append(
                f"colour ({' or '.join(self._color_candidates(cfg.color))}, sensor_msgs Image/CompressedImage)"
            )
        if "depth" not in roles:
            out.append(
                f"depth ({' or '.join(self._color_candidates(cfg.depth))}, sensor_msgs Image/CompressedImage)"
            )
        if "camera_info" not in roles:
            out.append(f"camera_info ({cfg.camera_info}, sensor_msgs/CameraInfo)")
        if "tf" not in roles and "tf_static" not in roles:
            out.append(f"transforms ({cfg.tf} or {cfg.tf_static}, tf2_msgs/TFMessage)")
        return out

    def _check_required(self) -> None:
        missing = self._missing(self._role_topic)
        if not missing:
            return
        found = ", ".join(f"{t} [{s}]" for t, s in sorted(self.topics.items())) or "none"
        if self.truncation and self._summary is None:  # it broke off before its channels
            where = self.truncation.split(": ", 1)[1]
            if not self.topics:
                raise RecordingTruncated(
                    f"{self.path}: truncated before the first complete sweep ({where}, before any "
                    "channel was declared)"
                )
            raise RecordingTruncated(
                f"{self.path}: truncated before the first complete sweep ({where}); missing topics: "
                f"{'; '.join(missing)}; topics found: {found}"
            )
        raise RecordingError(f"{self.path}: missing topics: {'; '.join(missing)}; topics found: {found}")

    def _broke(self, offset: int, done: int, reason: str) -> str:
        """The one line of a scan that broke off at byte ``offset`` after ``done`` complete sweeps."""
        try:
            at_end = offset >= self.path.stat().st_size
        except OSError:
            at_end = False
        why = "the file ends inside a record" if at_end else reason
        if done == 0:
            return f"{self.path}: truncated before the first complete sweep (at byte {offset}: {why})"
        return f"{self.path}: truncated at byte {offset} after {done} complete sweeps ({why})"

    def _scan_channels(self) -> dict[int, tuple[str, str]]:
        """Without a summary: read channel records from the start until the required topics
        are all seen (or the file ends)."""
        schemas: dict[int, str] = {}
        chans: dict[int, tuple[str, str]] = {}
        with open(self.path, "rb") as fh:
            try:
                for rec in StreamReader(fh).records:
                    if isinstance(rec, Schema):
                        schemas[rec.id] = rec.name
                    elif isinstance(rec, Channel):
                        chans[rec.id] = (rec.topic, schemas.get(rec.schema_id, ""))
                        topics = {t: s for t, s in chans.values()}
                        roles = self._resolve_roles(topics)
                        if not self._missing(roles) and "sweep" in roles:
                            break
                    elif isinstance(rec, DataEnd):
                        break
            except Exception as e:  # noqa: BLE001 - a broken file: keep what was seen
                where = fh.tell()
                if where <= len(MCAP_MAGIC):
                    self.truncation = (
                        f"{self.path}: the file ends at byte {where}, right after its MCAP magic"
                    )
                elif where >= self.path.stat().st_size:
                    self.truncation = f"{self.path}: the file ends at byte {where}, inside a record"
                else:
                    self.truncation = (
                        f"{self.path}: truncated at byte {where} (an unreadable record: "
                        f"{type(e).__name__}: {e})"
                    )
        return chans

    # -- low-level message access ---------------------------------------------------------

    def _role_of(self, channel: Channel, schema: Schema | None) -> str | None:
        for role, topic in self._role_topic.items():
            if channel.topic == topic:
                return role
        # Topics first seen in a stream after the open-time scan (files without summary).
        if schema is not None:
            roles = self._resolve_roles({channel.topic: schema.name})
            for role, topic in roles.items():
                if role not in self._role_topic and topic == channel.topic:
                    self._role_topic[role] = topic
                    return role
        return None

    def unaccounted_damage(self) -> list[Damage]:
        """Corrupt chunks that overlap no sweep of the index (e.g. a lost sweep marker: the sweep
        it ended is not even in the index)."""
        index = self.sweep_index()
        return [d for d in self.damage if not any(d.overlaps(i.start_ns, i.end_ns) for i in index)]

    def _decode(self, schema: Schema | None, data: bytes, topic: str) -> Any:
        if schema is None:
            raise RecordingError(f"{self.path}: topic {topic} has no ros2msg schema to decode it")
        try:
            dec = self._decoders.decoder_for("cdr", schema)
        except Exception as e:  # noqa: BLE001 - e.g. ROS 1 field names ('D') in a converted bag
            raise RecordingError(
                f"{self.path}: cannot build a decoder for {schema.name} on {topic} "
                f"({type(e).__name__}: {e}; open the file with open_recording, which reads "
                f"ROS 1 definitions through rosbags)"
            ) from None
        if dec is None:
            raise RecordingError(f"{self.path}: topic {topic} has no ros2msg schema to decode it")
        try:
            return dec(data)
        except Exception as e:  # noqa: BLE001
            raise RecordingError(
                f"{self.path}: cannot decode a {schema.name} message on {topic}: {e}"
            ) from None

    # -- sweep index ------------------------------------------------------------------------

    def sweep_index(self) -> list[SweepInfo]:
        """Every sweep of the recording, in file order, from the marker topic (fast: with a
        summary only the marker chunks are read). Without a marker topic, frames are grouped by
        time gaps longer than ``sweep_gap_s`` (sweep ids 0.., waypoint ``""``)."""
        if self._index is not None:
            return list(self._index)
        index = self._marker_index() if "sweep" in self._role_topic else self._gap_index()
        self._index = index
        return list(index)

    def _marker_index(self) -> list[SweepInfo]:
        out: list[SweepInfo] = []
        recovered = None
        if self._chunks.seek_index is not None:
            msgs: Iterable[tuple[Schema | None, Channel, Message]] = self._chunks.seek_messages(
                [self._role_topic["sweep"]]
            )
        else:
            recovered = RecoveredIndex({}, {}, [])
            msgs = self._chunks.stream_messages(recovered)
        try:
            for schema, ch, msg in msgs:
                if self._role_of(ch, schema) == "sweep":
                    info = marker_info(self._decode(schema, msg.data, ch.topic))
                    if info is not None:
                        out.append(info)
        except BrokenRecord as b:
            self.truncation = self._broke(b.offset, len(out), b.reason)
        if recovered is not None and recovered.usable:
            self._chunks.seek_index = recovered
        seen: set[int] = set()
        unique: list[SweepInfo] = []
        for s in out:  # the first of each sweep id, in order
            if s.sweep_id not in seen:
                seen.add(s.sweep_id)
                unique.append(s)
        return unique

    def _gap_index(self) -> list[SweepInfo]:
        stamps: list[int] = []
        color = self._role_topic["color"]
        recovered = None
        if self._chunks.seek_index is not None:
            msgs: Iterable[tuple[Schema | None, Channel, Message]] = self._chunks.seek_messages([color])
        else:
            recovered = RecoveredIndex({}, {}, [])
            msgs = self._chunks.stream_messages(recovered)
        try:
            for _schema, ch, msg in msgs:
                if ch.topic == color:
                    stamps.append(cdr_header(msg.data)[0])
        except BrokenRecord as b:
            self.truncation = self._broke(
                b.offset, max(0, len(gap_sweeps(stamps, self.sweep_gap_ns)) - 1), b.reason
            )
        if recovered is not None and recovered.usable:
            self._chunks.seek_index = recovered
        return gap_sweeps(stamps, self.sweep_gap_ns)

    # -- sweeps -----------------------------------------------------------------------------

    def sweeps(self, sweep_ids: set[int] | None = None) -> Iterator[Sweep]:
        """Yield the sweeps (all, or those in ``sweep_ids``) one at a time, in file order.

        Sweeps not asked for are skipped without decoding their images. A sweep that overlaps a
        corrupt chunk is not yielded but noted in :attr:`unreadable`, and the sweeps after it are
        read. On a truncated file every complete sweep before the break is yielded, then
        RecordingError.
        """
        wanted = None if sweep_ids is None else {int(i) for i in sweep_ids}
        if wanted is not None and self._chunks.seek_index is not None:
            for info in self.sweep_index():
                if info.sweep_id in wanted:
                    try:
                        sweep = self._read_range(info)
                    except _Unreadable as u:
                        self.unreadable[info.sweep_id] = (
                            f"{self.path}: sweep {info.sweep_id}: {u.damage.describe()}"
                        )
                        continue
                    yield sweep
            if self.truncation is not None:
                raise RecordingError(self.truncation)
            return
        yield from self._stream_sweeps(wanted)

    def _complete(self, asm: Assembler, info: SweepInfo, wanted: set[int] | None) -> Sweep | None:
        want = wanted is None or info.sweep_id in wanted
        dmg = self._chunks.damage_in(info.start_ns, info.end_ns)
        if dmg is not None:
            if want:
                self.unreadable[info.sweep_id] = f"{self.path}: sweep {info.sweep_id}: {dmg.describe()}"
            want = False
        return asm.complete(info, want)

    def _stream_sweeps(self, wanted: set[int] | None) -> Iterator[Sweep]:
        asm = self._assembler()
        # Without a marker topic the sweeps come from the time-gap index, and a sweep is complete
        # once the stream has passed its end.
        pending: list[SweepInfo] = [] if "sweep" in self._role_topic else self.sweep_index()
        done = 0
        try:
            for schema, ch, msg in self._chunks.stream_messages():
                while pending and msg.log_time > pending[0].end_ns + self._margin_ns:
                    info = pending.pop(0)
                    done += 1
                    sweep = self._complete(asm, info, wanted)
                    if sweep is not None:
                        yield sweep
                role = self._role_of(ch, schema)
                if role == "sweep":
                    marker = marker_info(self._decode(schema, msg.data, ch.topic))
                    if marker is None:
                        continue
                    done += 1
                    sweep = self._complete(asm, marker, wanted)
                    if sweep is not None:
                        yield sweep
                elif role is not None:
                    asm.feed(role, schema, ch.topic, msg)
        except BrokenRecord as b:
            self.truncation = self._broke(b.offset, done, b.reason)
            raise RecordingError(self.truncation) from None
        for info in pending:
            sweep = self._complete(asm, info, wanted)
            if sweep is not None:
                yield sweep

    def read_sweep(self, sweep_id: int) -> Sweep:
        """One sweep by id: seeks to its time range when the file has a summary, else scans."""
        if self._chunks.seek_index is not None:
            for info in self.sweep_index():
                if info.sweep_id == int(sweep_id):
                    try:
                        return self._read_range(info)
                    except _Unreadable as u:
                        raise RecordingError(f"{self.path}: sweep {sweep_id} is unreadable: {u}") from None
            n = len(self.sweep_index())
            why = f"; {self.truncation}" if self.truncation else ""
            raise RecordingError(f"{self.path}: no sweep {sweep_id} (the recording has {n} sweeps{why})")
        try:
            for sweep in self._stream_sweeps({int(sweep_id)}):
                return sweep
        except RecordingError as e:
            raise RecordingError(f"{e} (sweep {sweep_id} not found before the break)") from None
        if int(sweep_id) in self.unreadable:
            raise RecordingError(self.unreadable[int(sweep_id)])
        raise RecordingError(f"{self.path}: no sweep {sweep_id}")

    def static_transforms(self) -> list[tuple[str, str, np.ndarray]]:
        """Every (parent, child, T_parent_child) on the static TF topic."""
        if self._static is None:
            out: list[tuple[str, str, np.ndarray]] = []
            topic = self._role_topic.get("tf_static")
            if topic is not None:
                msgs = (
                    self._chunks.seek_messages([topic])
                    if self._chunks.seek_index is not None
                    else self._chunks.stream_messages()
                )
                tmp = self._assembler()
                try:
                    for schema, ch, msg in msgs:
                        if ch.topic == topic:
                            tmp.feed("tf_static", schema, ch.topic, msg)
                except BrokenRecord:
                    pass
                out = tmp.static
            self._static = out
        return list(self._static)

    def _read_range(self, info: SweepInfo) -> Sweep:
        asm = self._assembler()
        asm.static = self.static_transforms()
        topics = [
            self._role_topic[r] for r in ("color", "depth", "camera_info", "tf") if r in self._role_topic
        ]
        for schema, ch, msg in self._chunks.seek_messages(
            topics, info.start_ns - self._margin_ns, info.end_ns + self._margin_ns + 1
        ):
            role = self._role_of(ch, schema)
            if role is not None:
                asm.feed(role, schema, ch.topic, msg)
        dmg = self._chunks.damage_in(info.start_ns, info.end_ns)
        if dmg is not None:
            raise _Unreadable(dmg)
        sweep = asm.complete(info, True)
        assert sweep is not None
        return sweep

    def read_map(self) -> OccupancyMap | None:
        """The last occupancy grid on the map topic, or None when there is none."""
        topic = self._role_topic.get("map")
        if topic is None and self._chunks.seek_index is not None:
            return None
        last: bytes | None = None
        msgs = (
            self._chunks.seek_messages([topic])
            if (self._chunks.seek_index is not None and topic)
            else self._chunks.stream_messages()
        )
        try:
            for schema, ch, msg in msgs:
                if self._role_of(ch, schema) == "map":
                    last = msg.data
        except BrokenRecord:
            pass
        if last is None:
            return None
        try:
            return parse_occupancy_grid(last)
        except Exception as e:  # noqa: BLE001
            raise RecordingError(
                f"{self.path}: bad occupancy grid on {self.topics_config.map}: {e}"
            ) from None

    def __enter__(self) -> RecordingReader:
        return self

    def __exit__(self, *exc: object) -> None:
        return None
