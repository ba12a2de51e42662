"""People density: a sum of isotropic Gaussians over the observed floor, and its peaks."""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import cast

import numpy as np
import shapely
from scipy import fft as sp_fft
from scipy import ndimage
from shapely.geometry import Polygon

from hcviz.params import DensityParams

TRUNCATE = 5.0
"""The fast map's Gaussian kernel is cut at this many σ (the tail beyond is < 4e-6 of the peak)."""


@dataclass(frozen=True)
class Grid:
    """A regular floor grid in map coordinates. Rows run along y, columns along x.

    ``origin`` is the (x, y) of the outer corner of cell (0, 0); cell (row r, col c) spans
    ``[x0 + c·res, x0 + (c+1)·res) × [y0 + r·res, y0 + (r+1)·res)``, its centre half a cell in.
    """

    origin: tuple[float, float]
    resolution: float
    shape: tuple[int, int]

    @classmethod
    def from_bounds(cls, xmin: float, ymin: float, xmax: float, ymax: float, resolution: float) -> Grid:
        """The grid of ``resolution`` covering the box (at least one cell each way)."""
        if resolution <= 0:
            raise ValueError(f"grid resolution must be > 0, got {resolution}")
        rows = max(1, int(np.ceil((ymax - ymin) / resolution - 1e-9)))
        cols = max(1, int(np.ceil((xmax - xmin) / resolution - 1e-9)))
        return cls(origin=(float(xmin), float(ymin)), resolution=float(resolution), shape=(rows, cols))

    @property
    def extent(self) -> tuple[float, float, float, float]:
        """(xmin, ymin, xmax, ymax)."""
        x0, y0 = self.origin
        return (x0, y0, x0 + self.shape[1] * self.resolution, y0 + self.shape[0] * self.resolution)

    def centers(self) -> tuple[np.ndarray, np.ndarray]:
        """Cell-centre coordinates: (xs (cols,), ys (rows,))."""
        x0, y0 = self.origin
        r = self.resolution
        return x0 + (np.arange(self.shape[1]) + 0.5) * r, y0 + (np.arange(self.shape[0]) + 0.5) * r

    def cell_of(self, xy: np.ndarray) -> np.ndarray:
        """(N, 2) int (row, col) of points (may lie outside the grid)."""
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        c = np.floor((xy[:, 0] - self.origin[0]) / self.resolution).astype(np.int64)
        r = np.floor((xy[:, 1] - self.origin[1]) / self.resolution).astype(np.int64)
        return np.column_stack([r, c])

    def xy_of(self, rc: np.ndarray) -> np.ndarray:
        """(N, 2) xy centres of (row, col) cells."""
        rc = np.asarray(rc).reshape(-1, 2)
        return np.column_stack(
            [
                self.origin[0] + (rc[:, 1] + 0.5) * self.resolution,
                self.origin[1] + (rc[:, 0] + 0.5) * self.resolution,
            ]
        )


@dataclass
class DensityMap:
    """Person density (detections per m²) on a grid. ``values`` is NaN where ``observed`` is False."""

    grid: Grid
    values: np.ndarray
    observed: np.ndarray

    @property
    def max(self) -> float:
        v = self.values[self.observed]
        return float(np.nanmax(v)) if v.size and np.isfinite(v).any() else 0.0


def _observed_or_all(grid: Grid, observed: np.ndarray | None) -> np.ndarray:
    if observed is None:
        return np.ones(grid.shape, bool)
    observed = np.asarray(observed, dtype=bool)
    if observed.shape != grid.shape:
        raise ValueError(f"observed mask has shape {observed.shape}, the grid {grid.shape}")
    return observed


SPLAT_CHUNK = 8192
"""Detections splatted per block: the block's temporaries (64 kB each) are reused from the heap
instead of being mapped afresh (whole-array temporaries page-faulted ~14 MB per 100 k)."""


