"""Benchmark: Algorithm 1 (run_reasoning) on a replica-month-sized batch, and 10x / 100x that.

Run: .venv/bin/python bench/bench_reasoning.py [--repeats N]
The 1x batch is hcviz_testkit.reasoning_month.synthetic_month(): 720 sweeps of a paper-like office
(15 tables + a safebox, 17 chairs, 10 waypoints). 10x and 100x are that office tiled side by
side (a bigger building over the same month, same density). Target: <= 30 ms at 1x.
"τp slider ms": what the app's recompute costs for a τp move, ``hcviz.analysis.analyser.Analyser``
over the batch in memory (the stages τp does not read are cached; no store, no density grid).
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import time

import numpy as np

from hcviz.analysis.analyser import Analyser
from hcviz.params import Params
from hcviz.reasoning import run_reasoning
from hcviz_testkit.reasoning_month import synthetic_month, tile_batch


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


def slider_ms(batch, params: Params, repeats: int) -> tuple[float, float]:
    """The app's τp slider: ``Analyser.analyse`` with τp toggled, every other stage cached."""
    analyser = Analyser(BatchStore(batch))
    ids = np.unique(batch.sweep_id).tolist()
    a = dataclasses.replace(params, reasoning=dataclasses.replace(params.reasoning, tau_p=0.5))
    state = {"i": 0}

    def step() -> None:
        state["i"] += 1
        analyser.analyse(a if state["i"] % 2 else params, ids)

    return median_ms(step, repeats)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=21)
    args = ap.parse_args()
    params = Params()
    base = synthetic_month()
    print(
        f"{'size':>5} {'observations':>12} {'candidates':>10} {'accepted':>9} {'chairs':>7} "
        f"{'tables':>6} {'clusters':>8} {'regions':>7} {'wall ms':>8} {'cpu ms':>7} {'τp slider ms':>12}"
    )
    for scale in (1, 10, 100):
        b = base if scale == 1 else tile_batch(base, scale)
        r = run_reasoning(b, params)
        c = r.counts
        reps = args.repeats if scale < 100 else max(3, args.repeats // 5)
        wall, cpu = median_ms(lambda b=b: run_reasoning(b, params), reps)
        slider, _ = slider_ms(b, params, reps)
        print(
            f"{scale:>4}x {len(b):>12} {c['tabletop_candidates']:>10} {c['tabletop_observations']:>9} "
            f"{c['chair_detections_raw']:>7} {c['tabletops']:>6} {c['chair_clusters']:>8} {c['regions']:>7} "
            f"{wall:>8.1f} {cpu:>7.1f} {slider:>12.1f}"
        )
    print(
        f"target: <= 30 ms at 1x (DESIGN.md section 6); load average {os.getloadavg()[0]:.1f} "
        f"on {os.cpu_count()} cores"
    )


if __name__ == "__main__":
    main()
