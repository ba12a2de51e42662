"""Read hcviz (and compatible ROS 2) MCAP recordings as a stream of sweeps.

Streaming: :meth:`RecordingReader.sweeps` walks the file once, record by record (mcap's
non-seeking ``StreamReader``), keeps only the undecoded messages of the sweep in progress, and
decodes images only for the sweeps asked for. A file without a summary (a recording cut short)
still reads up to the break. With a summary, :meth:`read_sweep` and ``sweeps(ids)`` seek to a
sweep's time range through the MCAP chunk index. See docs/recording-format.md.

Damage is contained: a chunk that fails its CRC or does not decompress costs only the sweeps whose
time range it overlaps (:attr:`RecordingReader.unreadable`); the chunks after it are read (through
the chunk index when the summary is intact, else by scanning forward for the next chunk record that
parses, decompresses and passes its CRC).
"""

from __future__ import annotations

import bisect
import io
import mmap
import struct
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.reader import SeekingReader
from mcap.records import Channel, Chunk, DataEnd, Message, Schema
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap_ros2.decoder import DecoderFactory

from hcviz.errors import RecordingError
from hcviz.geometry import CameraIntrinsics, quat_xyzw_to_matrix
from hcviz.recording import images
from hcviz.recording.tf import TFBuffer
from hcviz.recording.types import MAP_FRAME, Frame, OccupancyMap, Sweep, SweepInfo
from hcviz.recording.writer import (
    CAMERA_INFO_TOPIC,
    COLOR_TOPIC,
    DEPTH_TOPIC,
    MAP_TOPIC,
    SWEEP_STATUS_NAME,
    SWEEP_TOPIC,
    TF_STATIC_TOPIC,
    TF_TOPIC,
)

MCAP_MAGIC = b"\x89MCAP0\r\n"

_IMAGE = "sensor_msgs/Image"
_COMPRESSED = "sensor_msgs/CompressedImage"
_CAMERA_INFO = "sensor_msgs/CameraInfo"
_TF = "tf2_msgs/TFMessage"
_GRID = "nav_msgs/OccupancyGrid"
_DIAG = "diagnostic_msgs/DiagnosticArray"


def _norm(schema_name: str) -> str:
    return schema_name.replace("/msg/", "/")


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


@dataclass
class _ChunkRef:
    """What :meth:`RecordingReader._seek_messages` needs of a chunk index entry."""

    chunk_start_offset: int
    message_start_time: int
    message_end_time: int
    message_index_offsets: dict[int, int]


@dataclass
class _RecoveredIndex:
    """A chunk index rebuilt by one scan of a file without a summary (up to its break)."""

    schemas: dict[int, Schema]
    channels: dict[int, Channel]
    chunk_indexes: list[_ChunkRef]
    usable: bool = True


@dataclass(frozen=True)
class Damage:
    """A corrupt chunk: where it starts, the log-time range it held (as far as known) and why."""

    offset: int
    start_ns: int
    end_ns: int
    reason: str

    def overlaps(self, start_ns: int, end_ns: int) -> bool:
        return self.start_ns <= end_ns and self.end_ns >= start_ns

    def describe(self) -> str:
        return f"corrupt chunk at byte {self.offset} ({self.reason})"


_CHUNK_COMPRESSIONS = (b"", b"zstd", b"lz4")
_MAX_OPCODE = 0x0F


def _chunk_at(buf: Any, p: int) -> Chunk | None:
    """The chunk record starting at byte ``p`` of ``buf`` if one that parses, decompresses and
    passes its CRC starts there, else None (cheap header checks first)."""
    size = len(buf)
    if buf[p] != Opcode.CHUNK or p + 9 + 40 > size:
        return None
    (length,) = struct.unpack_from("<Q", buf, p + 1)
    body = p + 9
    if length < 40 or body + length > size:
        return None
    # start, end, uncompressed size (u64), CRC, compression length (u32), compression, data length
    start, end, usize, _crc, clen = struct.unpack_from("<QQQII", buf, body)
    if start > end or clen > 8 or usize > 1 << 34 or bytes(buf[body + 32:body + 32 + clen]) not in _CHUNK_COMPRESSIONS:
        return None
    (dlen,) = struct.unpack_from("<Q", buf, body + 32 + clen)
    if 32 + clen + 8 + dlen != length:
        return None
    try:
        chunk = Chunk.read(ReadDataStream(io.BytesIO(bytes(buf[body:body + length]))))
        breakup_chunk(chunk, validate_crc=True)
    except Exception:  # noqa: BLE001 - not a chunk after all
        return None
    return chunk


