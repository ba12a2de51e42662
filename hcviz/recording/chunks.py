"""MCAP chunks and records: reading a file's messages by a forward scan or through its chunk
index, with damage contained (a chunk that fails its CRC or does not decompress is noted and
skipped; a record that does not parse is skipped by scanning forward for the next intact chunk).
"""

from __future__ import annotations

import io
import mmap
import struct
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.reader import SeekingReader
from mcap.records import Channel, Chunk, DataEnd, Message, Schema
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.summary import Summary


@dataclass
class ChunkRef:
    """What :meth:`ChunkScanner.seek_messages` needs of a chunk index entry."""

    chunk_start_offset: int
    message_start_time: int
    message_end_time: int
    message_index_offsets: dict[int, int]


@dataclass
class RecoveredIndex:
    """A chunk index rebuilt by one scan of a file without a summary (up to its break)."""

    schemas: dict[int, Schema]
    channels: dict[int, Channel]
    chunk_indexes: list[ChunkRef]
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


CHUNK_COMPRESSIONS = (b"", b"zstd", b"lz4")
MAX_OPCODE = 0x0F


def chunk_at(buf: bytes | mmap.mmap, p: int) -> Chunk | None:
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
    if (
        start > end
        or clen > 8
        or usize > 1 << 34
        or bytes(buf[body + 32 : body + 32 + clen]) not in CHUNK_COMPRESSIONS
    ):
        return None
    (dlen,) = struct.unpack_from("<Q", buf, body + 32 + clen)
    if 32 + clen + 8 + dlen != length:
        return None
    try:
        chunk: Chunk = Chunk.read(ReadDataStream(io.BytesIO(bytes(buf[body : body + length]))))
        breakup_chunk(chunk, validate_crc=True)
    except Exception:  # noqa: BLE001 - not a chunk after all
        return None
    return chunk


def next_chunk(path: Path, start: int) -> tuple[int, Chunk] | None:
    """The first intact chunk record at or after byte ``start`` of the file (a forward scan)."""
    with open(path, "rb") as fh:
        if fh.seek(0, 2) <= start:
            return None
        with mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ) as mm:
            p = mm.find(bytes([Opcode.CHUNK]), start)
            while p >= 0:
                chunk = chunk_at(mm, p)
                if chunk is not None:
                    return p, chunk
                p = mm.find(bytes([Opcode.CHUNK]), p + 1)
    return None


class BrokenRecord(Exception):
    """A truncation or a corrupt record after which no intact chunk follows."""

    def __init__(self, offset: int, reason: str) -> None:
        super().__init__(reason)
        self.offset = offset
        self.reason = reason


def read_summary(path: Path) -> Summary | None:
    """The MCAP summary of the file when it has one with a chunk index, else None."""
    try:
        with open(path, "rb") as fh:
            s = SeekingReader(fh).get_summary()
        if s is None or not s.chunk_indexes:
            return None
        return s
    except Exception:  # noqa: BLE001 - any failure means: no usable summary
        return None


class ChunkScanner:
    """The messages of one MCAP file, in file order: by a forward scan (:meth:`stream_messages`)
    or through the chunk index (:meth:`seek_messages`); corrupt chunks met are kept in
    :attr:`damage`."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.damage: list[Damage] = []
        """Corrupt chunks met so far (skipped; the reading went on after them)."""
        self.summary: Summary | None = read_summary(path)
        """The MCAP summary (with a chunk index), or None."""
        self.seek_index: Summary | RecoveredIndex | None = self.summary
        """The MCAP summary, or a chunk index recovered by a full scan of a file without one."""

    def note_damage(self, offset: int, start_ns: int, end_ns: int, reason: str) -> Damage:
        """Record a corrupt chunk (once per offset)."""
        for d in self.damage:
            if d.offset == offset:
                return d
        d = Damage(int(offset), int(start_ns), int(end_ns), reason)
        self.damage.append(d)
        return d

    def damage_in(self, start_ns: int, end_ns: int) -> Damage | None:
        """The first corrupt chunk met so far that overlaps [start_ns, end_ns]."""
        return next((d for d in self.damage if d.overlaps(start_ns, end_ns)), None)

    def stream_messages(
        self, collect: RecoveredIndex | None = None
    ) -> Iterator[tuple[Schema | None, Channel, Message]]:
        """Every message in file order, without seeking; raises BrokenRecord at a truncation or a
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
                        broken = BrokenRecord(fh.tell(), f"{type(e).__name__}: {e}".strip())
                        found = next_chunk(self.path, offset + 1)
                        if found is None:
                            raise broken from None
                        resume = found[0]
                        self.note_damage(offset, last_t, found[1].message_start_time, broken.reason)
                        break
                    recs: Iterable[Any] = (rec,)
                    if isinstance(rec, Chunk):
                        try:
                            recs = breakup_chunk(rec, validate_crc=True)
                        except Exception as e:  # noqa: BLE001 - a corrupt chunk: skip it
                            self.note_damage(
                                offset,
                                rec.message_start_time,
                                rec.message_end_time,
                                f"{type(e).__name__}: {e}".strip(),
                            )
                            here = fh.tell()
                            nxt = fh.read(1)
                            fh.seek(here)
                            if nxt and nxt[0] <= MAX_OPCODE and nxt[0] != 0:
                                continue  # its length was intact: the next record follows
                            found = next_chunk(self.path, offset + 1)
                            if found is None:
                                return
                            resume = found[0]
                            break
                    if collect is not None:
                        if isinstance(rec, Chunk):
                            ids = {r.channel_id: 0 for r in recs if isinstance(r, Message)}
                            if ids:
                                collect.chunk_indexes.append(
                                    ChunkRef(offset, rec.message_start_time, rec.message_end_time, ids)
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

    def seek_messages(
        self, topics: list[str], start_ns: int | None = None, end_ns: int | None = None
    ) -> Iterator[tuple[Schema | None, Channel, Message]]:
        """Messages of ``topics`` with log time in [start_ns, end_ns), in file order, reading only
        the chunks the summary's chunk index says may hold them (the summary is parsed once)."""
        summary = self.seek_index
        assert summary is not None, "seek_messages needs a chunk index (the summary or a recovered one)"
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
                    self.note_damage(
                        ci.chunk_start_offset,
                        ci.message_start_time,
                        ci.message_end_time,
                        f"{type(e).__name__}: {e}".strip(),
                    )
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
