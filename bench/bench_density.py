"""Benchmark: people-density map from 100 k person detections on a 40 m x 30 m floor at 0.1 m.

Run: .venv/bin/python bench/bench_density.py [--n 100000] [--naive-subset 1000]
Fast (histogram + separable Gaussian filter) against the naive per-detection sum, in the same run.
The naive sum is timed on a subset and extrapolated linearly; the max abs difference is measured
between the two methods on that subset. Target: fast <= 100 ms.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from hcviz.analysis import Grid, density_map, density_map_naive, find_peaks
from hcviz.params import DensityParams


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=100_000)
    ap.add_argument("--naive-subset", type=int, default=1000)
    ap.add_argument("--repeats", type=int, default=11)
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    params = DensityParams()
    grid = Grid.from_bounds(0.0, 0.0, 40.0, 30.0, params.resolution)
    centres = rng.uniform([1, 1], [39, 29], (60, 2))
    pts = centres[rng.integers(0, len(centres), args.n)] + rng.normal(0, 0.5, (args.n, 2))
    observed = np.ones(grid.shape, bool)
    observed[:40, :60] = False

    density_map(pts, grid, observed, params)
    times, cpu = [], []
    for _ in range(args.repeats):
        t, c = time.perf_counter(), time.process_time()
        dm = density_map(pts, grid, observed, params)
        times.append(time.perf_counter() - t)
        cpu.append(time.process_time() - c)
    fast_ms = float(np.median(times) * 1e3)
    fast_cpu = float(np.median(cpu) * 1e3)
    t = time.perf_counter()
    peaks = find_peaks(dm, params)
    peaks_ms = (time.perf_counter() - t) * 1e3

    sub = pts[: args.naive_subset]
    t = time.perf_counter()
    naive = density_map_naive(sub, grid, params)
    naive_s = time.perf_counter() - t
    fast_sub = density_map(sub, grid, None, params).values
    diff = float(np.abs(fast_sub - naive).max())
    print(
        f"grid {grid.shape[1]}x{grid.shape[0]} cells at {grid.resolution} m, {args.n} detections, sigma2 {params.sigma2}"
    )
    print(
        f"fast density map: {fast_ms:.1f} ms wall, {fast_cpu:.1f} ms cpu (median of {args.repeats}); find_peaks {peaks_ms:.1f} ms, {len(peaks)} peaks"
    )
    print(
        f"naive per-detection sum: {naive_s * 1e3:.0f} ms for {len(sub)} -> {naive_s * args.n / len(sub):.1f} s "
        f"extrapolated to {args.n} ({naive_s * args.n / len(sub) * 1e3 / fast_ms:.0f}x slower)"
    )
    print(
        f"max abs difference on the subset: {diff:.3g} per m2 (naive max {naive.max():.3g}, "
        f"relative {diff / naive.max():.2e})"
    )
    print(
        f"target: fast <= 100 ms (DESIGN.md section 6); load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores"
    )


if __name__ == "__main__":
    main()
