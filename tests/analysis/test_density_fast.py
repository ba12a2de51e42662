"""The fast density paths equal the ones they replaced: the block splat vs one bincount, FFT blur vs
ndimage, the whole map vs splat + ``gaussian_filter``, peak classes vs the matrix."""

from __future__ import annotations

import numpy as np
import pytest
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st

from hcviz.analysis.density import (
    Grid,
    _splat,
    _splat_bincount,
    _splat_concat,
    blur_fft,
    blur_filter,
    classify_peaks,
    density_map,
    find_peaks,
)
from hcviz.params import DensityParams


@settings(max_examples=25, deadline=None)
@given(
    rows=st.integers(1, 60),
    cols=st.integers(1, 60),
    sigma=st.floats(0.3, 12.0),
    margin=st.integers(0, 3),
    seed=st.integers(0, 1000),
)
def test_blur_fft_equals_gaussian_filter(rows: int, cols: int, sigma: float, margin: int, seed: int) -> None:
    hist = np.random.default_rng(seed).random((rows, cols))
    want = blur_filter(hist, sigma)
    got = blur_fft(hist, sigma, margin=margin)
    m = margin
    inner = (slice(m, rows - m), slice(m, cols - m))
    assert np.abs(got[inner] - want[inner]).max(initial=0.0) <= 1e-12 * max(1.0, float(want.max()))


def test_density_map_paths_agree() -> None:
    rng = np.random.default_rng(4)
    g = Grid.from_bounds(0, 0, 12, 9, 0.1)
    pts = rng.uniform([-2, -2], [14, 11], (3000, 2))
    a = density_map(pts, g, None, DensityParams()).values
    b = density_map(pts, g, None, DensityParams(), blur="filter").values
    assert np.abs(a - b).max() <= 1e-12 * b.max()


def _points(rng: np.random.Generator, n: int, lo: float, hi: float, n_bad: int) -> np.ndarray:
    """Uniform points with ``n_bad`` of their coordinates NaN or ±inf."""
    pts = rng.uniform(lo, hi, (n, 2))
    bad = rng.choice(pts.size, min(n_bad, pts.size), replace=False)
    pts.flat[bad] = rng.choice([np.nan, np.inf, -np.inf], len(bad))
    return pts


@settings(max_examples=40, deadline=None)
@given(
    n=st.integers(0, 3000),
    chunk=st.sampled_from([1, 7, 64, 1000, 8192]),
    n_bad=st.integers(0, 20),
    seed=st.integers(0, 10_000),
)
def test_block_splat_equals_one_bincount(n: int, chunk: int, n_bad: int, seed: int) -> None:
    """Points inside, on and past every edge (and non-finite ones) land where one bincount puts them."""
    rng = np.random.default_rng(seed)
    shape = (int(rng.integers(2, 40)), int(rng.integers(2, 40)))
    res = float(rng.choice([0.05, 0.1, 0.37]))
    pts = _points(rng, n, -3 * res, (max(shape) + 3) * res, n_bad)
    want = _splat_concat(pts[np.isfinite(pts).all(axis=1)], 0.0, 0.0, res, shape)  # as density_map calls it
    for got in (_splat(pts, 0.0, 0.0, res, shape, chunk=chunk), _splat_bincount(pts, 0.0, 0.0, res, shape)):
        assert got.shape == shape
        assert np.abs(got - want).max(initial=0.0) <= 1e-12 * max(1.0, float(want.max(initial=0.0)))
    assert _splat(pts, 0.0, 0.0, res, shape, chunk=chunk).sum() == pytest.approx(
        want.sum(), rel=1e-12, abs=1e-12
    )


