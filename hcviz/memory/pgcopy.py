"""PostgreSQL's binary ``COPY`` format built with numpy: a whole batch of rows is one buffer, made
with a few array operations per column and none per row (``COPY … FROM STDIN (FORMAT BINARY)``).

The format (PostgreSQL documentation, "COPY", binary format): the 19-byte signature and header,
then per row a big-endian int16 field count and per field an int32 length (-1: NULL) followed by
the value in the type's binary (``recv``) form — big-endian integers and IEEE floats, the bytes of
a ``bytea`` or UTF-8 ``text``, WKB for a PostGIS ``geometry``, version byte 1 + JSON text for
``jsonb`` — and the int16 trailer -1.

A column is a :class:`Fixed` (every row the same width: numbers, fixed-size blobs) or a
:class:`Varying` (bytes of rows concatenated with their offsets, and which rows are NULL); a
:class:`Record` is several fixed-width columns as one numpy structured array, length words
included, filled by field assignment (the cheapest layout for many columns).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import numpy.typing as npt

__all__ = [
    "ARRAY_OID",
    "SIGNATURE",
    "TRAILER",
    "Fixed",
    "Record",
    "Varying",
    "encode_array",
    "encode_rows",
    "jsonb",
    "text",
]

SIGNATURE = b"PGCOPY\n\xff\r\n\x00" + b"\x00\x00\x00\x00" + b"\x00\x00\x00\x00"
"""The signature, the flags field (no OIDs) and an empty header extension."""
TRAILER = b"\xff\xff"


class Fixed:
    """A column whose values all have one width: ``values`` converted to ``dtype`` (big-endian
    numbers, e.g. ``">i8"``, ``">f8"``) or an (N, W) uint8 array of raw bytes per row."""

    def __init__(self, values: np.ndarray | Sequence[float], dtype: str | None = None) -> None:
        if dtype is None:
            raw = np.ascontiguousarray(values, dtype=np.uint8)
            if raw.ndim != 2:
                raise ValueError(f"raw fixed-width column must be (N, W) bytes, got shape {raw.shape}")
        else:
            arr = np.ascontiguousarray(values, dtype=np.dtype(dtype))
            if arr.ndim != 1:
                raise ValueError(f"a fixed-width column is one value per row, got shape {arr.shape}")
            raw = arr.view(np.uint8).reshape(len(arr), arr.dtype.itemsize)
        self.raw = raw
        self.n = len(raw)

    @classmethod
    def same(cls, value: bytes, n: int) -> Fixed:
        """The same bytes (a ``text`` or ``bytea`` value) in every one of ``n`` rows."""
        return cls(np.broadcast_to(np.frombuffer(value, np.uint8), (n, len(value))))


class Record:
    """Consecutive fixed-width columns of ``n`` rows as one structured array: ``fields`` are
    (name, numpy dtype of the value in its binary form, e.g. ``">i8"``, ``np.dtype(("<f8", (13,)))``
    for 104 raw bytes, a structured dtype); set each with ``record[name] = values``."""

    def __init__(self, n: int, fields: Sequence[tuple[str, npt.DTypeLike]]) -> None:
        layout: list[tuple[str, Any]] = []
        for name, dtype in fields:
            layout += [(f"{name}__length", ">i4"), (name, np.dtype(dtype))]
        self.values = np.zeros(n, np.dtype(layout))  # packed: no padding between fields
        for name, dtype in fields:
            self.values[f"{name}__length"] = np.dtype(dtype).itemsize
        self.n = n
        self.n_fields = len(fields)

    def __setitem__(self, name: str, values: npt.ArrayLike) -> None:
        self.values[name] = values

    def __getitem__(self, name: str) -> np.ndarray:
        return self.values[name]

    @property
    def raw(self) -> np.ndarray:
        """The rows' bytes, length words included: (N, W) uint8."""
        return self.values.view(np.uint8).reshape(self.n, self.values.dtype.itemsize)


class Varying:
    """A column of byte strings: ``data`` the rows' bytes concatenated, ``offsets`` (N + 1) where
    each starts, ``null`` (N bools, optional) the rows that are NULL (their bytes, if any, ignored)."""

    def __init__(self, data: bytes, offsets: np.ndarray, null: np.ndarray | None = None) -> None:
        self.data = np.frombuffer(data, dtype=np.uint8)
        self.offsets = np.asarray(offsets, dtype=np.int64)
        self.n = len(self.offsets) - 1
        if self.n < 0 or self.offsets[0] != 0 or self.offsets[-1] != len(self.data):
            raise ValueError("offsets must run from 0 to the length of the data")
        if np.any(np.diff(self.offsets) < 0):
            raise ValueError("offsets must not decrease")
        self.null = None if null is None else np.asarray(null, dtype=bool)
        if self.null is not None and len(self.null) != self.n:
            raise ValueError("one NULL flag per row")

    @classmethod
    def of(cls, values: Sequence[bytes | None]) -> Varying:
        """From one ``bytes`` (or None: NULL) per row."""
        null = np.fromiter((v is None for v in values), bool, len(values))
        chunks = [b"" if v is None else bytes(v) for v in values]
        offsets = np.zeros(len(chunks) + 1, np.int64)
        np.cumsum(np.fromiter(map(len, chunks), np.int64, len(chunks)), out=offsets[1:])
        return cls(b"".join(chunks), offsets, null if null.any() else None)


def text(values: Sequence[str | None]) -> Varying:
    """A ``text`` column (UTF-8)."""
    return Varying.of([None if v is None else v.encode("utf-8") for v in values])


def jsonb(texts: Sequence[str | None]) -> Varying:
    """A ``jsonb`` column from JSON texts (None: NULL): the binary form is version 1 + the text."""
    return Varying.of([None if t is None else b"\x01" + t.encode("utf-8") for t in texts])


