"""Follow an MCAP recording that is still being written: read every complete chunk, know each
sweep once its marker and its frames are in the file, keep polling for new chunks, and finish
when the writer closes the file (the MCAP data-end record) or when told to stop.

:class:`RecordingFollower` is an indexer: :meth:`~RecordingFollower.poll` reads what the file has
gained since the last poll (records whose length is not yet all on disk are left for the next
poll: a half-written last chunk is not an error while following) and returns the sweeps it
completed; it keeps a chunk index of the file as it goes, so :meth:`~RecordingFollower.read_sweep`
reads one sweep by seeking through it (:class:`~hcviz.recording.reader.RecordingReader` with that
index) without holding any image in memory. :meth:`~RecordingFollower.follow` yields the sweeps'
:class:`SweepInfo` as they complete, polling in between.

A sweep is complete when its marker has arrived and the frames its pattern has (51 ``complete``,
17 ``medium``) lie in its time range, or, when some are missing, once the stream has passed the
sweep's end by the tf margin (then it is finished with what it has and a warning; with none of
its frames it is dropped with a warning). Frames after the last marker when the file closes (a
sweep cut short) are dropped with a warning. A recording without marker topic is split at time
gaps between colour frames, as the reader splits it.

The file may be renamed while followed (the simulator writes ``.NAME.part`` and renames it once
complete): the open file is read on, and sweeps are read from whichever name holds it.
"""

from __future__ import annotations

import bisect
import io
import os
import struct
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, Message, Schema
from mcap.stream_reader import breakup_chunk
from mcap_ros2.decoder import DecoderFactory

from hcviz.errors import RecordingError
from hcviz.recording.assembly import cdr_header, schema_type
from hcviz.recording.chunks import MAX_OPCODE, ChunkRef, Damage, RecoveredIndex, next_chunk
from hcviz.recording.sweep_index import marker_info, pattern_of
from hcviz.recording.types import OccupancyMap, Sweep, SweepInfo

if TYPE_CHECKING:
    from hcviz.recording.reader import RecordingReader

MCAP_MAGIC = b"\x89MCAP0\r\n"
PATTERN_FRAMES = {"complete": 51, "medium": 17}
"""Frames a sweep of a known pan-tilt pattern has."""
_IMAGE_TYPES = ("sensor_msgs/Image", "sensor_msgs/CompressedImage")
_MARKER_TYPE = "diagnostic_msgs/DiagnosticArray"


def final_name(path: Path) -> Path | None:
    """The name a file being written as ``.NAME.part`` gets once complete (``NAME``), else None."""
    path = Path(path)
    if path.name.startswith(".") and path.name.endswith(".part") and len(path.name) > 6:
        return path.with_name(path.name[1:-5])
    return None


def is_closed_mcap(path: Path) -> bool:
    """Whether an MCAP file is finished: it ends with the MCAP magic (after its footer)."""
    try:
        with open(path, "rb") as fh:
            if fh.seek(0, 2) < 2 * len(MCAP_MAGIC):
                return False
            fh.seek(-len(MCAP_MAGIC), 2)
            return fh.read(len(MCAP_MAGIC)) == MCAP_MAGIC
    except OSError:
        return False


def is_growing_recording(path: Path) -> bool:
    """Whether ``path`` is an MCAP that a writer has not finished (no footer yet), or a
    ``.part`` file (the simulator's name while writing)."""
    path = Path(path)
    if path.name.endswith(".part"):
        return True
    try:
        with open(path, "rb") as fh:
            if fh.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
                return False
    except OSError:
        return False
    return not is_closed_mcap(path)


