"""Benchmark: people-density map from 100 k person detections on a 40 m x 30 m floor at 0.1 m.

Run: .venv/bin/python bench/bench_density.py [--n 100000] [--naive-subset 1000]
Fast (bilinear splat + one FFT convolution, ``blur="fft"``) against the previous path (splat +
separable ``ndimage.gaussian_filter``, ``blur="filter"``) and the naive per-detection sum, in the
same run. The naive sum is timed on a subset and extrapolated linearly; the max abs differences
are measured on that subset (fast vs naive) and on the whole set (fast vs the previous path).
Targets: <= 100 ms (DESIGN §6), <= 20 ms (issue 26's row, printed through bench/targetrow.py).
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from targetrow import load_average, target_row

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

    def timed(blur: str) -> tuple[float, float]:
        density_map(pts, grid, observed, params, blur=blur)
        times, cpu = [], []
        for _ in range(args.repeats):
            t, c = time.perf_counter(), time.process_time()
            density_map(pts, grid, observed, params, blur=blur)
            times.append(time.perf_counter() - t)
            cpu.append(time.process_time() - c)
        return float(np.median(times) * 1e3), float(np.median(cpu) * 1e3)

    prev_ms, prev_cpu = timed("filter")
    fast_ms, fast_cpu = timed("fft")
    prev_ms2, prev_cpu2 = timed("filter")  # again, so that a change of load hits both
    prev_ms, prev_cpu = min(prev_ms, prev_ms2), min(prev_cpu, prev_cpu2)
    dm = density_map(pts, grid, observed, params)
    prev = density_map(pts, grid, observed, params, blur="filter").values
    rel_prev = float(np.nanmax(np.abs(dm.values - prev)) / np.nanmax(prev))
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
        f"previous path (splat + ndimage.gaussian_filter): {prev_ms:.1f} ms wall, {prev_cpu:.1f} ms cpu; "
        f"max difference to it {rel_prev:.1e} of the peak"
    )
    print(
        f"naive per-detection sum: {naive_s * 1e3:.0f} ms for {len(sub)} -> {naive_s * args.n / len(sub):.1f} s "
        f"extrapolated to {args.n} ({naive_s * args.n / len(sub) * 1e3 / fast_ms:.0f}x slower)"
    )
    print(
        f"max abs difference on the subset: {diff:.3g} per m2 (naive max {naive.max():.3g}, "
        f"relative {diff / naive.max():.2e})"
    )
    target_row(
        "density map from 100 k person detections",
        fast_ms,
        20.0,
        "ms",
        baseline=prev_ms,
        baseline_name="splat + ndimage.gaussian_filter",
    )
    print(f"target: <= 100 ms (DESIGN.md section 6), <= 20 ms (issue 26); load average {load_average()}")


if __name__ == "__main__":
    main()
