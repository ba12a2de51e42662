"""Benchmark of live perception on a recording that grows on disk (prints its figures; not a test).

A writer thread writes a finished recording into a new file sweep by sweep at a given rate (each
sweep's bytes spread over its period, its marker chunk at the end of it, as the robot and the
simulator write it); :func:`hcviz.workflows.follow.follow_recording` follows the file with a fresh memory
store. The lag of a sweep is the wall time from its marker reaching the disk to its perception
being committed to the store; "behind" is the queue that builds when perception is slower than
the robot.

    .venv/bin/python bench/bench_live.py [--recording REC.mcap] [--period 60,6] [--sweeps 4]

Without ``--recording``: a replica recording of the demo's kind (``complete`` pattern, 640×480) of
``--sweeps`` sweeps is simulated into a temporary folder first. ``--period``: seconds between
sweeps, one run per value (60: the KTH robot's one sweep a minute; 6: ten times that).
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import tempfile
import threading
import time
from pathlib import Path

from hcviz.params import Params
from hcviz.recording.follow import RecordingFollower
from hcviz.workflows.follow import follow_recording


def sweep_ends(rec: Path) -> list[int]:
    """For each sweep, the byte offset just past the chunk that holds its marker."""
    f = RecordingFollower(rec)
    f.poll()
    marker = next(c.id for c in f.channels.values() if c.topic == "/hcviz/sweep")
    offsets = sorted(c.chunk_start_offset for c in f.chunks)
    ends = []
    for c in sorted(f.chunks, key=lambda c: c.chunk_start_offset):
        if marker in c.message_index_offsets:
            i = offsets.index(c.chunk_start_offset)
            ends.append(offsets[i + 1] if i + 1 < len(offsets) else rec.stat().st_size)
    return ends


class RatedWriter(threading.Thread):
    """Writes ``src`` into ``dst`` one sweep per ``period_s``; ``marker_at[k]``: when sweep k's
    marker was on disk (time.time())."""

    def __init__(self, src: Path, dst: Path, period_s: float, n: int) -> None:
        super().__init__(daemon=True)
        self.src, self.dst, self.period_s = src, dst, period_s
        self.ends = sweep_ends(src)[:n]
        self.marker_at: list[float] = []

    def run(self) -> None:
        data = self.src.read_bytes()
        t0 = time.time()
        with open(self.dst, "wb") as fh:
            pos = 0
            for k, end in enumerate(self.ends):
                pieces = 20
                step = max(1, (end - pos) // pieces)
                for j in range(pieces):
                    stop = end if j == pieces - 1 else min(end, pos + step)
                    fh.write(data[pos:stop])
                    fh.flush()
                    pos = stop
                    time.sleep(max(0.0, t0 + self.period_s * (k + (j + 1) / pieces) - time.time()))
                os.fsync(fh.fileno())
                self.marker_at.append(time.time())
            fh.write(data[pos:])  # the rest: the summary and footer (the writer closes the file)
            fh.flush()


def run(src: Path, period_s: float, n: int, tmp: Path) -> dict[str, float]:
    dst = tmp / f"live-{period_s:g}.mcap"
    for p in tmp.glob(f"live-{period_s:g}.*"):
        p.unlink()
    writer = RatedWriter(src, dst, period_s, n)
    stored_at: dict[int, float] = {}
    behind: list[float] = []
    order: list[int] = []

    def on_sweep(record, _done, _seen) -> None:
        stored_at[int(record.sweep_id)] = time.time()
        order.append(int(record.sweep_id))

    writer.start()
    t = time.perf_counter()
    follow_recording(
        dst,
        Params(),
        writer_alive=writer.is_alive,
        on_sweep=on_sweep,
        on_status=lambda s: behind.append(s.behind_s),
        poll_s=0.25,
    )
    wall = time.perf_counter() - t
    writer.join()
    lags = [stored_at[sid] - writer.marker_at[k] for k, sid in enumerate(order[: len(writer.marker_at)])]
    return {
        "period_s": period_s,
        "sweeps": len(order),
        "lag_median_s": statistics.median(lags),
        "lag_max_s": max(lags),
        "lag_first_s": lags[0],
        "behind_max_s": max(behind) if behind else 0.0,
        "wall_s": wall,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--recording", type=Path, default=None)
    ap.add_argument("--period", default="60,6", help="seconds between sweeps, comma-separated")
    ap.add_argument("--sweeps", type=int, default=4)
    ap.add_argument("--width", type=int, default=640)
    ap.add_argument("--height", type=int, default=480)
    ap.add_argument("--pattern", default="complete")
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="hcviz-bench-live-"))
    try:
        src = args.recording
        if src is None:
            from hcviz.sim.simulate import simulate

            src = tmp / "replica.mcap"
            t = time.perf_counter()
            simulate(
                "replica",
                1,
                src,
                pattern=args.pattern,
                width=args.width,
                height=args.height,
                max_sweeps=args.sweeps,
                progress=False,
            )
            print(
                f"simulated {args.sweeps} sweeps ({args.pattern}, {args.width}x{args.height}) "
                f"in {time.perf_counter() - t:.1f} s"
            )
        print(f"machine: {os.cpu_count()} CPUs; recording {src} ({src.stat().st_size / 1e6:.1f} MB)")
        for period in (float(p) for p in args.period.split(",")):
            r = run(src, period, args.sweeps, tmp)
            print(
                f"one sweep every {period:g} s: {r['sweeps']} sweeps, lag from marker on disk to "
                f"perception stored: first {r['lag_first_s']:.1f} s, "
                f"median {r['lag_median_s']:.1f} s, max {r['lag_max_s']:.1f} s; "
                f"behind at most {r['behind_max_s']:.1f} s"
            )
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
