"""Benchmark: Algorithm 1 on a replica-month-sized batch and 10x / 100x that; slider moves.

Run: .venv/bin/python bench/bench_reasoning.py [--repeats N] [--moves N] [--scales 1 10 100]
[--only tau_e tau_p eps table]
The 1x batch is hcviz_testkit.reasoning_month.synthetic_month(): 720 sweeps of a paper-like office
(15 tables + a safebox, 17 chairs, 10 waypoints). 10x and 100x are that office tiled side by
side (a bigger building over the same month, same density).

Baseline: a full recompute (``run_reasoning`` on the whole batch; DESIGN §6: <= 30 ms at 1x).
Measured: what the app's recompute costs for one slider move — ``Analyser.analyse`` over the
batch in memory (no store, no density grid) after moving τe, τp, DBSCAN ε or the table rules'
min area by the app's slider step, walking up and back so that no move repeats the one before;
the stages the slider does not feed are cached, the ones it feeds recompute incrementally
(``hcviz.reasoning.incremental``). ``--check`` also compares each move's result with a full
recompute (slow at 100x). Issue 26 targets: <= 5 / 15 / 50 ms at 1x / 10x / 100x.
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np
from targetrow import load_average, target_row  # noqa: E402

from hcviz.analysis.analyser import Analyser  # noqa: E402
from hcviz.params import Params  # noqa: E402
from hcviz.reasoning import run_reasoning  # noqa: E402
from hcviz_testkit.reasoning_month import synthetic_month, tile_batch  # noqa: E402

TARGETS_MS = {1: 5.0, 10: 15.0, 100: 50.0}
SLIDERS = (  # (label, section, name, default, app slider step)
    ("τe", "reasoning", "tau_e", 0.1, 0.01),
    ("τp", "reasoning", "tau_p", 1.0, 0.05),
    ("ε", "reasoning", "dbscan_eps", 0.6, 0.05),
    ("table rule (min area)", "table_rules", "min_area", 0.3, 0.05),
)
WALK = (1, 2, 3, 2, 1, 0, -1, -2, -1, 0)
ONLY = {"tau_e": "tau_e", "tau_p": "tau_p", "eps": "dbscan_eps", "table": "min_area"}  # --only name -> field


def median_ms(fn, repeats: int) -> tuple[float, float]:
    """Median wall and CPU (process) milliseconds; CPU time is the steadier figure on a busy machine."""
    fn()  # warm-up
    wall, cpu = [], []
    for _ in range(repeats):
        t, c = time.perf_counter(), time.process_time()
        fn()
        wall.append(time.perf_counter() - t)
        cpu.append(time.process_time() - c)
    return float(np.median(wall) * 1e3), float(np.median(cpu) * 1e3)


class BatchStore:
    """A batch as the analyser's store, in memory (every sweep done, no coverage, no 3D numbers)."""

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


def moved(params: Params, section: str, name: str, value: float) -> Params:
    return dataclasses.replace(
        params, **{section: dataclasses.replace(getattr(params, section), **{name: round(value, 6)})}
    )


def slider_moves(
    batch, params: Params, section: str, name: str, default: float, step: float, n: int, check: bool
) -> tuple[list[float], list[float], int]:
    """Wall and CPU ms of ``n`` moves of one slider (the analyser warmed up on ``params``), and
    how many moves' results differed from a full recompute (``check``)."""
    analyser = Analyser(BatchStore(batch))
    ids = np.unique(batch.sweep_id).tolist()
    analyser.analyse(params, ids)
    seq = [moved(params, section, name, default + step * WALK[k % len(WALK)]) for k in range(n)]
    wall, cpu, bad = [], [], 0
    for p in seq:
        t, c = time.perf_counter(), time.process_time()
        a = analyser.analyse(p, ids)
        wall.append((time.perf_counter() - t) * 1e3)
        cpu.append((time.process_time() - c) * 1e3)
        if check:
            full = Analyser(BatchStore(batch), incremental=False).analyse(p, ids)
            same = a.summary == full.summary and [r.polygon.wkb for r in a.reasoning.regions] == [
                r.polygon.wkb for r in full.reasoning.regions
            ]
            bad += not same
    return wall, cpu, bad


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=11, help="full recomputes timed at 1x (fewer at 10x/100x)")
    ap.add_argument("--moves", type=int, default=20, help="moves timed per slider and scale")
    ap.add_argument("--scales", type=int, nargs="+", default=[1, 10, 100])
    ap.add_argument("--check", action="store_true", help="compare each move with a full recompute")
    ap.add_argument(
        "--only",
        nargs="+",
        choices=sorted(ONLY),
        default=sorted(ONLY),
        help="time only these sliders' moves (the full-recompute baseline is always measured)",
    )
    args = ap.parse_args()
    params = Params()
    base = synthetic_month()
    print(
        f"{'size':>5} {'observations':>12} {'candidates':>10} {'accepted':>9} {'chairs':>7} "
        f"{'tables':>6} {'clusters':>8} {'regions':>7} {'full wall ms':>12} {'full cpu ms':>11}"
    )
    full: dict[int, tuple[float, float]] = {}
    batches = {}
    for scale in args.scales:
        b = base if scale == 1 else tile_batch(base, scale)
        batches[scale] = b
        r = run_reasoning(b, params)
        c = r.counts
        reps = args.repeats if scale == 1 else max(3, args.repeats // (3 if scale <= 10 else 4))
        full[scale] = median_ms(lambda b=b: run_reasoning(b, params), reps)
        print(
            f"{scale:>4}x {len(b):>12} {c['tabletop_candidates']:>10} {c['tabletop_observations']:>9} "
            f"{c['chair_detections_raw']:>7} {c['tabletops']:>6} {c['chair_clusters']:>8} {c['regions']:>7} "
            f"{full[scale][0]:>12.1f} {full[scale][1]:>11.1f}",
            flush=True,
        )
    print(
        f"\nslider moves ({args.moves} per slider, walking ±1..3 app steps): "
        "median / p90 / max wall ms, median CPU ms"
    )
    rows = []
    for scale in args.scales:
        b = batches[scale]
        for label, section, name, default, step in SLIDERS:
            if name not in {ONLY[o] for o in args.only}:
                continue
            wall, cpu, bad = slider_moves(b, params, section, name, default, step, args.moves, args.check)
            med = float(np.median(wall))
            print(
                f"{scale:>4}x {label:<22} {med:8.1f} {np.percentile(wall, 90):8.1f} {max(wall):8.1f} "
                f"{np.median(cpu):8.1f}" + (f"   {bad} differed from a full recompute" if args.check else ""),
                flush=True,
            )
            rows.append((scale, label, med))
    print()
    for scale, label, med in rows:
        target_row(
            f"reasoning recompute, {label} move, {scale}x a month",
            med,
            TARGETS_MS.get(scale, 50.0),
            "ms",
            baseline=full[scale][0],
            baseline_name="full recompute",
        )
    print(f"load average {load_average()}")


if __name__ == "__main__":
    main()