def _next_chunk(path: Path, start: int) -> tuple[int, Chunk] | None:
    """The first intact chunk record at or after byte ``start`` of the file (a forward scan)."""
    with open(path, "rb") as fh:
        if fh.seek(0, 2) <= start:
            return None
        with mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ) as mm:
            p = mm.find(bytes([Opcode.CHUNK]), start)
            while p >= 0:
                chunk = _chunk_at(mm, p)
                if chunk is not None:
                    return p, chunk
                p = mm.find(bytes([Opcode.CHUNK]), p + 1)
    return None


class _Unreadable(Exception):
    """A sweep overlaps a corrupt chunk."""

    def __init__(self, damage: Damage) -> None:
        super().__init__(damage.describe())
        self.damage = damage


class _Broken(Exception):
    def __init__(self, offset: int, reason: str) -> None:
        super().__init__(reason)
        self.offset = offset
        self.reason = reason


def _header(data: bytes) -> tuple[int, str]:
    """(stamp_ns, frame_id) of a CDR message that starts with a std_msgs/Header."""
    fmt = "<" if data[1] & 1 else ">"
    sec, nsec, n = struct.unpack_from(fmt + "iII", data, 4)
    frame_id = bytes(data[16 : 16 + max(n - 1, 0)]).decode("utf-8", "replace")
    return sec * 1_000_000_000 + nsec, frame_id


def _stamp_ns(stamp: Any) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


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


def _intrinsics(info: Any) -> CameraIntrinsics:
    k = list(info.k)
    return CameraIntrinsics(int(info.width), int(info.height), float(k[0]), float(k[4]), float(k[2]), float(k[5]))


def _marker_info(msg: Any) -> SweepInfo | None:
    for st in getattr(msg, "status", []) or []:
        vals = {kv.key: kv.value for kv in (st.values or [])}
        if st.name == SWEEP_STATUS_NAME or "sweep_id" in vals:
            return SweepInfo(
                int(vals["sweep_id"]),
                str(vals.get("waypoint", "")),
                int(vals["start_ns"]),
                int(vals["end_ns"]),
                str(vals.get("pattern", "unknown")),
            )
    return None


def _pattern_of(n: int) -> str:
    return {51: "complete", 17: "medium"}.get(n, "unknown")


