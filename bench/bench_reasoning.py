"""Benchmark: Algorithm 1 (run_reasoning) on a replica-month-sized batch, and 10x / 100x that.

Run: .venv/bin/python bench/bench_reasoning.py [--repeats N]
The 1x batch is hcviz.reasoning.synthetic.synthetic_month(): 720 sweeps of a paper-like office
(15 tables + a safebox, 17 chairs, 10 waypoints). 10x and 100x are that office tiled side by
side (a bigger building over the same month, same density). Target: <= 30 ms at 1x.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from hcviz.params import Params
from hcviz.reasoning import run_reasoning
from hcviz.reasoning.synthetic import synthetic_month, tile_batch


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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=21)
    args = ap.parse_args()
    params = Params()
    base = synthetic_month()
    print(f"{'size':>5} {'observations':>12} {'candidates':>10} {'accepted':>9} {'chairs':>7} "
          f"{'tables':>6} {'clusters':>8} {'regions':>7} {'wall ms':>8} {'cpu ms':>7}")
    for scale in (1, 10, 100):
        b = base if scale == 1 else tile_batch(base, scale)
        r = run_reasoning(b, params)
        c = r.counts
        reps = args.repeats if scale < 100 else max(3, args.repeats // 5)
        wall, cpu = median_ms(lambda b=b: run_reasoning(b, params), reps)
        print(f"{scale:>4}x {len(b):>12} {c['tabletop_candidates']:>10} {c['tabletop_observations']:>9} "
              f"{c['chair_detections_raw']:>7} {c['tabletops']:>6} {c['chair_clusters']:>8} {c['regions']:>7} {wall:>8.1f} {cpu:>7.1f}")
    print(f"target: <= 30 ms at 1x (DESIGN.md section 6); load average {os.getloadavg()[0]:.1f} "
          f"on {os.cpu_count()} cores")


if __name__ == "__main__":
    main()
