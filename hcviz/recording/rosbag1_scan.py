"""A ROS 1 bag read record by record from the start, for bags whose index is missing or cut off
(a truncated bag, or one that was never closed) and which ``rosbags`` therefore refuses.

Bag format 2.0 (``#ROSBAG V2.0\\n``, then records): a record is ``header_len`` (uint32 LE), a
header of fields (``field_len`` uint32, ``name=value``; ``op`` names the record), ``data_len``,
data. ``op`` 0x03 is the bag header, 0x05 a chunk (``compression`` none / bz2 / lz4, ``size``: the
uncompressed size) whose data holds 0x07 connection and 0x02 message-data records, 0x06 an index
(skipped), 0x04 chunk info (skipped); connection and message records may also stand outside chunks.
The scan stops at the first record that is cut off or malformed: what came before is kept, and
:attr:`ScannedBag1.truncation` says where it broke.

:class:`ScannedBag1` offers what :class:`hcviz.recording.rosbags_reader.RosbagsReader` uses of a
``rosbags.highlevel.AnyReader`` (``connections``, ``messages``, ``deserialize``, ``close``), with
types registered from the connections' ``message_definition`` the way AnyReader does it, so topic
discovery, sweeps and decoding run unchanged.
"""

from __future__ import annotations

import bz2
import struct
from collections.abc import Collection, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from rosbags.interfaces import Connection

_MAGIC = b"#ROSBAG V2.0\n"
_MSG, _BAG, _CHUNK, _INDEX, _CHUNK_INFO, _CONN = 0x02, 0x03, 0x05, 0x04, 0x06, 0x07
_U32 = struct.Struct("<I")


class ScanError(Exception):
    """The bag cannot be scanned at all (not a ROS 1 bag 2.0, or no connection before the break)."""


def _fields(buf: bytes | memoryview) -> dict[str, bytes]:
    out: dict[str, bytes] = {}
    pos, n = 0, len(buf)
    while pos < n:
        if pos + 4 > n:
            raise ValueError("header field length cut off")
        (ln,) = _U32.unpack_from(buf, pos)
        pos += 4
        if pos + ln > n:
            raise ValueError("header field cut off")
        raw = bytes(buf[pos : pos + ln])
        pos += ln
        eq = raw.find(b"=")
        if eq < 0:
            raise ValueError("header field without '='")
        out[raw[:eq].decode("latin-1")] = raw[eq + 1 :]
    return out


def _records(
    buf: bytes | memoryview, pos: int = 0, *, partial: bool = False
) -> Iterator[tuple[int, dict[str, bytes], int, int]]:
    """(op, header, data offset, data length) per whole record of ``buf`` from ``pos``; stops
    quietly at the end and raises ValueError at a record that is cut off or malformed (with
    ``partial``, a record whose data is cut off is yielded first, with the length there is)."""
    n = len(buf)
    while pos < n:
        if pos + 4 > n:
            raise ValueError(f"record header length cut off at byte {pos}")
        (hl,) = _U32.unpack_from(buf, pos)
        if pos + 4 + hl + 4 > n:
            raise ValueError(f"record header cut off at byte {pos}")
        header = _fields(buf[pos + 4 : pos + 4 + hl])
        (dl,) = _U32.unpack_from(buf, pos + 4 + hl)
        start = pos + 8 + hl
        if start + dl > n:
            if partial and len(header.get("op", b"")) == 1:
                yield header["op"][0], header, start, n - start
            raise ValueError(f"record data cut off at byte {pos} ({n - start} of {dl} bytes)")
        op = header.get("op", b"")
        if len(op) != 1:
            raise ValueError(f"record without an op at byte {pos}")
        yield op[0], header, start, dl
        pos = start + dl


def _decompress(kind: str, data: bytes, whole: bool) -> bytes:
    """A chunk's records; of a chunk cut off (not ``whole``), as much as its bytes give."""
    if kind == "none":
        return data
    if kind == "bz2":
        return bz2.decompress(data) if whole else bz2.BZ2Decompressor().decompress(data)
    if kind == "lz4":
        import lz4.frame  # type: ignore[import-untyped]

        out: bytes = (
            lz4.frame.decompress(data) if whole else lz4.frame.LZ4FrameDecompressor().decompress(data)
        )
        return out
    raise ValueError(f"unknown chunk compression {kind!r}")


def _chunk_records(inner: bytes, whole: bool) -> Iterator[tuple[int, dict[str, bytes], int, int]]:
    try:
        yield from _records(inner)
    except ValueError:
        if whole:
            raise


@dataclass
class _Chunk:
    offset: int  # of the chunk's data in the file
    length: int
    compression: str
    size: int
    whole: bool = True
    start: int = 1 << 62
    end: int = -1
    conns: set[int] = field(default_factory=set)


def _time(raw: bytes) -> int:
    sec, nsec = struct.unpack("<II", raw[:8])
    return int(sec) * 1_000_000_000 + int(nsec)


