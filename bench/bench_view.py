"""Benchmark of the app's view settings (prints its figures; not a test).

On one replica sweep of the robot's ``complete`` pattern (51 frames, 640×480 by default), simulated
into a temporary folder: the ceiling measured in the sweep's display cloud
(``hcviz.app.view.ceiling_height``), and a clip-height change in the app (the slider's state call,
which re-uploads the current sweep's cloud and the all-sweeps cloud into the scene; no re-read, no
recompute), timed server-side up to the flush to the websocket.

    .venv/bin/python bench/bench_view.py [--width 640 --height 480] [--repeats 20]
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import viser

from hcviz.app.server import build_app
from hcviz.app.sources import RecordingSource
from hcviz.app.view import ceiling_height
from hcviz.workflows.sweeps import fused_cloud
from hcviz_testkit.replica import simulate_small_replica


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--width", type=int, default=640)
    ap.add_argument("--height", type=int, default=480)
    ap.add_argument("--repeats", type=int, default=20)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        rec = simulate_small_replica(
            Path(tmp) / "office.mcap", sweeps=1, width=args.width, height=args.height, pattern="complete"
        )
        server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
        app = build_app(RecordingSource(rec), server, process=False)
        try:
            deadline = time.monotonic() + 120
            while app.state.current_sweep not in app.layers.sweeps.nodes:
                assert time.monotonic() < deadline, "the sweep's cloud never arrived"
                time.sleep(0.05)
            sid = app.state.current_sweep
            sweep = app.state.source.read_sweep(sid)
            pts, _ = fused_cloud(sweep, app.layers.sweeps.stride(sweep))
            t = []
            for _ in range(args.repeats):
                t0 = time.perf_counter()
                ceiling = ceiling_height(pts)
                t.append((time.perf_counter() - t0) * 1000)
            print(f"cloud: {len(pts)} points of {len(sweep.frames)} frames {args.width}x{args.height}")
            print(
                f"ceiling_height: {ceiling:.2f} m, median {statistics.median(t):.1f} ms, max {max(t):.1f} ms"
            )
            clip = []
            for i in range(args.repeats):
                t0 = time.perf_counter()
                app.state.set_clip_height(1.0 if i % 2 == 0 else 2.0)  # callbacks upload synchronously
                clip.append((time.perf_counter() - t0) * 1000)
            print(
                f"clip change → clouds re-uploaded: median {statistics.median(clip):.1f} ms, max {max(clip):.1f} ms"
            )
        finally:
            app.stop()


if __name__ == "__main__":
    main()
