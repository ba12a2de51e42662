"""Benchmark: people-density map from 100 k person detections on a 40 m x 30 m floor at 0.1 m.

Run: .venv/bin/python bench/bench_density.py [--n 100000] [--naive-subset 1000]
Fast (bilinear splat in blocks straight onto the transform's shape + one FFT convolution with the
kernel's cached transform, ``blur="fft"``) against the previous path (splat + separable
``ndimage.gaussian_filter``, ``blur="filter"``, the baseline of issue 26's row) and the naive
per-detection sum, in the same run; also the earlier fast path (one bincount per corner over all
points, the transform padded) and the fast path's steps (a profile, CPU time). The naive sum is timed on a subset and extrapolated linearly; the max abs differences
are measured on that subset (fast vs naive) and on the whole set (fast vs the previous path).
Targets: <= 100 ms (DESIGN §6), <= 20 ms (issue 26's row, printed through bench/targetrow.py).
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

import numpy as np
from scipy import fft as sp_fft
from targetrow import load_average, target_row

from hcviz.analysis import Grid, density_map, density_map_naive, find_peaks
from hcviz.analysis.density import TRUNCATE, _splat, _splat_bincount, blur_fft
from hcviz.params import DensityParams


def earlier_fast(pts: np.ndarray, grid: Grid, observed: np.ndarray, params: DensityParams) -> np.ndarray:
    """The fast path before issue 26's second pass: non-finite rows filtered first, one bincount
    per corner over all points, the transform padded from the splat's shape."""
    xy = pts[np.isfinite(pts).all(axis=1)]
    res = grid.resolution
    sigma_cells = float(np.sqrt(params.sigma2) / res)
    pad = int(np.ceil(TRUNCATE * sigma_cells)) + 1
    rows, cols = grid.shape
    shape = (rows + 2 * pad, cols + 2 * pad)
    x0, y0 = grid.origin[0] - pad * res, grid.origin[1] - pad * res
    dens = blur_fft(_splat_bincount(xy, x0, y0, res, shape), sigma_cells, TRUNCATE, margin=pad)
    dens = np.divide(dens[pad : pad + rows, pad : pad + cols], res * res)
    np.maximum(dens, 0.0, out=dens)
    dens[~observed] = np.nan
    return dens


def steps(pts: np.ndarray, grid: Grid, observed: np.ndarray, params: DensityParams, repeats: int) -> str:
    """Median ms of the fast path's steps (the profile printed beside the row): CPU per step, and
    the transforms' wall time with one and two threads (``density.FFT_WORKERS`` picks one)."""
    res = grid.resolution
    sigma_cells = float(np.sqrt(params.sigma2) / res)
    pad = int(np.ceil(TRUNCATE * sigma_cells)) + 1
    rows, cols = grid.shape
    fast = tuple(sp_fft.next_fast_len(n + 2 * pad, real=True) for n in grid.shape)
    x0, y0 = grid.origin[0] - pad * res, grid.origin[1] - pad * res
    hist = _splat(pts, x0, y0, res, (fast[0], fast[1]))
    blurred = blur_fft(hist, sigma_cells, TRUNCATE, margin=pad)

    def finish() -> None:
        dens = np.divide(blurred[pad : pad + rows, pad : pad + cols], res * res)
        np.maximum(dens, 0.0, out=dens)
        dens[~observed] = np.nan

    parts: dict[str, Callable[[], object]] = {
        f"cpu: splat {len(pts)} onto {fast[1]}x{fast[0]}": lambda: _splat(
            pts, x0, y0, res, (fast[0], fast[1])
        ),
        "rfft2 x kernel, irfft2": lambda: blur_fft(hist, sigma_cells, TRUNCATE, margin=pad),
        "crop, scale, mask": finish,
    }
    out = []
    for workers in (1, 2):
        wall = []
        for _ in range(repeats):
            t = time.perf_counter()
            blur_fft(hist, sigma_cells, TRUNCATE, margin=pad, workers=workers)
            wall.append(time.perf_counter() - t)
        out.append(f"transforms with {workers} thread(s) {np.median(wall) * 1e3:.2f} wall")
    for name, f in parts.items():
        cpu = []
        for _ in range(repeats):
            c = time.process_time()
            f()
            cpu.append(time.process_time() - c)
        out.append(f"{name} {np.median(cpu) * 1e3:.2f}")
    return "; ".join(out)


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

    def timed_earlier() -> tuple[float, float]:
        earlier_fast(pts, grid, observed, params)
        times, cpu = [], []
        for _ in range(args.repeats):
            t, c = time.perf_counter(), time.process_time()
            earlier_fast(pts, grid, observed, params)
            times.append(time.perf_counter() - t)
            cpu.append(time.process_time() - c)
        return float(np.median(times) * 1e3), float(np.median(cpu) * 1e3)

    prev_ms, prev_cpu = timed("filter")
    fast_ms, fast_cpu = timed("fft")
    earlier_ms, earlier_cpu = timed_earlier()
    prev_ms2, prev_cpu2 = timed("filter")  # again, so that a change of load hits both
    fast_ms2, fast_cpu2 = timed("fft")
    prev_ms, prev_cpu = min(prev_ms, prev_ms2), min(prev_cpu, prev_cpu2)
    fast_ms, fast_cpu = min(fast_ms, fast_ms2), min(fast_cpu, fast_cpu2)
    profile = steps(pts, grid, observed, params, args.repeats)
    dm = density_map(pts, grid, observed, params)
    prev = density_map(pts, grid, observed, params, blur="filter").values
    rel_prev = float(np.nanmax(np.abs(dm.values - prev)) / np.nanmax(prev))
    earlier = earlier_fast(pts, grid, observed, params)
    rel_earlier = float(np.nanmax(np.abs(dm.values - earlier)) / np.nanmax(prev))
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
    print(f"fast path's steps, ms (median of {args.repeats}): {profile}")
    print(
        f"previous path (splat + ndimage.gaussian_filter): {prev_ms:.1f} ms wall, {prev_cpu:.1f} ms cpu; "
        f"max difference to it {rel_prev:.1e} of the peak"
    )
    print(
        f"earlier fast path (one bincount per corner, transform padded, kernel transformed per call): "
        f"{earlier_ms:.1f} ms wall, {earlier_cpu:.1f} ms cpu; max difference to it {rel_earlier:.1e} of the peak"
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