class ScannedBag1:
    """A ROS 1 bag read without its index (see the module docstring)."""

    def __init__(self, path: str | Path) -> None:
        from rosbags.interfaces import (
            Connection,
            ConnectionExtRosbag1,
            MessageDefinition,
            MessageDefinitionFormat,
        )
        from rosbags.rosbag1.reader import normalize
        from rosbags.typesys import Stores, get_types_from_msg, get_typestore
        from rosbags.typesys.msg import normalize_msgtype

        self.path = Path(path)
        self.truncation: str | None = None
        self._chunks: list[_Chunk] = []
        self._loose: list[tuple[int, int, bytes]] = []  # (conn, time, raw) outside chunks
        counts: dict[int, int] = {}
        conns: dict[int, tuple[str, dict[str, bytes]]] = {}
        data = self.path.read_bytes()
        if not data.startswith(_MAGIC):
            raise ScanError("not a ROS 1 bag (format 2.0)")
        view = memoryview(data)

        def conn_record(header: dict[str, bytes], buf: bytes | memoryview, start: int, dl: int) -> None:
            cid = _U32.unpack(header["conn"])[0]
            if cid not in conns:
                conns[cid] = (header["topic"].decode(), _fields(buf[start : start + dl]))

        try:
            for op, header, start, dl in _records(view, len(_MAGIC), partial=True):
                if op == _CONN:
                    conn_record(header, view, start, dl)
                elif op == _MSG:
                    cid = _U32.unpack(header["conn"])[0]
                    self._loose.append((cid, _time(header["time"]), bytes(view[start : start + dl])))
                    counts[cid] = counts.get(cid, 0) + 1
                elif op == _CHUNK:
                    ch = _Chunk(
                        start,
                        dl,
                        header["compression"].decode(),
                        _U32.unpack(header["size"])[0],
                        whole=start + dl <= len(view) and _U32.unpack_from(view, start - 4)[0] == dl,
                    )
                    inner = _decompress(ch.compression, bytes(view[start : start + dl]), ch.whole)
                    for iop, ih, istart, idl in _chunk_records(inner, ch.whole):
                        if iop == _CONN:
                            conn_record(ih, inner, istart, idl)
                        elif iop == _MSG:
                            cid = _U32.unpack(ih["conn"])[0]
                            t = _time(ih["time"])
                            ch.start, ch.end = min(ch.start, t), max(ch.end, t)
                            ch.conns.add(cid)
                            counts[cid] = counts.get(cid, 0) + 1
                    self._chunks.append(ch)
                # the bag header, indexes and chunk infos: nothing needed
        except Exception as e:  # noqa: BLE001 - the break: what came before is kept
            self.truncation = f"the bag breaks off ({type(e).__name__}: {e})"
        if not conns:
            raise ScanError(self.truncation or "no connection record")
        typs: dict[str, Any] = {}
        self.connections: list[Connection] = []
        for cid, (topic, f) in sorted(conns.items()):
            msgtype = normalize_msgtype(f["type"].decode())
            msgdef = f.get("message_definition", b"").decode()
            typs.update(get_types_from_msg(msgdef, msgtype))
            latching = f.get("latching", b"").decode()
            self.connections.append(
                Connection(
                    cid,
                    normalize(topic),
                    msgtype,
                    MessageDefinition(MessageDefinitionFormat.MSG, msgdef),
                    f.get("md5sum", b"").decode(),
                    counts.get(cid, 0),
                    ConnectionExtRosbag1(
                        f["callerid"].decode() if "callerid" in f else None,
                        int(latching) if latching else None,
                    ),
                    self,
                )
            )
        self.typestore = get_typestore(Stores.EMPTY)
        self.typestore.register(typs)
        self._data: bytes | None = data

    def messages(
        self, connections: Collection[Connection] = (), start: int | None = None, stop: int | None = None
    ) -> Iterator[tuple[Connection, int, bytes]]:
        """(connection, time ns, raw ROS 1 bytes) in time order within each chunk, chunks in file
        order; only ``connections`` (all when empty), time in [start, stop)."""
        if self._data is None:
            raise ValueError("the bag is closed")
        by_id = {c.id: c for c in (connections or self.connections)}
        lo = -1 if start is None else start
        hi = 1 << 63 if stop is None else stop

        def keep(cid: int, t: int) -> bool:
            return cid in by_id and lo <= t < hi

        loose = sorted((m for m in self._loose if keep(m[0], m[1])), key=lambda m: m[1])
        for cid, t, raw in loose:
            yield by_id[cid], t, raw
        for ch in self._chunks:
            if ch.end < lo or ch.start >= hi or not (ch.conns & by_id.keys()):
                continue
            inner = _decompress(ch.compression, self._data[ch.offset : ch.offset + ch.length], ch.whole)
            found = []
            for op, h, s, dl in _chunk_records(inner, ch.whole):
                if op == _MSG:
                    cid = _U32.unpack(h["conn"])[0]
                    t = _time(h["time"])
                    if keep(cid, t):
                        found.append((t, cid, s, dl))
            found.sort(key=lambda m: m[0])
            for t, cid, s, dl in found:
                yield by_id[cid], t, inner[s : s + dl]

    def deserialize(self, raw: bytes, msgtype: str) -> object:
        """One ROS 1 message decoded (rosbags' message class of ``msgtype``)."""
        msg: object = self.typestore.deserialize_ros1(raw, msgtype)
        return msg

    def close(self) -> None:
        self._data = None