def gap_sweeps(stamps: Iterable[int], gap_ns: int) -> list[SweepInfo]:
    """Frame stamps grouped into sweeps by time gaps longer than ``gap_ns`` (ids 0.., no waypoint)."""
    out: list[SweepInfo] = []
    group: list[int] = []
    for s in sorted(stamps):
        if group and s - group[-1] > gap_ns:
            out.append(SweepInfo(len(out), "", group[0], group[-1], _pattern_of(len(group))))
            group = []
        group.append(s)
    if group:
        out.append(SweepInfo(len(out), "", group[0], group[-1], _pattern_of(len(group))))
    return out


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
        self.damage: list[Damage] = []
        """Corrupt chunks met so far (skipped; the reading went on after them)."""
        self.unreadable: dict[int, str] = {}
        """Sweeps asked for that overlap a corrupt chunk (not yielded) → why, one line."""
        if not self.path.is_file():
            raise RecordingError(f"{self.path}: no such recording file")
        with open(self.path, "rb") as fh:
            magic = fh.read(8)
        if magic != MCAP_MAGIC:
            raise RecordingError(f"{self.path}: not an MCAP file (starts with {magic!r})")
        self._summary = self._read_summary()
        self._seek_index: Any = self._summary
        """The MCAP summary, or a chunk index recovered by a full scan of a file without one."""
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
    def has_index(self) -> bool:
        """Whether the file has an MCAP summary (chunk index) for random access."""
        return self._summary is not None

    def _read_summary(self) -> Any:
        try:
            with open(self.path, "rb") as fh:
                s = SeekingReader(fh).get_summary()
            if s is None or not s.chunk_indexes:
                return None
            return s
        except Exception:  # noqa: BLE001 - any failure means: no usable summary
            return None

    def _color_candidates(self, base: str) -> list[str]:
        if base.endswith("/compressed"):
            return [base, base[: -len("/compressed")]]
        return [base, base + "/compressed"]

    def _resolve_roles(self, topics: dict[str, str]) -> dict[str, str]:
        cfg = self.topics_config
        roles: dict[str, str] = {}
        for role, base in (("color", cfg.color), ("depth", cfg.depth)):
            for cand in self._color_candidates(base):
                if cand in topics and _norm(topics[cand]) in (_IMAGE, _COMPRESSED):
                    roles[role] = cand
                    break
        for role, name, typ in (
            ("camera_info", cfg.camera_info, _CAMERA_INFO),
            ("tf", cfg.tf, _TF),
            ("tf_static", cfg.tf_static, _TF),
            ("sweep", cfg.sweep, _DIAG),
            ("map", cfg.map, _GRID),
        ):
            if name in topics and _norm(topics[name]) == typ:
                roles[role] = name
        return roles

    def _missing(self, roles: dict[str, str]) -> list[str]:
        cfg = self.topics_config
        out = []
        if "color" not in roles:
            out.append(f"colour ({' or '.join(self._color_candidates(cfg.color))}, sensor_msgs Image/CompressedImage)")
        if "depth" not in roles:
            out.append(f"depth ({' or '.join(self._color_candidates(cfg.depth))}, sensor_msgs Image/CompressedImage)")
        if "camera_info" not in roles:
            out.append(f"camera_info ({cfg.camera_info}, sensor_msgs/CameraInfo)")
        if "tf" not in roles and "tf_static" not in roles:
            out.append(f"transforms ({cfg.tf} or {cfg.tf_static}, tf2_msgs/TFMessage)")
        return out

    def _check_required(self) -> None:
        missing = self._missing(self._role_topic)
        if missing:
            found = ", ".join(f"{t} [{s}]" for t, s in sorted(self.topics.items())) or "none"
            why = ""
            if self.truncation:
                why = f" (the file is {self.truncation.split(': ', 1)[1]})"
            raise RecordingError(f"{self.path}: missing topics: {'; '.join(missing)}; topics found: {found}{why}")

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
                self.truncation = f"{self.path}: truncated at byte {fh.tell()} ({type(e).__name__}: {e})"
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

    def _note_damage(self, offset: int, start_ns: int, end_ns: int, reason: str) -> Damage:
        for d in self.damage:
            if d.offset == offset:
                return d
        d = Damage(int(offset), int(start_ns), int(end_ns), reason)
        self.damage.append(d)
        return d

    def _damage_in(self, start_ns: int, end_ns: int) -> Damage | None:
        """The first corrupt chunk met so far that overlaps [start_ns, end_ns]."""
        return next((d for d in self.damage if d.overlaps(start_ns, end_ns)), None)

    def unaccounted_damage(self) -> list[Damage]:
        """Corrupt chunks that overlap no sweep of the index (e.g. a lost sweep marker: the sweep
        it ended is not even in the index)."""
        index = self.sweep_index()
        return [d for d in self.damage if not any(d.overlaps(i.start_ns, i.end_ns) for i in index)]

    def _stream_messages(
        self, collect: _RecoveredIndex | None = None
    ) -> Iterator[tuple[Schema | None, Channel, Message]]:
        """Every message in file order, without seeking; raises _Broken at a truncation or a
        corrupt record after which no intact chunk follows. A chunk that fails its CRC or its
        decompression is skipped (noted in :attr:`damage`); a record that does not parse is
        skipped by scanning forward to the next intact chunk. ``collect`` gathers a chunk index on
        the way."""
        schemas: dict[int, Schema] = collect.schemas if collect is not None else {}
        chans: dict[int, Channel] = collect.channels if collect is not None else {}
        last_t = 0
        resume = 0
        with open(self.path, "rb") as fh:
            while True:
                fh.seek(resume)
                it = iter(StreamReader(fh, skip_magic=resume != 0, emit_chunks=True).records)
                while True:
                    offset = fh.tell()
                    try:
                        rec = next(it)
                    except StopIteration:
                        return
                    except Exception as e:  # noqa: BLE001 - any parse failure is a break in the file
                        broken = _Broken(fh.tell(), f"{type(e).__name__}: {e}".strip())
                        found = _next_chunk(self.path, offset + 1)
                        if found is None:
                            raise broken from None
                        resume = found[0]
                        self._note_damage(offset, last_t, found[1].message_start_time, broken.reason)
                        break
                    recs: Iterable[Any] = (rec,)
                    if isinstance(rec, Chunk):
                        try:
                            recs = breakup_chunk(rec, validate_crc=True)
                        except Exception as e:  # noqa: BLE001 - a corrupt chunk: skip it
                            self._note_damage(offset, rec.message_start_time, rec.message_end_time,
                                              f"{type(e).__name__}: {e}".strip())
                            here = fh.tell()
                            nxt = fh.read(1)
                            fh.seek(here)
                            if nxt and nxt[0] <= _MAX_OPCODE and nxt[0] != 0:
                                continue  # its length was intact: the next record follows
                            found = _next_chunk(self.path, offset + 1)
                            if found is None:
                                return
                            resume = found[0]
                            break
                    if collect is not None:
                        if isinstance(rec, Chunk):
                            ids = {r.channel_id: 0 for r in recs if isinstance(r, Message)}
                            if ids:
                                collect.chunk_indexes.append(
                                    _ChunkRef(offset, rec.message_start_time, rec.message_end_time, ids)
                                )
                        elif isinstance(rec, Message):
                            collect.usable = False  # an unchunked file: nothing to seek to
                    for item in recs:
                        if isinstance(item, Message):
                            last_t = max(last_t, item.log_time)
                            ch = chans.get(item.channel_id)
                            if ch is not None:
                                yield schemas.get(ch.schema_id), ch, item
                        elif isinstance(item, Schema):
                            schemas[item.id] = item
                        elif isinstance(item, Channel):
                            chans[item.id] = item
                        elif isinstance(item, DataEnd):
                            return

    def _seek_messages(
        self, topics: list[str], start_ns: int | None = None, end_ns: int | None = None
    ) -> Iterator[tuple[Schema | None, Channel, Message]]:
        """Messages of ``topics`` with log time in [start_ns, end_ns), in file order, reading only
        the chunks the summary's chunk index says may hold them (the summary is parsed once)."""
        summary = self._seek_index
        chan_ids = {cid for cid, c in summary.channels.items() if c.topic in topics}
        chunks = [
            ci
            for ci in summary.chunk_indexes
            if (start_ns is None or ci.message_end_time >= start_ns)
            and (end_ns is None or ci.message_start_time < end_ns)
            and (not ci.message_index_offsets or chan_ids & ci.message_index_offsets.keys())
        ]
        chunks.sort(key=lambda c: c.chunk_start_offset)
        with open(self.path, "rb") as fh:
            for ci in chunks:
                try:
                    fh.seek(ci.chunk_start_offset + 1 + 8)
                    records = breakup_chunk(Chunk.read(ReadDataStream(fh)), validate_crc=True)
                except Exception as e:  # noqa: BLE001 - a corrupt chunk: noted, the others are read
                    self._note_damage(ci.chunk_start_offset, ci.message_start_time, ci.message_end_time,
                                      f"{type(e).__name__}: {e}".strip())
                    continue
                for rec in records:
                    if not isinstance(rec, Message) or rec.channel_id not in chan_ids:
                        continue
                    if (start_ns is not None and rec.log_time < start_ns) or (
                        end_ns is not None and rec.log_time >= end_ns
                    ):
                        continue
                    ch = summary.channels[rec.channel_id]
                    yield (summary.schemas.get(ch.schema_id) if ch.schema_id else None), ch, rec

    def _decode(self, schema: Schema | None, data: bytes, topic: str) -> Any:
        try:
            dec = self._decoders.decoder_for("cdr", schema) if schema is not None else None
        except Exception as e:  # noqa: BLE001 - e.g. ROS 1 field names ('D') in a converted bag
            raise RecordingError(f"{self.path}: cannot build a decoder for {schema.name} on {topic} "
                                 f"({type(e).__name__}: {e}; open the file with open_recording, which reads "
                                 f"ROS 1 definitions through rosbags)") from None
        if dec is None:
            raise RecordingError(f"{self.path}: topic {topic} has no ros2msg schema to decode it")
        try:
            return dec(data)
        except Exception as e:  # noqa: BLE001
            raise RecordingError(f"{self.path}: cannot decode a {schema.name} message on {topic}: {e}") from None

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
        if self._seek_index is not None:
            msgs: Iterable[tuple[Schema | None, Channel, Message]] = self._seek_messages([self._role_topic["sweep"]])
        else:
            recovered = _RecoveredIndex({}, {}, [])
            msgs = self._stream_messages(recovered)
        try:
            for schema, ch, msg in msgs:
                if self._role_of(ch, schema) == "sweep":
                    info = _marker_info(self._decode(schema, msg.data, ch.topic))
                    if info is not None:
                        out.append(info)
        except _Broken as b:
            self.truncation = f"{self.path}: truncated at byte {b.offset} after {len(out)} complete sweeps ({b.reason})"
        if recovered is not None and recovered.usable:
            self._seek_index = recovered
        seen: set[int] = set()
        return [s for s in out if not (s.sweep_id in seen or seen.add(s.sweep_id))]

    def _gap_index(self) -> list[SweepInfo]:
        stamps: list[int] = []
        color = self._role_topic["color"]
        recovered = None
        if self._seek_index is not None:
            msgs: Iterable[tuple[Schema | None, Channel, Message]] = self._seek_messages([color])
        else:
            recovered = _RecoveredIndex({}, {}, [])
            msgs = self._stream_messages(recovered)
        try:
            for _schema, ch, msg in msgs:
                if ch.topic == color:
                    stamps.append(_header(msg.data)[0])
        except _Broken as b:
            self.truncation = f"{self.path}: truncated at byte {b.offset} ({b.reason})"
        if recovered is not None and recovered.usable:
            self._seek_index = recovered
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
        if wanted is not None and self._seek_index is not None:
            for info in self.sweep_index():
                if info.sweep_id in wanted:
                    try:
                        sweep = self._read_range(info)
                    except _Unreadable as u:
                        self.unreadable[info.sweep_id] = f"{self.path}: sweep {info.sweep_id}: {u.damage.describe()}"
                        continue
                    yield sweep
            if self.truncation is not None:
                raise RecordingError(self.truncation)
            return
        yield from self._stream_sweeps(wanted)

    def _complete(self, asm: _Assembler, info: SweepInfo, wanted: set[int] | None) -> Sweep | None:
        want = wanted is None or info.sweep_id in wanted
        dmg = self._damage_in(info.start_ns, info.end_ns)
        if dmg is not None:
            if want:
                self.unreadable[info.sweep_id] = f"{self.path}: sweep {info.sweep_id}: {dmg.describe()}"
            want = False
        return asm.complete(info, want)

    def _stream_sweeps(self, wanted: set[int] | None) -> Iterator[Sweep]:
        asm = _Assembler(self)
        # Without a marker topic the sweeps come from the time-gap index, and a sweep is complete
        # once the stream has passed its end.
        pending: list[SweepInfo] = [] if "sweep" in self._role_topic else self.sweep_index()
        done = 0
        try:
            for schema, ch, msg in self._stream_messages():
                while pending and msg.log_time > pending[0].end_ns + self._margin_ns:
                    info = pending.pop(0)
                    done += 1
                    sweep = self._complete(asm, info, wanted)
                    if sweep is not None:
                        yield sweep
                role = self._role_of(ch, schema)
                if role == "sweep":
                    info = _marker_info(self._decode(schema, msg.data, ch.topic))
                    if info is None:
                        continue
                    done += 1
                    sweep = self._complete(asm, info, wanted)
                    if sweep is not None:
                        yield sweep
                elif role is not None:
                    asm.feed(role, schema, ch.topic, msg)
        except _Broken as b:
            self.truncation = f"{self.path}: truncated at byte {b.offset} after {done} complete sweeps ({b.reason})"
            raise RecordingError(self.truncation) from None
        for info in pending:
            sweep = self._complete(asm, info, wanted)
            if sweep is not None:
                yield sweep

    def read_sweep(self, sweep_id: int) -> Sweep:
        """One sweep by id: seeks to its time range when the file has a summary, else scans."""
        if self._seek_index is not None:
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
                msgs = self._seek_messages([topic]) if self._seek_index is not None else self._stream_messages()
                tmp = _Assembler(self)
                try:
                    for schema, ch, msg in msgs:
                        if ch.topic == topic:
                            tmp.feed("tf_static", schema, ch.topic, msg)
                except _Broken:
                    pass
                out = tmp.static
            self._static = out
        return list(self._static)

    def _read_range(self, info: SweepInfo) -> Sweep:
        asm = _Assembler(self)
        asm.static = self.static_transforms()
        topics = [self._role_topic[r] for r in ("color", "depth", "camera_info", "tf") if r in self._role_topic]
        for schema, ch, msg in self._seek_messages(
            topics, info.start_ns - self._margin_ns, info.end_ns + self._margin_ns + 1
        ):
            role = self._role_of(ch, schema)
            if role is not None:
                asm.feed(role, schema, ch.topic, msg)
        dmg = self._damage_in(info.start_ns, info.end_ns)
        if dmg is not None:
            raise _Unreadable(dmg)
        sweep = asm.complete(info, True)
        assert sweep is not None
        return sweep

    def read_map(self) -> OccupancyMap | None:
        """The last occupancy grid on the map topic, or None when there is none."""
        topic = self._role_topic.get("map")
        if topic is None and self._seek_index is not None:
            return None
        last: bytes | None = None
        msgs = self._seek_messages([topic]) if (self._seek_index is not None and topic) else self._stream_messages()
        try:
            for schema, ch, msg in msgs:
                if self._role_of(ch, schema) == "map":
                    last = msg.data
        except _Broken:
            pass
        if last is None:
            return None
        try:
            return parse_occupancy_grid(last)
        except Exception as e:  # noqa: BLE001
            raise RecordingError(f"{self.path}: bad occupancy grid on {self.topics_config.map}: {e}") from None

    def __enter__(self) -> RecordingReader:
        return self

    def __exit__(self, *exc: object) -> None:
        return None