class RecordingFollower:
    """Index a growing hcviz MCAP as it is written; read its complete sweeps.

    ``path``: the file (it need not exist yet). ``alt_path``: the name it will have once complete
    (followed when ``path`` is gone before it was opened, and read from after a rename; default:
    ``NAME`` for a ``.NAME.part``).
    ``writer_alive``: a callable that says whether the writer still runs (when it returns False the
    file is read to its end and the following ends, as for a recording cut short).
    ``idle_timeout_s``: end when the file has not grown for this long (None: wait for ever).
    """

    def __init__(
        self,
        path: str | Path,
        *,
        alt_path: str | Path | None = None,
        writer_alive: Callable[[], bool] | None = None,
        poll_s: float = 0.25,
        idle_timeout_s: float | None = None,
        color_topic: str = "/head_xtion/rgb/image_color",
        sweep_topic: str = "/hcviz/sweep",
        sweep_gap_s: float = 8.0,
        margin_s: float = 3.0,
    ) -> None:
        self.path = Path(path)
        self.alt_path = final_name(self.path) if alt_path is None else Path(alt_path)
        self.writer_alive = writer_alive
        self.poll_s = float(poll_s)
        self.idle_timeout_s = idle_timeout_s
        base = color_topic.removesuffix("/compressed")
        self._color_topics = {base, base + "/compressed"}
        self._sweep_topic = sweep_topic
        self._gap_ns = int(sweep_gap_s * 1e9)
        self._margin_ns = int(margin_s * 1e9)
        self._fh: Any = None
        self._opened: Path | None = None
        self._ino: int | None = None
        self._pos = 0
        self._lock = threading.RLock()
        self._decoders = DecoderFactory()
        self._local = threading.local()
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self.chunks: list[ChunkRef] = []
        """The chunk index of what has been read (offsets in the file)."""
        self.index: list[SweepInfo] = []
        """The complete sweeps, in the order they completed."""
        self.warnings: list[str] = []
        """Sweeps set aside (finished with missing frames, dropped), one line each."""
        self.damage: list[Damage] = []
        self.closed = False
        """The writer finished the file (its data-end record was read)."""
        self.ended = False
        """Nothing more will come: closed, the writer is gone, or the idle timeout passed."""
        self.truncation: str | None = None
        """Why the following ended before the file was closed (one line), else None."""
        self.newest_ns = 0
        """The newest log time read so far."""
        self.arrived: dict[int, float] = {}
        """Sweep id → ``time.time()`` when the follower saw it complete."""
        self._marker_mode = False
        self._seen_ids: set[int] = set()
        self._colours: list[int] = []
        self._held: list[SweepInfo] = []
        self._group: list[int] = []
        self._last_growth = time.monotonic()
        self._marker_end = -1

    # -- the file -------------------------------------------------------------------------------

    def _open(self) -> bool:
        if self._fh is not None:
            return True
        for p in (self.path, self.alt_path):
            if p is None:
                continue
            try:
                fh = open(p, "rb")  # noqa: SIM115 - kept open while following, closed in close()
            except OSError:
                continue
            self._fh, self._opened, self._ino = fh, p, os.fstat(fh.fileno()).st_ino
            return True
        return False

    def current_path(self) -> Path:
        """The name that holds the followed file now (after a rename: ``alt_path``)."""
        for p in (self._opened, self.path, self.alt_path):
            if p is None:
                continue
            try:
                if self._ino is None or os.stat(p).st_ino == self._ino:
                    return p
            except OSError:
                continue
        return self._opened or self.path

    def close(self) -> None:
        with self._lock:
            if self._fh is not None:
                self._fh.close()
                self._fh = None

    # -- polling --------------------------------------------------------------------------------

    def poll(self) -> list[SweepInfo]:
        """Read what the file gained since the last poll; the sweeps that became complete."""
        with self._lock:
            if self.ended:
                return []
            alive = self.writer_alive() if self.writer_alive is not None else True
            new: list[SweepInfo] = []
            if self._open():
                grew = self._read_records(new)
                now = time.monotonic()
                if grew:
                    self._last_growth = now
                idle = self.idle_timeout_s is not None and now - self._last_growth > self.idle_timeout_s
                if self.closed or not alive or idle:
                    if not self.closed:
                        self._read_records(new)  # what the writer wrote before it went
                        why = (
                            "the writer stopped" if not alive else f"no growth for {self.idle_timeout_s:g} s"
                        )
                        self.truncation = (
                            f"{self.path}: {why} before closing the file (read to byte {self._pos})"
                        )
                    self._finish(new)
            elif not alive:
                self.truncation = f"{self.path}: the writer stopped before writing anything"
                self._finish(new)
            return new

    def follow(self, stop_event: threading.Event | None = None) -> Iterator[SweepInfo]:
        """Every complete sweep (from the first in the file, also those an earlier :meth:`poll`
        found) as it completes, polling every ``poll_s``; returns when the following ended or
        ``stop_event`` is set."""
        i = 0
        while True:
            if stop_event is not None and stop_event.is_set():
                return
            self.poll()
            if i < len(self.index):
                i += 1
                yield self.index[i - 1]
                continue
            if self.ended:
                return
            if stop_event is not None:
                stop_event.wait(self.poll_s)
            else:
                time.sleep(self.poll_s)

    def _read_records(self, new: list[SweepInfo]) -> bool:
        """Parse the complete records after the last position; True when any was read."""
        fh = self._fh
        size = os.fstat(fh.fileno()).st_size
        start = self._pos
        if self._pos == 0:
            if size < len(MCAP_MAGIC):
                return False
            fh.seek(0)
            magic = fh.read(len(MCAP_MAGIC))
            if magic != MCAP_MAGIC:
                raise RecordingError(f"{self.path}: not an MCAP file (starts with {magic!r})")
            self._pos = len(MCAP_MAGIC)
        while not self.closed and size - self._pos >= 9:
            fh.seek(self._pos)
            head = fh.read(9)
            op = head[0]
            (length,) = struct.unpack_from("<Q", head, 1)
            if op == 0 or op > MAX_OPCODE:
                if not self._resync(size, "a record that does not parse"):
                    break
                continue
            end = self._pos + 9 + length
            if end > size:
                break  # not all on disk yet
            body = fh.read(length)
            offset, self._pos = self._pos, end
            if op == Opcode.CHUNK:
                self._chunk(offset, body, new)
            elif op == Opcode.SCHEMA:
                self._record(Schema.read(ReadDataStream(io.BytesIO(body))), new)
            elif op == Opcode.CHANNEL:
                self._record(Channel.read(ReadDataStream(io.BytesIO(body))), new)
            elif op == Opcode.MESSAGE:
                self._record(Message.read(ReadDataStream(io.BytesIO(body)), length), new)
            elif op == Opcode.DATA_END:
                self.closed = True
        return self._pos != start

    def _resync(self, size: int, why: str) -> bool:
        found = next_chunk(self.current_path(), self._pos + 1)
        if found is None:
            if self.closed or size - self._pos > 64 << 20:
                self.damage.append(Damage(self._pos, self.newest_ns, self.newest_ns, why))
            return False  # wait: the next chunk may not be written yet
        self.damage.append(Damage(self._pos, self.newest_ns, found[1].message_start_time, why))
        self._pos = found[0]
        return True

    def _chunk(self, offset: int, body: bytes, new: list[SweepInfo]) -> None:
        try:
            chunk = Chunk.read(ReadDataStream(io.BytesIO(body)))
            records = breakup_chunk(chunk, validate_crc=True)
        except Exception as e:  # noqa: BLE001 - a corrupt chunk: noted, the reading goes on
            start, end = struct.unpack_from("<QQ", body, 0) if len(body) >= 16 else (0, 0)
            self.damage.append(Damage(offset, start, end, f"{type(e).__name__}: {e}".strip()))
            # in the index with no channel list: a sweep read over its range meets the damage
            self.chunks.append(ChunkRef(offset, start, end, {}))
            return
        ids = {r.channel_id: 0 for r in records if isinstance(r, Message)}
        if ids:
            self.chunks.append(ChunkRef(offset, chunk.message_start_time, chunk.message_end_time, ids))
        for rec in records:
            self._record(rec, new)

    def _record(self, rec: Any, new: list[SweepInfo]) -> None:
        if isinstance(rec, Schema):
            self.schemas[rec.id] = rec
            return
        if isinstance(rec, Channel):
            self.channels[rec.id] = rec
            if rec.topic == self._sweep_topic:
                self._marker_mode = True
            return
        if not isinstance(rec, Message):
            return
        ch = self.channels.get(rec.channel_id)
        if ch is None:
            return
        self.newest_ns = max(self.newest_ns, rec.log_time)
        self._release_held(rec.log_time, new)
        schema = self.schemas.get(ch.schema_id)
        kind = schema_type(schema.name) if schema is not None else ""
        if ch.topic in self._color_topics and kind in _IMAGE_TYPES:
            stamp = cdr_header(rec.data)[0]
            if not self._marker_mode and self._group and stamp - self._group[-1] > self._gap_ns:
                self._close_group(new)
            bisect.insort(self._colours, stamp)
            if not self._marker_mode:
                self._group.append(stamp)
        elif ch.topic == self._sweep_topic and kind == _MARKER_TYPE and schema is not None:
            decode = self._decoders.decoder_for("cdr", schema)
            info = marker_info(decode(rec.data)) if decode is not None else None
            if info is not None and info.sweep_id not in self._seen_ids:
                self._seen_ids.add(info.sweep_id)
                self._held.append(info)
                self._release_held(rec.log_time, new)

    def _frames_in(self, info: SweepInfo) -> int:
        lo = bisect.bisect_left(self._colours, info.start_ns)
        return bisect.bisect_right(self._colours, info.end_ns) - lo

    def _release_held(self, log_time: int | None, new: list[SweepInfo]) -> None:
        """Complete the held sweeps in order: those with all their frames; those the stream has
        passed (``log_time`` beyond their end and margin) or, with ``log_time`` None at the end,
        every one."""
        while self._held:
            info = self._held[0]
            have = self._frames_in(info)
            want = PATTERN_FRAMES.get(info.pattern)
            if want is None or have >= want:
                self._complete(info, new)
            elif log_time is not None and log_time <= info.end_ns + self._margin_ns:
                return
            elif have == 0:
                self._held.pop(0)
                self.warnings.append(
                    f"{self.path.name}: sweep {info.sweep_id}: its marker came but none of its frames: dropped"
                )
                continue
            else:
                self.warnings.append(
                    f"{self.path.name}: sweep {info.sweep_id}: {have} of {want} frames arrived: "
                    "finished with those"
                )
                self._complete(info, new)

    def _complete(self, info: SweepInfo, new: list[SweepInfo]) -> None:
        if self._held and self._held[0] is info:
            self._held.pop(0)
        self._marker_end = max(self._marker_end, info.end_ns)
        self.index.append(info)
        self.arrived[info.sweep_id] = time.time()
        new.append(info)

    def _close_group(self, new: list[SweepInfo]) -> None:
        g = self._group
        self._group = []
        info = SweepInfo(len(self.index), "", g[0], g[-1], pattern_of(len(g)))
        self._complete(info, new)

    def _finish(self, new: list[SweepInfo]) -> None:
        self._release_held(None, new)
        if not self._marker_mode and self._group:
            self._close_group(new)
        if self._marker_mode:
            left = len(self._colours) - bisect.bisect_right(self._colours, self._marker_end)
            if left:
                self.warnings.append(
                    f"{self.path.name}: {left} frames after the last sweep marker (a sweep the "
                    "recording ended in): dropped"
                )
        self.ended = True

    # -- reading sweeps -------------------------------------------------------------------------

    def chunk_index(self) -> RecoveredIndex:
        """A copy of the chunk index read so far (schemas, channels, chunks)."""
        with self._lock:
            return RecoveredIndex(dict(self.schemas), dict(self.channels), list(self.chunks))

    def reader(self) -> RecordingReader:
        """A :class:`~hcviz.recording.reader.RecordingReader` of this thread on the file, seeking
        through the chunk index read so far."""
        from hcviz.recording.reader import RecordingReader

        path = self.current_path()
        cached: RecordingReader | None = getattr(self._local, "reader", None)
        if cached is None or cached.path != path:
            cached = self._local.reader = RecordingReader(path)
        with self._lock:
            cached.adopt_index(self.chunk_index(), list(self.index))
        return cached

    def read_sweep(self, sweep_id: int) -> Sweep:
        """One complete sweep (frames decoded, poses resolved) by seeking through the chunk index."""
        return self.reader().read_sweep(int(sweep_id))

    def read_map(self) -> OccupancyMap | None:
        """The newest occupancy grid read so far, or None."""
        if not any(c.topic for c in self.channels.values()):
            return None
        try:
            return self.reader().read_map()
        except RecordingError:
            return None
