"""The fast density paths equal the ones they replaced: FFT blur vs ndimage, peak classes vs the matrix."""

from __future__ import annotations

import numpy as np
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st

from hcviz.analysis.density import Grid, blur_fft, blur_filter, classify_peaks, density_map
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