def _scatter(out: np.ndarray, pos: np.ndarray, raw: np.ndarray) -> None:
    """``out[pos[i] : pos[i] + W] = raw[i]`` for every row i of the (N, W) bytes ``raw``."""
    if raw.shape[1]:
        out[pos[:, None] + np.arange(raw.shape[1])] = raw


def _blocks(columns: Sequence[Fixed | Record | Varying], n: int) -> list[np.ndarray | Varying]:
    """Runs of fixed-width columns joined, with their length words, into one (N, W) byte block
    each (one scatter per run instead of two per column); varying columns as they are."""
    out: list[np.ndarray | Varying] = []
    run: list[np.ndarray] = []
    for col in columns:
        if isinstance(col, Record):
            run.append(col.raw)
        elif isinstance(col, Fixed):
            word = np.frombuffer(np.array(col.raw.shape[1], ">i4").tobytes(), np.uint8)
            run += [np.broadcast_to(word, (n, 4)), col.raw]
        else:
            if run:
                out.append(run[0] if len(run) == 1 else np.hstack(run))
                run = []
            out.append(col)
    if run:
        out.append(run[0] if len(run) == 1 else np.hstack(run))
    return out


ARRAY_OID = {
    "int8": (20, 1016),
    "int4": (23, 1007),
    "float8": (701, 1022),
    "bytea": (17, 1001),
    "text": (25, 1009),
}
"""(element, array) type OIDs of the arrays :func:`encode_array` makes."""


def encode_array(column: Fixed | Varying, element: str) -> bytes:
    """A one-dimensional array's binary (``array_recv``) form of the column's values, ``element``
    a key of :data:`ARRAY_OID` (the values in that type's binary form): the header (dimensions,
    NULL flag, element OID, length, lower bound 1), then per value its int32 length (-1: NULL)
    and bytes (a few numpy operations per array, none per value)."""
    n = column.n
    if not n:
        return np.array([0, 0, ARRAY_OID[element][0]], ">i4").tobytes()
    if isinstance(column, Fixed):
        w = column.raw.shape[1]
        body = np.empty((n, 4 + w), np.uint8)
        body[:, :4] = np.frombuffer(np.array(w, ">i4").tobytes(), np.uint8)
        body[:, 4:] = column.raw
        null = False
    else:
        w = np.diff(column.offsets)
        keep = np.ones(n, bool) if column.null is None else ~column.null
        null = not keep.all()
        kept = np.where(keep, w, 0)
        body = np.empty(4 * n + int(kept.sum()), np.uint8)
        starts = 4 * np.arange(n) + np.cumsum(kept) - kept
        words = np.where(keep, w, -1).astype(">i4").view(np.uint8).reshape(n, 4)
        at = (starts[:, None] + np.arange(4)).ravel()
        body[at] = words.ravel()
        data = column.data if not null else column.data[np.repeat(keep, w)]
        if len(data):
            is_data = np.ones(len(body), bool)
            is_data[at] = False
            body[is_data] = data
    head = np.array([1, int(null), ARRAY_OID[element][0], n, 1], ">i4").tobytes()
    return head + body.tobytes()


def encode_rows(columns: Sequence[Fixed | Record | Varying]) -> bytes:
    """One binary ``COPY`` stream (signature, every row, trailer) of the columns' rows."""
    if not columns:
        raise ValueError("at least one column")
    n = columns[0].n
    if any(c.n != n for c in columns):
        raise ValueError(f"columns of different lengths: {[c.n for c in columns]}")
    n_fields = sum(c.n_fields if isinstance(c, Record) else 1 for c in columns)
    if n_fields > 32767:
        raise ValueError("too many columns for one COPY row")
    blocks = _blocks(columns, n)
    widths = np.empty((n, len(blocks)), np.int64)  # bytes of each block in each row, words included
    for j, b in enumerate(blocks):
        if isinstance(b, Varying):
            w = np.diff(b.offsets)
            widths[:, j] = 4 + (w if b.null is None else np.where(b.null, 0, w))
        else:
            widths[:, j] = b.shape[1]
    if n and int(widths.max()) >= 2**31:
        raise ValueError("a field of 2 GiB or more cannot be copied")
    row_size = 2 + widths.sum(axis=1)
    starts = np.zeros(n, np.int64)
    if n:
        np.cumsum(row_size[:-1], out=starts[1:])
    starts += len(SIGNATURE)
    out = np.empty(len(SIGNATURE) + int(row_size.sum()) + len(TRAILER), np.uint8)
    out[: len(SIGNATURE)] = np.frombuffer(SIGNATURE, np.uint8)
    out[-len(TRAILER) :] = np.frombuffer(TRAILER, np.uint8)
    count = np.full(n, n_fields, ">i2")
    _scatter(out, starts, count.view(np.uint8).reshape(n, 2))
    pos = starts + 2
    for j, b in enumerate(blocks):
        if isinstance(b, Varying):
            w = widths[:, j] - 4
            length = w if b.null is None else np.where(b.null, -1, w)
            _scatter(out, pos, length.astype(">i4").view(np.uint8).reshape(n, 4))
            total = int(w.sum())
            if total:
                # byte k of row i goes from data[offsets[i] + k] to out[pos[i] + 4 + k]
                row = np.repeat(np.arange(n), w)
                within = np.arange(total) - np.repeat(np.cumsum(w) - w, w)
                out[pos[row] + 4 + within] = b.data[b.offsets[:-1][row] + within]
        else:
            _scatter(out, pos, b)
        pos = pos + widths[:, j]
    return out.tobytes()
