"""A recording that grows on disk while a test follows it: the bytes of a finished MCAP copied
into a new file a slice at a time (cutting chunks in half on the way), by a writer thread."""

from __future__ import annotations

import os
import threading
import time
from pathlib import Path


class GrowingCopy(threading.Thread):
    """Copy ``src`` into ``dst`` ``piece`` bytes at a time with ``pause_s`` between pieces
    (``stop_at``: stop after this many bytes, leaving the file unfinished, as a killed writer does;
    ``hold_at``: wait there until :attr:`release` is set).
    ``written_at`` holds (bytes on disk, time.time()) after each piece."""

    def __init__(
        self,
        src: Path,
        dst: Path,
        *,
        piece: int = 64 << 10,
        pause_s: float = 0.01,
        stop_at: int | None = None,
        hold_at: int | None = None,
    ) -> None:
        super().__init__(name="growing-copy", daemon=True)
        self.src, self.dst = Path(src), Path(dst)
        self.piece, self.pause_s, self.stop_at = piece, pause_s, stop_at
        self.written_at: list[tuple[int, float]] = []
        self.done = threading.Event()
        self.hold_at = hold_at
        self.release = threading.Event()
        self.holding = threading.Event()

    def run(self) -> None:
        data = self.src.read_bytes()
        end = len(data) if self.stop_at is None else min(self.stop_at, len(data))
        with open(self.dst, "wb") as fh:
            pos = 0
            while pos < end:
                n = min(self.piece, end - pos)
                if self.hold_at is not None and pos < self.hold_at <= pos + n:
                    n = self.hold_at - pos
                if self.hold_at is not None and pos == self.hold_at:
                    self.holding.set()
                    self.release.wait()
                fh.write(data[pos : pos + n])
                fh.flush()
                os.fsync(fh.fileno())
                pos += n
                self.written_at.append((pos, time.time()))
                time.sleep(self.pause_s)
        self.done.set()

    def alive(self) -> bool:
        """Whether the writer still writes (for ``writer_alive``)."""
        return not self.done.is_set()


def into_chunk_after_marker(src: Path, k: int) -> int:
    """A byte offset inside the chunk that follows the one holding sweep ``k``'s marker."""
    from hcviz.recording.follow import RecordingFollower

    f = RecordingFollower(src)
    f.poll()
    marker = next(c.id for c in f.channels.values() if c.topic == "/hcviz/sweep")
    offsets = sorted(c.chunk_start_offset for c in f.chunks)
    holding = sorted(c.chunk_start_offset for c in f.chunks if marker in c.message_index_offsets)
    return offsets[offsets.index(holding[k]) + 1] + 50


def finished_replica(folder: Path) -> tuple[Path, dict]:
    """A finished 3-sweep replica recording (160×120, medium pattern) in ``folder`` and the regions
    `hcviz process` gives on it (the GeoJSON, which has features)."""
    import json

    from hcviz.cli import main
    from hcviz_testkit.replica import simulate_small_replica

    rec = Path(folder) / "replica.mcap"
    simulate_small_replica(rec, sweeps=3, width=160, height=120, workers=1)
    out = rec.parent / "out"
    assert main(["process", str(rec), "--out", str(out)]) == 0
    regions = json.loads((out / "regions.geojson").read_text())
    assert regions["features"], "the small replica recording makes regions"
    return rec, regions
