"""Damaging recordings on purpose: find a sweep's chunk, flip bytes in it (the damage tests)."""

from __future__ import annotations

from pathlib import Path

from mcap.reader import make_reader


def chunk_indexes(path: Path):
    """The chunk indexes of an MCAP file's summary."""
    with open(path, "rb") as fh:
        return make_reader(fh).get_summary().chunk_indexes


def sweep_chunk(path: Path, truth, sweep: int):
    """The (largest) chunk that holds sweep ``sweep``'s frames, and only that sweep's."""
    info = truth.sweeps[sweep]
    inside = [
        c
        for c in chunk_indexes(path)
        if c.message_start_time >= info.start_ns - 10**9
        and c.message_end_time <= info.end_ns
        and c.compressed_size > 1000
    ]
    assert inside, "the writer put no chunk of its own around this sweep"
    return max(inside, key=lambda c: c.compressed_size)


def flip_middle(path: Path, truth, out: Path, sweep: int = 1, n: int = 16) -> int:
    """Write ``out``: ``path`` with ``n`` bytes flipped in the middle of sweep ``sweep``'s chunk."""
    data = bytearray(path.read_bytes())
    c = sweep_chunk(path, truth, sweep)
    mid = c.chunk_start_offset + c.chunk_length // 2
    data[mid : mid + n] = bytes(b ^ 0xFF for b in data[mid : mid + n])
    out.write_bytes(bytes(data))
    return c.chunk_start_offset
