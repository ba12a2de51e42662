"""Benchmark the live stream: ``hcviz serve-recording`` (foxglove-sdk) → ``record_stream`` (the
client writing the MCAP as it arrives), messages/s and MB/s sustained at several ``--rate``s, and
whether every message arrived (foxglove-sdk drops the oldest data messages of a client whose
backlog, 1024 messages, is full).

The recording: synthetic 640x480 sweeps written as the simulator writes them (JPEG colour, raw
16UC1 depth in mm: ~0.7 MB a frame), frames 0.5 s apart, 60 s between sweeps (shortened to
``--max-gap``). Server and client run in one process (two threads, the SDK's own runtime).

    .venv/bin/python bench/bench_stream.py [--sweeps 3] [--frames 17] [--rates 1,10,100,1000]
"""

from __future__ import annotations

import argparse
import tempfile
import threading
import time
from pathlib import Path

from hcviz.live.client import StreamStatus, record_stream
from hcviz.live.server import RecordingServer
from hcviz.recording.reader import RecordingReader
from hcviz_testkit.recordings import SyntheticSpec, write_synthetic_recording


def run(rec: Path, out: Path, rate: float, max_gap: float) -> dict[str, float]:
    first: list[float] = []

    def status(st: StreamStatus) -> None:
        if st.messages and not first:
            first.append(time.perf_counter())

    with RecordingServer(rec, port=0, rate=rate, max_gap_s=max_gap) as server:
        t0 = time.perf_counter()
        final = record_stream(server.url, out, threading.Event(), status)
        t1 = time.perf_counter()
        sent = server.counters
    st_index = RecordingReader(final).sweep_index()
    wall = t1 - (first[0] if first else t0)
    return {
        "rate": rate,
        "seconds": wall,
        "sent": sent.messages,
        "mb": sent.bytes / 1e6,
        "sweeps": len(st_index),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sweeps", type=int, default=3)
    ap.add_argument("--frames", type=int, default=17)
    ap.add_argument("--rates", default="1,10,100,1000")
    ap.add_argument("--max-gap", type=float, default=0.5, help="recording seconds between sweeps at most")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        rec = Path(tmp) / "bench.mcap"
        write_synthetic_recording(
            rec,
            SyntheticSpec(n_sweeps=args.sweeps, frames_per_sweep=args.frames, width=640, height=480),
            depth_encoding="raw16",
        )
        want = RecordingReader(rec)
        n_sweeps = len(want.sweep_index())
        print(
            f"recording: {args.sweeps} sweeps x {args.frames} frames 640x480 (JPEG + raw16 depth), "
            f"{rec.stat().st_size / 1e6:.1f} MB on disk"
        )
        print(f"{'rate':>6} {'wall s':>7} {'msgs':>6} {'msgs/s':>8} {'MB':>7} {'MB/s':>7}  recorded")
        for r in (float(x) for x in args.rates.split(",")):
            out = Path(tmp) / f"out-{r:g}.mcap"
            res = run(rec, out, r, args.max_gap)
            got = RecordingReader(out)
            frames = sum(len(s.frames) for s in got.sweeps())
            complete = res["sweeps"] == n_sweeps and frames == args.sweeps * args.frames
            print(
                f"{r:>6g} {res['seconds']:>7.2f} {res['sent']:>6.0f} {res['sent'] / res['seconds']:>8.0f} "
                f"{res['mb']:>7.1f} {res['mb'] / res['seconds']:>7.1f}  "
                f"{res['sweeps']}/{n_sweeps} sweeps, {frames}/{args.sweeps * args.frames} frames"
                f"{'' if complete else '  (MESSAGES LOST)'}"
            )
            out.unlink()


if __name__ == "__main__":
    main()
