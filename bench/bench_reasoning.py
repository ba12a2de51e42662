"""Benchmark: Algorithm 1 (run_reasoning) on a replica-month-sized batch, and 10x / 100x that.

Run: .venv/bin/python bench/bench_reasoning.py [--repeats N]
The 1x batch is hcviz.reasoning.synthetic.synthetic_month(): 720 sweeps of a paper-like office
(15 tables + a safebox, 17 chairs, 10 waypoints). 10x and 100x are that office tiled side by
side (a bigger building over the same month, same density). Target: <= 30 ms at 1x.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from hcviz.params import Params
from hcviz.reasoning import run_reasoning
from hcviz.reasoning.synthetic import synthetic_month, tile_batch


def median_ms(fn, repeats: int) -> float:
    fn()  # warm-up
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return float(np.median(times) * 1e3)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=21)
    args = ap.parse_args()
    params = Params()
    base = synthetic_month()
    print(f"{'size':>5} {'observations':>12} {'candidates':>10} {'accepted':>9} {'chairs':>7} "
          f"{'tables':>6} {'clusters':>8} {'regions':>7} {'median ms':>10}")
    for scale in (1, 10, 100):
        b = base if scale == 1 else tile_batch(base, scale)
        r = run_reasoning(b, params)
        c = r.counts
        reps = args.repeats if scale < 100 else max(3, args.repeats // 5)
        ms = median_ms(lambda b=b: run_reasoning(b, params), reps)
        print(f"{scale:>4}x {len(b):>12} {c['tabletop_candidates']:>10} {c['tabletop_observations']:>9} "
              f"{c['chair_detections_raw']:>7} {c['tabletops']:>6} {c['chair_clusters']:>8} {c['regions']:>7} {ms:>10.1f}")
    print("target: <= 30 ms at 1x (DESIGN.md section 6)")


if __name__ == "__main__":
    main()
