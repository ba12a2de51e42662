"""How cost grows with work (issue 26): each stage at a few sizes, with its fitted log-log slope.

Run: .venv/bin/python bench/scaling.py [--quick] [--repeats N]
Series (one table at the end; the slope is d log(time) / d log(size): 1 = linear):

* perception vs frames per sweep — the whole ``SweepPerception`` (fast path, shipped detector or an
  untrained one of the same size) on the first 6 / 12 / 25 / 51 frames of one rendered replica
  sweep (640x480, complete pattern);
* reasoning vs months of observations — a full recompute (``run_reasoning``) of the synthetic
  month (tests/support/reasoning_month.py) tiled 1 / 3 / 10 / 30 / 100 times, and one τe and one
  ε slider move through the incremental ``Analyser`` on the same batches;
* density vs person detections — ``density_map`` of 1 k … 1 M detections on a 40 x 30 m floor;
* memory query vs store size — the (chairs, 6 x 6 m box, 3 days) query of bench_memory.py, median
  of 40, on SQLite stores of 10 k … 300 k observations.

Default run: ~3-5 minutes on 2 idle cores (--quick: smaller sizes, ~1 minute).
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
from targetrow import load_average


def timed(fn, repeats: int) -> float:
    """Median seconds of ``repeats`` calls after one warm-up."""
    fn()
    out = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t)
    return float(statistics.median(out))


def slope(sizes: list[float], seconds: list[float]) -> float:
    """Least-squares slope of log(seconds) against log(size)."""
    return float(np.polyfit(np.log(sizes), np.log(np.maximum(seconds, 1e-9)), 1)[0])


def perception_series(frames: list[int], repeats: int) -> list[tuple[int, float]]:
    import torch
    from bench_perception import build_sweep

    from hcviz.params import PerceptionParams
    from hcviz.perception.detector.infer import CenterNetDetector, DetectorError, load_default_detector
    from hcviz.perception.detector.model import CenterNetSmall
    from hcviz.perception.sweep import SweepPerception

    torch.set_num_threads(2)
    params = PerceptionParams()
    _, _, sweep = build_sweep("replica", 2, 3)
    try:
        det = load_default_detector(batch_size=params.detector_batch)
    except DetectorError:
        det = CenterNetDetector(CenterNetSmall(), batch_size=params.detector_batch)
    perc = SweepPerception(params, det)
    out = []
    for n in frames:
        sub = dataclasses.replace(sweep, frames=sweep.frames[:n])
        out.append((n, timed(lambda sub=sub: perc.process(sub), repeats)))
        print(f"  perception, {n} frames: {out[-1][1]:.3f} s", flush=True)
    return out


class _BatchStore:
    def __init__(self, batch) -> None:
        self.batch = batch

    def done_sweep_ids(self, params_hash: str) -> set[int]:
        return set(np.unique(self.batch.sweep_id).tolist())

    def query(self, kind=None, *, sweep_ids):
        return self.batch.select(np.isin(self.batch.sweep_id, np.asarray(list(sweep_ids))))

    def coverage(self, sweep_ids=None):
        return np.zeros((0, 2), np.int32), 0.1

    def meta(self, ids):
        return [{} for _ in range(len(ids))]


def reasoning_series(months: list[int], repeats: int) -> dict[str, list[tuple[int, float]]]:
    from hcviz.analysis.analyser import Analyser
    from hcviz.params import Params
    from hcviz.reasoning import run_reasoning
    from hcviz_testkit.reasoning_month import synthetic_month, tile_batch

    params = Params()
    base = synthetic_month()
    out: dict[str, list[tuple[int, float]]] = {"full": [], "tau_e": [], "eps": []}
    for m in months:
        b = base if m == 1 else tile_batch(base, m)
        reps = repeats if m <= 10 else 1
        out["full"].append((m, timed(lambda b=b: run_reasoning(b, params), reps)))
        ids = np.unique(b.sweep_id).tolist()
        for key, section, name, values in (
            ("tau_e", "reasoning", "tau_e", (0.11, 0.12, 0.13, 0.12, 0.11, 0.1)),
            ("eps", "reasoning", "dbscan_eps", (0.65, 0.7, 0.65, 0.6, 0.55, 0.6)),
        ):
            a = Analyser(_BatchStore(b))
            a.analyse(params, ids)
            seq = [
                dataclasses.replace(params, **{section: dataclasses.replace(params.reasoning, **{name: v})})
                for v in values
            ]
            ts = []
            for p in seq:
                t = time.perf_counter()
                a.analyse(p, ids)
                ts.append(time.perf_counter() - t)
            out[key].append((m, float(statistics.median(ts))))
        print(
            f"  reasoning, {m} month(s) ({len(b)} observations): full {out['full'][-1][1] * 1e3:.1f} ms, "
            f"τe move {out['tau_e'][-1][1] * 1e3:.1f} ms, ε move {out['eps'][-1][1] * 1e3:.1f} ms",
            flush=True,
        )
    return out


def density_series(sizes: list[int], repeats: int) -> list[tuple[int, float]]:
    from hcviz.analysis import Grid, density_map
    from hcviz.params import DensityParams

    params = DensityParams()
    grid = Grid.from_bounds(0.0, 0.0, 40.0, 30.0, params.resolution)
    rng = np.random.default_rng(0)
    centres = rng.uniform([1, 1], [39, 29], (60, 2))
    observed = np.ones(grid.shape, bool)
    observed[:40, :60] = False
    out = []
    for n in sizes:
        pts = centres[rng.integers(0, len(centres), n)] + rng.normal(0, 0.5, (n, 2))
        out.append((n, timed(lambda pts=pts: density_map(pts, grid, observed, params), repeats)))
        print(f"  density, {n} detections: {out[-1][1] * 1e3:.1f} ms", flush=True)
    return out


def memory_series(sizes: list[int], n_queries: int) -> list[tuple[int, float]]:
    from bench_memory import _queries

    from hcviz.memory import SQLiteStore
    from hcviz_testkit.memory_data import synthetic_sweep

    per_sweep = 80
    qs = _queries(n_queries)
    out = []
    with tempfile.TemporaryDirectory() as d:
        for n in sizes:
            p = Path(d) / f"s{n}.hcdb"
            n_sweeps = max(1, n // per_sweep)
            with SQLiteStore(p) as s:
                for i in range(n_sweeps):
                    s.write_sweep(*synthetic_sweep(i, per_sweep, n_sweeps=n_sweeps, days=30.0, seed=1))
            store = SQLiteStore(p, readonly=True)
            try:
                store.query("chair", bbox=qs[0][0], t0=qs[0][1], t1=qs[0][2])  # warm the page cache
                ts = []
                for box, t0, t1 in qs:
                    t = time.perf_counter()
                    store.query("chair", bbox=box, t0=t0, t1=t1)
                    ts.append(time.perf_counter() - t)
            finally:
                store.close()
            out.append((n_sweeps * per_sweep, float(statistics.median(ts))))
            print(f"  memory query, {out[-1][0]} observations: {out[-1][1] * 1e3:.2f} ms", flush=True)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="smaller sizes (about a minute)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--skip-perception", action="store_true")
    args = ap.parse_args()
    print(f"load average at the start: {load_average()}", flush=True)
    q = args.quick
    rows: list[tuple[str, str, list[tuple[int, float]]]] = []
    if not args.skip_perception:
        rows.append(
            ("perception (one sweep)", "frames", perception_series([6, 12, 25] if q else [6, 12, 25, 51], 1))
        )
    r = reasoning_series([1, 3, 10] if q else [1, 3, 10, 30, 100], args.repeats)
    rows.append(("reasoning, full recompute", "months", r["full"]))
    rows.append(("reasoning, τe move (incremental)", "months", r["tau_e"]))
    rows.append(("reasoning, ε move (incremental)", "months", r["eps"]))
    dens = [1_000, 10_000, 100_000] if q else [1_000, 10_000, 100_000, 1_000_000]
    rows.append(("density map", "detections", density_series(dens, args.repeats + 2)))
    mem = [10_000, 30_000] if q else [10_000, 30_000, 100_000, 300_000]
    rows.append(("memory query (SQLite)", "observations", memory_series(mem, 40)))
    print()
    print("| series | size | time at each size | log-log slope |")
    print("|---|---|---|---|")
    for name, unit, pts in rows:
        sizes = [float(s) for s, _ in pts]
        secs = [t for _, t in pts]
        cells = ", ".join(f"{s:,} {unit}: {_fmt(t)}" for s, t in pts)
        print(f"| {name} | {unit} | {cells} | {slope(sizes, secs):.2f} |")
    print(f"\nload average at the end: {load_average()}")


def _fmt(seconds: float) -> str:
    return f"{seconds:.2f} s" if seconds >= 1 else f"{seconds * 1e3:.1f} ms"


if __name__ == "__main__":
    main()