class _Assembler:
    """Holds the undecoded messages of the sweep in progress and turns them into a Sweep."""

    MAX_PENDING = 4000

    def __init__(self, reader: RecordingReader) -> None:
        self.r = reader
        self.colors: dict[int, tuple[str, Schema | None, str, bytes]] = {}
        self.depths: dict[int, tuple[Schema | None, str, bytes]] = {}
        self.infos: dict[int, tuple[Schema | None, str, bytes]] = {}
        self.last_info: tuple[Schema | None, str, bytes] | None = None
        self.tf_raw: list[tuple[int, Schema | None, str, bytes]] = []
        self.static: list[tuple[str, str, np.ndarray]] = []

    def feed(self, role: str, schema: Schema | None, topic: str, msg: Message) -> None:
        data = msg.data
        if role == "color":
            stamp, frame_id = _header(data)
            self.colors[stamp] = (frame_id, schema, topic, data)
            if len(self.colors) > self.MAX_PENDING:
                del self.colors[min(self.colors)]
        elif role == "depth":
            self.depths[_header(data)[0]] = (schema, topic, data)
            if len(self.depths) > self.MAX_PENDING:
                del self.depths[min(self.depths)]
        elif role == "camera_info":
            entry = (schema, topic, data)
            self.infos[_header(data)[0]] = entry
            self.last_info = entry
            if len(self.infos) > self.MAX_PENDING:
                del self.infos[min(self.infos)]
        elif role == "tf":
            self.tf_raw.append((msg.log_time, schema, topic, data))
            if len(self.tf_raw) % 2048 == 0:
                oldest = min(self.colors) if self.colors else msg.log_time
                self._prune_tf(oldest - self.r._margin_ns)
        elif role == "tf_static":
            m = self.r._decode(schema, data, topic)
            for t in m.transforms:
                self.static.append((t.header.frame_id, t.child_frame_id, _matrix(t.transform)))

    def _prune_tf(self, before_ns: int) -> None:
        times = [t for t, *_ in self.tf_raw]
        i = bisect.bisect_left(times, before_ns) if times == sorted(times) else 0
        if i > 0:
            del self.tf_raw[:i]

    def _nearest(self, table: dict[int, Any], stamp: int) -> Any:
        hit = table.get(stamp)
        if hit is not None:
            return hit
        best, best_d = None, self.r.pair_tolerance_ns + 1
        for s, v in table.items():
            d = abs(s - stamp)
            if d < best_d:
                best, best_d = v, d
        return best

    def _tf_buffer(self, info: SweepInfo) -> TFBuffer:
        buf = TFBuffer(self.r.tf_tolerance_ns, self.r.tf_max_interp_gap_ns)
        for parent, child, m in self.static:
            buf.set_static(parent, child, m)
        lo, hi = info.start_ns - self.r._margin_ns, info.end_ns + self.r._margin_ns
        for log_time, schema, topic, data in self.tf_raw:
            if not lo <= log_time <= hi:
                continue
            m = self.r._decode(schema, data, topic)
            for t in m.transforms:
                tr, q = t.transform.translation, t.transform.rotation
                buf.add(
                    t.header.frame_id, t.child_frame_id, _stamp_ns(t.header.stamp),
                    np.array([tr.x, tr.y, tr.z]), np.array([q.x, q.y, q.z, q.w]),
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
        self._prune_tf(info.end_ns - self.r._margin_ns)
        return sweep

    def _frame(self, stamp: int, idx: int, tf: TFBuffer, warnings: list[str]) -> Frame | None:
        r = self.r
        frame_id, cschema, ctopic, cdata = self.colors[stamp]
        t_s = f"frame {idx} (t={stamp / 1e9:.3f})"
        dep = self._nearest(self.depths, stamp)
        if dep is None:
            warnings.append(f"{t_s}: no depth image within {r.pair_tolerance_ns / 1e6:.0f} ms, skipped")
            return None
        inf = self._nearest(self.infos, stamp) or self.last_info
        if inf is None:
            warnings.append(f"{t_s}: no camera_info, skipped")
            return None
        pose = tf.lookup(r.map_frame, frame_id, stamp)
        if pose is None:
            warnings.append(f"{t_s}: {tf.why_missing(r.map_frame, frame_id, stamp)}, skipped")
            return None
        k = _intrinsics(r._decode(inf[0], inf[2], inf[1]))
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
        m = self.r._decode(schema, data, topic)
        try:
            if schema is not None and _norm(schema.name) == _COMPRESSED:
                return images.color_from_compressed(m.format, m.data)
            return images.color_from_image(m.encoding, m.height, m.width, m.step, m.data)
        except images.UnknownEncodingError as e:
            raise RecordingError(f"{self.r.path}: {e} on topic {topic}") from None

    def _depth(self, schema: Schema | None, topic: str, data: bytes) -> np.ndarray:
        m = self.r._decode(schema, data, topic)
        try:
            if schema is not None and _norm(schema.name) == _COMPRESSED:
                return images.depth_from_compressed(m.format, m.data)
            return images.depth_from_image(m.encoding, m.height, m.width, m.step, m.is_bigendian, m.data)
        except images.UnknownEncodingError as e:
            raise RecordingError(f"{self.r.path}: {e} on topic {topic}") from None


def _matrix(transform: Any) -> np.ndarray:
    tr, q = transform.translation, transform.rotation
    m = np.eye(4)
    m[:3, :3] = quat_xyzw_to_matrix(np.array([q.x, q.y, q.z, q.w]))
    m[:3, 3] = [tr.x, tr.y, tr.z]
    return m