@settings(max_examples=30, deadline=None)
@given(
    w=st.floats(0.3, 15.0),
    h=st.floats(0.3, 15.0),
    res=st.sampled_from([0.05, 0.1, 0.2, 0.5]),
    sigma2=st.sampled_from([0.04, 0.25, 1.0, 2.0]),
    n=st.integers(1, 2000),
    n_bad=st.integers(0, 10),
    far=st.floats(0.0, 30.0),
    masked=st.booleans(),
    seed=st.integers(0, 10_000),
)
def test_density_map_equals_splat_and_gaussian_filter(
    w: float, h: float, res: float, sigma2: float, n: int, n_bad: int, far: float, masked: bool, seed: int
) -> None:
    """Any grid, σ and cell; detections inside, in the padding, in the transform's extra cells and
    far beyond (``far`` m past the edges), some non-finite: the fast map is the baseline's, cell for
    cell, and NaN on the same unobserved cells."""
    rng = np.random.default_rng(seed)
    g = Grid.from_bounds(0.0, 0.0, w, h, res)
    pts = _points(rng, n, -far, max(w, h) + far, n_bad)
    observed = rng.random(g.shape) > 0.3 if masked else None
    p = DensityParams(sigma2=sigma2, resolution=res)
    a = density_map(pts, g, observed, p)
    b = density_map(pts, g, observed, p, blur="filter")
    assert a.values.shape == g.shape
    assert np.array_equal(np.isnan(a.values), np.isnan(b.values))
    assert np.array_equal(a.observed, b.observed)
    scale = max(1.0, float(np.nanmax(b.values, initial=0.0)))
    assert np.nanmax(np.abs(a.values - b.values), initial=0.0) <= 1e-12 * scale
    assert (np.nan_to_num(a.values) >= 0).all()


def test_bench_scene_same_map_and_peaks() -> None:
    """The benchmark's floor (40 m x 30 m at 0.1 m, 100 k clustered detections, a corner unobserved):
    the same map to 1e-12 of its peak and the same peaks as the baseline path."""
    rng = np.random.default_rng(0)
    params = DensityParams()
    g = Grid.from_bounds(0.0, 0.0, 40.0, 30.0, params.resolution)
    centres = rng.uniform([1, 1], [39, 29], (60, 2))
    pts = centres[rng.integers(0, len(centres), 100_000)] + rng.normal(0, 0.5, (100_000, 2))
    observed = np.ones(g.shape, bool)
    observed[:40, :60] = False
    a = density_map(pts, g, observed, params)
    b = density_map(pts, g, observed, params, blur="filter")
    assert np.nanmax(np.abs(a.values - b.values)) <= 1e-12 * np.nanmax(b.values)
    assert np.array_equal(find_peaks(a, params), find_peaks(b, params))


def _classes_matrix(peaks: np.ndarray, regions: list, tol: float) -> list[str]:
    """The previous formulation: the full peaks x regions distance matrix."""
    if len(peaks) == 0:
        return []
    if not regions:
        return ["outside"] * len(peaks)
    geoms = np.array(regions, dtype=object)
    points = shapely.points(peaks)
    d = shapely.distance(points[:, None], geoms[None, :]).min(axis=1)
    inside = shapely.intersects(points[:, None], geoms[None, :]).any(axis=1)
    return np.where(inside, "within", np.where(d <= tol, "near", "outside")).tolist()


@settings(max_examples=60, deadline=None)
@given(
    n_peaks=st.integers(0, 30),
    n_regions=st.integers(0, 12),
    tol=st.sampled_from([0.0, 0.1, 0.5, 1.0, 3.0]),
    seed=st.integers(0, 10_000),
)
def test_classify_peaks_equals_the_matrix(n_peaks: int, n_regions: int, tol: float, seed: int) -> None:
    rng = np.random.default_rng(seed)
    peaks = np.round(rng.uniform(0, 10, (n_peaks, 2)), 1)  # on a lattice: peaks on region edges too
    regions = [
        shapely.box(x0, y0, x0 + w, y0 + h) for x0, y0, w, h in np.round(rng.uniform(0, 6, (n_regions, 4)), 1)
    ]
    got = classify_peaks(peaks, regions, tol)
    assert got.labels == _classes_matrix(peaks, regions, tol)
    assert got.within + got.near + got.outside == n_peaks