def _corner_weights(
    p: np.ndarray, x0: float, y0: float, res: float, rows: int, cols: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For the points whose four neighbouring cell centres lie inside a (rows, cols) grid: the flat
    index of the lower-left centre and the fractional offsets (ax, ay) towards the upper-right one."""
    fx = (p[:, 0] - x0) / res - 0.5
    fy = (p[:, 1] - y0) / res - 0.5
    ix, iy = np.floor(fx), np.floor(fy)
    ok = (ix >= 0) & (ix <= cols - 2) & (iy >= 0) & (iy <= rows - 2)
    if not ok.all():
        fx, fy, ix, iy = fx[ok], fy[ok], ix[ok], iy[ok]
    i = iy.astype(np.int64) * cols + ix.astype(np.int64)
    return i, fx - ix, fy - iy


def _splat(
    xy: np.ndarray, x0: float, y0: float, res: float, shape: tuple[int, int], chunk: int = SPLAT_CHUNK
) -> np.ndarray:
    """Bilinear splat of unit masses onto cell centres (mass is kept, position to second order).

    Points whose four neighbouring centres are not all inside ``shape`` are dropped (the caller
    pads the grid, so those lie beyond the kernel's reach), and so are non-finite points (they
    fail the same comparisons). Blocks of ``chunk`` points, each corner added with ``np.add.at``.
    """
    rows, cols = shape
    h = np.zeros(rows * cols)
    step = max(int(chunk), 1)
    for s in range(0, len(xy), step):
        i, ax, ay = _corner_weights(xy[s : s + step], x0, y0, res, rows, cols)
        bx, by = 1.0 - ax, 1.0 - ay
        np.add.at(h, i, by * bx)
        i += 1
        np.add.at(h, i, by * ax)
        i += cols - 1
        np.add.at(h, i, ay * bx)
        i += 1
        np.add.at(h, i, ay * ax)
    return h.reshape(shape)


def _splat_bincount(xy: np.ndarray, x0: float, y0: float, res: float, shape: tuple[int, int]) -> np.ndarray:
    """The previous fast splat (one weighted bincount per corner over all points at once)."""
    rows, cols = shape
    i, ax, ay = _corner_weights(xy, x0, y0, res, rows, cols)
    bx, by = 1.0 - ax, 1.0 - ay
    n = rows * cols
    h = np.bincount(i, by * bx, minlength=n)
    h[1:] += np.bincount(i, by * ax, minlength=n)[:-1]
    h[cols:] += np.bincount(i, ay * bx, minlength=n)[:-cols]
    h[cols + 1 :] += np.bincount(i, ay * ax, minlength=n)[: -cols - 1]
    return h.reshape(shape)


def _splat_concat(xy: np.ndarray, x0: float, y0: float, res: float, shape: tuple[int, int]) -> np.ndarray:
    """The previous splat (one bincount over the four corners concatenated), kept as a baseline."""
    rows, cols = shape
    fx = (xy[:, 0] - x0) / res - 0.5
    fy = (xy[:, 1] - y0) / res - 0.5
    ix, iy = np.floor(fx), np.floor(fy)
    ok = (ix >= 0) & (ix <= cols - 2) & (iy >= 0) & (iy <= rows - 2)
    ax, ay = (fx - ix)[ok], (fy - iy)[ok]
    i = iy[ok].astype(np.int64) * cols + ix[ok].astype(np.int64)
    bx, by = 1.0 - ax, 1.0 - ay
    idx = np.concatenate([i, i + 1, i + cols, i + cols + 1])
    w = np.concatenate([by * bx, by * ax, ay * bx, ay * ax])
    return np.bincount(idx, weights=w, minlength=rows * cols).reshape(shape)


def gaussian_kernel(sigma_cells: float, truncate: float = TRUNCATE) -> np.ndarray:
    """The sampled, normalised 1-D Gaussian that ``scipy.ndimage.gaussian_filter`` uses."""
    radius = int(truncate * float(sigma_cells) + 0.5)
    x = np.arange(-radius, radius + 1, dtype=np.float64)
    k: np.ndarray = np.exp(-0.5 / (float(sigma_cells) ** 2) * x**2)
    out: np.ndarray = k / k.sum()
    return out


FFT_WORKERS = 1
"""Threads of the density's transforms. One: on this project's 2 shared cores, under load (the app's
perception running beside a slider) two threads wait on each other — rfft2 + irfft2 of 405×512
took a median 23 ms wall with two against 18 ms with one (load 8.7). ``bench/bench_density.py``
prints both."""


@lru_cache(maxsize=32)
def _kernel_spectrum(n: int, sigma_cells: float, truncate: float, real: bool) -> np.ndarray:
    """The transform (``rfft`` if ``real``, else ``fft``) of :func:`gaussian_kernel` centred on
    index 0 of a length-``n`` period (its left half wrapped to the end). Cached per (n, σ, cut):
    a slider or a month of sweeps asks for the same few. Read-only."""
    k = gaussian_kernel(sigma_cells, truncate)
    r = len(k) // 2
    kk = np.zeros(n)
    kk[: r + 1] = k[r:]
    if r:
        kk[n - r :] = k[:r]
    spec: np.ndarray = sp_fft.rfft(kk) if real else sp_fft.fft(kk)
    spec.setflags(write=False)
    return spec


def blur_fft(
    hist: np.ndarray,
    sigma_cells: float,
    truncate: float = TRUNCATE,
    margin: int = 0,
    workers: int = FFT_WORKERS,
) -> np.ndarray:
    """``ndimage.gaussian_filter(hist, sigma_cells, mode="constant", truncate=truncate)`` as one
    FFT convolution with the same separable kernel: equal up to floating-point round-off, several
    times faster for the density's σ of 10 cells. The transform is zero-padded so that nothing
    wraps around — into the cells more than ``margin`` from the edges (the caller drops the rest).
    The kernel's transforms are cached per (transform length, σ, cut); ``workers`` is scipy.fft's.
    """
    sigma_cells, truncate = float(sigma_cells), float(truncate)
    r = int(truncate * sigma_cells + 0.5)
    rows, cols = hist.shape
    extra = max(r - max(int(margin), 0), 0)
    fr = sp_fft.next_fast_len(max(rows + extra, 2 * r + 1), real=True)
    fc = sp_fft.next_fast_len(max(cols + extra, 2 * r + 1), real=True)
    spec = sp_fft.rfft2(hist, s=(fr, fc), workers=workers)
    spec *= _kernel_spectrum(fr, sigma_cells, truncate, False)[:, None]
    spec *= _kernel_spectrum(fc, sigma_cells, truncate, True)[None, :]
    blurred: np.ndarray = sp_fft.irfft2(spec, s=(fr, fc), workers=workers)[:rows, :cols]
    return blurred


def blur_filter(hist: np.ndarray, sigma_cells: float, truncate: float = TRUNCATE) -> np.ndarray:
    """The separable ``scipy.ndimage.gaussian_filter`` (the baseline :func:`blur_fft` is checked against)."""
    blurred: np.ndarray = ndimage.gaussian_filter(hist, sigma_cells, mode="constant", truncate=truncate)
    return blurred


def density_map(
    person_xy: np.ndarray,
    grid: Grid,
    observed: np.ndarray | None = None,
    params: DensityParams | None = None,
    *,
    blur: str = "fft",
) -> DensityMap:
    """Sum over detections of the normalised 2D Gaussian pdf with variance ``params.sigma2`` (m²).

    A single detection integrates to one; at distance r its density is
    ``exp(-r²/2σ²) / (2πσ²)``. Computed fast: the detections (non-finite ones dropped) are
    splatted bilinearly onto a grid padded by 5σ (so detections just outside still contribute),
    filtered by a separable Gaussian (σ in cells, cut at 5σ; ``blur="fft"``: one FFT convolution,
    :func:`blur_fft`; ``"filter"``: ``scipy.ndimage.gaussian_filter``, the same kernel) and
    divided by the cell area.
    Against the exact per-detection sum (:func:`density_map_naive`) the error is the bilinear
    splat's, O((res/σ)²) relative. Cells not in ``observed`` are NaN.
    """
    params = params or DensityParams()
    if params.sigma2 <= 0:
        raise ValueError(f"sigma2 must be > 0, got {params.sigma2}")
    obs = _observed_or_all(grid, observed)
    xy = np.asarray(person_xy, dtype=np.float64).reshape(-1, 2)
    if blur == "filter":  # the splat drops non-finite points itself (NaN fails its bounds check)
        xy = xy[np.isfinite(xy).all(axis=1)]
    res = grid.resolution
    sigma_cells = np.sqrt(params.sigma2) / res
    pad = int(np.ceil(TRUNCATE * sigma_cells)) + 1
    rows, cols = grid.shape
    shape = (rows + 2 * pad, cols + 2 * pad)
    x0, y0 = grid.origin[0] - pad * res, grid.origin[1] - pad * res
    if len(xy):
        if blur == "fft":
            # splatted straight onto the transform's (fast) shape, so rfft2 pads nothing; the cells
            # added past the far edge lie beyond the kernel's reach of the grid, directly and
            # around the period (pad > its radius on either side)
            fast = (sp_fft.next_fast_len(shape[0], real=True), sp_fft.next_fast_len(shape[1], real=True))
            dens = blur_fft(_splat(xy, x0, y0, res, fast), float(sigma_cells), TRUNCATE, margin=pad)
        elif blur == "filter":  # the previous path, kept as the baseline
            dens = blur_filter(_splat_concat(xy, x0, y0, res, shape), sigma_cells, TRUNCATE)
        else:
            raise ValueError(f"unknown blur {blur!r} (use 'fft' or 'filter')")
        dens = np.divide(dens[pad : pad + rows, pad : pad + cols], res * res)
    else:
        dens = np.zeros(grid.shape)
    np.maximum(dens, 0.0, out=dens)  # filter round-off
    if not obs.all():
        dens[~obs] = np.nan
    return DensityMap(grid=grid, values=dens, observed=obs)


def density_map_naive(
    person_xy: np.ndarray, grid: Grid, params: DensityParams | None = None, observed: np.ndarray | None = None
) -> np.ndarray:
    """The exact per-detection sum of Gaussian pdfs at every cell centre (the baseline)."""
    params = params or DensityParams()
    xs, ys = grid.centers()
    xy = np.asarray(person_xy, dtype=np.float64).reshape(-1, 2)
    xy = xy[np.isfinite(xy).all(axis=1)]
    out = np.zeros(grid.shape)
    norm = 1.0 / (2 * np.pi * params.sigma2)
    for px, py in xy:
        gx = np.exp(-((xs - px) ** 2) / (2 * params.sigma2))
        gy = np.exp(-((ys - py) ** 2) / (2 * params.sigma2))
        out += np.outer(gy, gx)
    out *= norm
    if observed is not None:
        out[~_observed_or_all(grid, observed)] = np.nan
    return out


def observed_mask_from_cells(cells: np.ndarray, cell_res: float, grid: Grid) -> np.ndarray:
    """Rasterise observed floor cells of a global lattice onto ``grid``.

    The memory stores observed cells as integer lattice indices ``(ix, iy) = floor((x, y) /
    cell_res)``. A grid cell is observed when its centre falls in an observed lattice cell, or an
    observed lattice cell's centre falls in it (so neither a finer nor a coarser lattice loses cells).
    """
    if cell_res <= 0:
        raise ValueError(f"cell_res must be > 0, got {cell_res}")
    mask = np.zeros(grid.shape, bool)
    cells = np.asarray(cells).reshape(-1, 2).astype(np.int64)
    if len(cells) == 0:
        return mask
    lo = cells.min(axis=0)
    hi = cells.max(axis=0)
    lattice = np.zeros((hi[1] - lo[1] + 1, hi[0] - lo[0] + 1), bool)  # rows = iy
    lattice[cells[:, 1] - lo[1], cells[:, 0] - lo[0]] = True
    xs, ys = grid.centers()
    ix = np.floor(xs / cell_res).astype(np.int64) - lo[0]
    iy = np.floor(ys / cell_res).astype(np.int64) - lo[1]
    okx = (ix >= 0) & (ix < lattice.shape[1])
    oky = (iy >= 0) & (iy < lattice.shape[0])
    sub = lattice[np.ix_(iy[oky], ix[okx])]
    mask[np.ix_(oky, okx)] = sub
    centres = (cells + 0.5) * cell_res
    rc = grid.cell_of(centres)
    ok = (rc[:, 0] >= 0) & (rc[:, 0] < grid.shape[0]) & (rc[:, 1] >= 0) & (rc[:, 1] < grid.shape[1])
    mask[rc[ok, 0], rc[ok, 1]] = True
    return mask


def find_peaks(dm: DensityMap, params: DensityParams | None = None) -> np.ndarray:
    """Local density peaks, (P, 2) xy, strongest first.

    A candidate is an observed cell that is the maximum of its 3×3 neighbourhood (unobserved
    neighbours count as -inf) and reaches ``peak_min_fraction`` × the map's maximum (so the tails
    and flat noise of a sparse map yield no peaks; with no detection there is no peak). Candidates
    are then kept greedily by value; one closer than ``peak_min_distance`` to a kept peak is
    suppressed (non-maximum suppression), so kept peaks are at least that far apart.
    """
    params = params or DensityParams()
    v = np.where(dm.observed & np.isfinite(dm.values), dm.values, -np.inf)
    vmax = float(v.max()) if v.size else -np.inf
    if not np.isfinite(vmax) or vmax <= 0:
        return np.zeros((0, 2))
    local = ndimage.maximum_filter(v, size=3, mode="constant", cval=-np.inf)
    cand = (v >= local) & (v >= params.peak_min_fraction * vmax) & (v > 0)
    rc = np.argwhere(cand)
    order = np.argsort(-v[cand], kind="stable")
    rc = rc[order]
    xy = dm.grid.xy_of(rc)
    kept: list[int] = []
    d2 = params.peak_min_distance**2
    for i in range(len(xy)):
        if kept:
            k = xy[kept]
            if (((k - xy[i]) ** 2).sum(axis=1) < d2).any():
                continue
        kept.append(i)
    return xy[kept]


@dataclass(frozen=True)
class PeakClasses:
    """Peaks against the regions: inside one, near one (within the tolerance), or outside all."""

    within: int
    near: int
    outside: int
    labels: list[str]

    @property
    def fraction_within_or_near(self) -> float:
        n = self.within + self.near + self.outside
        return (self.within + self.near) / n if n else 0.0


def classify_peaks(peaks_xy: np.ndarray, regions: list[Polygon], near_tolerance: float) -> PeakClasses:
    """Label each peak ``within`` (inside or on a region), ``near`` (distance ≤ ``near_tolerance``
    to the nearest region) or ``outside``."""
    pts = np.asarray(peaks_xy, dtype=np.float64).reshape(-1, 2)
    if len(pts) == 0:
        return PeakClasses(0, 0, 0, [])
    if not regions:
        return PeakClasses(0, 0, len(pts), ["outside"] * len(pts))
    geoms = np.array(regions, dtype=object)
    points = cast(np.ndarray, shapely.points(pts))  # (N, 2) in, N points out
    # only the regions whose envelope comes within the tolerance can hold or be near a peak: the
    # same predicates and distances as the full peaks x regions matrix, on those pairs only
    tol = max(float(near_tolerance), 0.0)
    boxes = shapely.box(pts[:, 0] - tol, pts[:, 1] - tol, pts[:, 0] + tol, pts[:, 1] + tol)
    pi, ri = shapely.STRtree(geoms).query(boxes)
    inside = np.zeros(len(pts), bool)
    near = np.zeros(len(pts), bool)
    if len(pi):
        inside[pi[shapely.intersects(points[pi], geoms[ri])]] = True
        near[pi[shapely.distance(points[pi], geoms[ri]) <= near_tolerance]] = True
    labels = np.where(inside, "within", np.where(near, "near", "outside")).tolist()
    return PeakClasses(
        within=labels.count("within"),
        near=labels.count("near"),
        outside=labels.count("outside"),
        labels=labels,
    )


def density_coverage(dm: DensityMap, regions: list[Polygon]) -> float:
    """Fraction of the observed density mass that lies inside the regions (cell centres)."""
    v = np.where(dm.observed & np.isfinite(dm.values), dm.values, 0.0)
    total = v.sum()
    if total <= 0 or not regions:
        return 0.0
    xs, ys = dm.grid.centers()
    gx, gy = np.meshgrid(xs, ys)
    union = shapely.union_all(np.array(regions, dtype=object))
    inside = shapely.intersects_xy(union, gx.ravel(), gy.ravel()).reshape(dm.grid.shape)
    return float(v[inside].sum() / total)
