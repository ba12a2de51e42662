"""Where to watch each region from: robot poses on the occupancy map's free space from which most
of a region is visible, and a greedy set of poses that covers every region.

The paper says the regions are for "planning algorithms to calculate optimal positions for
activity recognition"; this module computes such positions from what hcviz already has — the
recording's occupancy map (``/map``), the robot's waypoints and the final regions.

How (every step vectorised; the rays are cast by Open3D's ``RaycastingScene``):

* **Reachable free space.** Free cells (value 0; occupied and unknown cells are obstacles) whose
  clearance — the Euclidean distance transform (``scipy.ndimage.distance_transform_edt``) from
  the obstacle cells, less half a cell's diagonal so that it bounds the distance to the obstacle
  *cell's square* — is at least ``robot_radius``: the robot's centre fits there. Of that eroded
  free space only the connected components (4-connected, ``scipy.ndimage.label``) that hold a
  position the robot actually drove (its waypoints; a waypoint whose own cell is eroded away
  snaps to the nearest reachable cell within :data:`SNAP_DISTANCE`) are kept. Without waypoints
  every component is kept (``ViewpointResult.notes`` says so).
* **Candidates.** The reachable cells on a lattice of ``grid_step`` (every k-th row and column of
  the map, k = round(grid_step / resolution)), at their cell centres; with ``outside_regions``
  only those at least ``robot_radius`` clear of every region (the robot does not stand among the
  chairs it watches: chairs move, so the static map does not hold them).
* **Samples.** Each region is sampled on a lattice of ``sample_step`` (points inside the polygon;
  its representative point when it is smaller than one cell of that lattice); every sample stands
  for the same area, so a count of samples is a fraction of the region's area.
* **Visibility.** A sample is visible from a candidate when its distance is within
  ``[min_range, camera_range]`` and the horizontal ray between them, cast against the map's
  blocking cells extruded into boxes (one box per horizontal run of cells; the rays travel at
  half the boxes' height, so only their sides are meshed), meets nothing before the sample.
  Blocking cells are the occupied and the unknown cells, except (``see_over_tables``) the pieces
  of furniture under the tracked tabletops (connected blobs of occupied cells mostly under a
  tabletop, :func:`blocking_cells`): tables are 0.6–1.1 m high and the camera looks at the region
  from head height, over the table it surrounds; walls, cabinets, a desk joined to a wall and
  everything else block. A 2D map knows no heights, so this is the one exception made.
* **Field of view.** The robot's pan-tilt head pans (the KTH head ±160°), so the base's heading is
  free and a pose's ``yaw`` is the camera's viewing direction in the map frame (radians,
  counter-clockwise from +x, REP 103). A pose is scored with **one view of the camera's
  horizontal field of view** (``hfov_deg``, default 58°: the Asus Xtion's specification; the
  simulator's 525 px focal length gives 62.7°) at the best yaw of a ``yaw_step_deg`` lattice:
  the samples whose bearing lies within ±hfov/2 of the yaw. ``hfov_deg = 360`` scores a full
  panorama instead (every visible sample counts).
* **Score** = the visible fraction of the region's samples (of its area). A region's best
  viewpoints are its ``per_region`` highest-scoring poses at least ``min_separation`` apart (so
  they are alternatives, not neighbouring cells); ties go to the nearer pose to the region.
* **Greedy cover.** Set cover on the visible samples: repeatedly take the pose (candidate and
  yaw) that sees the most samples not yet seen, counting only regions that still need it, until
  every region has ``cover_fraction`` of the samples that any pose can see (its *coverable*
  samples) seen by some chosen pose. Greedy set cover is within a factor ln(n) of the optimum.

Cost: one ray per (candidate, sample) pair within range; with the defaults about 0.6 M rays for
the 16 regions of a replica day, under half a second of CPU (docs/performance.md,
``bench/bench_viewpoints.py``). :data:`MAX_RAYS` bounds it: beyond that a clear error names the
parameters to coarsen.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
import shapely
from shapely.geometry import Polygon
from shapely.geometry.base import BaseGeometry

from hcviz.errors import HcvizError
from hcviz.params import ViewpointParams

if TYPE_CHECKING:
    from hcviz.reasoning import ReasoningResult
    from hcviz.recording.types import OccupancyMap

SNAP_DISTANCE = 1.0
"""A waypoint whose cell is not reachable (too close to an obstacle) joins the component of the
nearest reachable cell within this distance (m)."""
MAX_RAYS = 20_000_000
"""Most rays one computation may cast (some 20 s of CPU, scaled from docs/performance.md); more
raises a one-line error."""
LAZY_RECOUNTS = 32
"""The lazy greedy cover re-counts at most this many stale candidates one by one per pick, then all
of them at once."""
RAY_CHUNK = 2_000_000
"""Rays cast per call of the ray caster (bounds the memory of one call)."""
_BEARING_ROW = 8.0
"""Row offset of the (candidate, bearing) sort keys: larger than 2π, so rows never mix."""


@dataclass(frozen=True)
class Viewpoint:
    """One robot pose: where the robot stands, where its camera looks, how much of a region it sees."""

    x: float
    y: float
    yaw: float
    """The camera's viewing direction in the map frame (radians, counter-clockwise from +x)."""
    visible_fraction: float
    """Fraction of the region's area (its samples) the pose sees."""

    def as_list(self) -> list[float]:
        """``[x, y, yaw, visible_fraction]`` (the GeoJSON ``viewpoints`` entry), rounded."""
        return [round(self.x, 3), round(self.y, 3), round(self.yaw, 4), round(self.visible_fraction, 4)]


@dataclass
class RegionViewpoints:
    """The viewpoints of one region."""

    region_id: str
    samples: np.ndarray
    """(S, 2) the region's sample points (each the same area)."""
    best: list[Viewpoint]
    """The best poses, best first (empty when no reachable pose sees any of it)."""
    coverable_fraction: float
    """Fraction of the samples that some pose (candidate and yaw) sees."""
    candidates: int
    """Candidates within camera range of the region."""
    candidate_scores: np.ndarray
    """(K,) for every candidate of ``ViewpointResult.candidates``: the fraction of the region its
    best single view sees (0 out of range or blocked)."""


@dataclass(frozen=True)
class CoverPose:
    """One pose of the greedy cover and the fraction of each region it sees."""

    x: float
    y: float
    yaw: float
    sees: dict[str, float]
    """Region id → visible fraction from this pose (regions it sees anything of)."""
    new_samples: int
    """Samples it added to the cover when it was chosen."""


@dataclass
class ViewpointResult:
    """What :func:`compute_viewpoints` found."""

    regions: list[RegionViewpoints]
    cover: list[CoverPose]
    covered_fraction: dict[str, float]
    """Region id → fraction of its samples the cover sees."""
    reachable: np.ndarray
    """(rows, cols) bool: the map cells the robot's centre can reach (eroded, driven components)."""
    candidates: np.ndarray
    """(K, 2) every candidate position."""
    rays: int
    """Rays cast."""
    params: ViewpointParams
    notes: list[str] = field(default_factory=list)

    def by_region(self) -> dict[str, list[list[float]]]:
        """Region id → ``[[x, y, yaw, visible_fraction], …]`` (the GeoJSON ``viewpoints``)."""
        return {r.region_id: [v.as_list() for v in r.best] for r in self.regions}

    def to_dict(self) -> dict[str, object]:
        """A JSON-able report (``hcviz viewpoints --json``)."""
        return {
            "params": dataclasses.asdict(self.params),
            "candidates": int(len(self.candidates)),
            "rays": int(self.rays),
            "regions": [
                {
                    "id": r.region_id,
                    "samples": int(len(r.samples)),
                    "candidates": r.candidates,
                    "coverable_fraction": round(r.coverable_fraction, 4),
                    "viewpoints": [v.as_list() for v in r.best],
                }
                for r in self.regions
            ],
            "cover": [
                {
                    "x": round(p.x, 3),
                    "y": round(p.y, 3),
                    "yaw": round(p.yaw, 4),
                    "new_samples": p.new_samples,
                    "sees": {k: round(v, 4) for k, v in p.sees.items()},
                }
                for p in self.cover
            ],
            "covered_fraction": {k: round(v, 4) for k, v in self.covered_fraction.items()},
            "notes": list(self.notes),
        }


# ----------------------------------------------------------------------------------------------
# The map: blocking cells, reachable free space, candidates


@dataclass(frozen=True)
class _Grid:
    data: np.ndarray
    res: float
    ox: float
    oy: float

    def centres(self, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
        return np.column_stack([self.ox + (cols + 0.5) * self.res, self.oy + (rows + 0.5) * self.res])

    def cell_mask(self, geoms: Sequence[BaseGeometry]) -> np.ndarray:
        """Cells whose square meets one of ``geoms`` (bool, the map's shape): the cells whose centre
        lies within half a cell's diagonal of it (a slight over-count)."""
        rows, cols = self.data.shape
        mask = np.zeros((rows, cols), bool)
        for geom in geoms:
            grown = geom.buffer(self.res * math.sqrt(0.5))
            x0, y0, x1, y1 = grown.bounds
            c0, c1 = max(0, int((x0 - self.ox) / self.res)), min(cols, int((x1 - self.ox) / self.res) + 1)
            r0, r1 = max(0, int((y0 - self.oy) / self.res)), min(rows, int((y1 - self.oy) / self.res) + 1)
            if c0 >= c1 or r0 >= r1:
                continue
            rr, cc = np.mgrid[r0:r1, c0:c1]
            xy = self.centres(rr.ravel(), cc.ravel())
            hit = shapely.contains_xy(grown, xy[:, 0], xy[:, 1])
            mask[rr.ravel()[hit], cc.ravel()[hit]] = True
        return mask


def _grid(occupancy: OccupancyMap) -> _Grid:
    data = np.asarray(getattr(occupancy, "data", None))
    res = float(getattr(occupancy, "resolution", 0.0) or 0.0)
    if data.ndim != 2 or data.size == 0 or not (math.isfinite(res) and res > 0):
        raise HcvizError(
            f"occupancy map: expected a 2D grid with a resolution > 0 (got shape {data.shape}, {res})"
        )
    ox, oy = (float(v) for v in occupancy.origin_xy)
    return _Grid(data, res, ox, oy)


def blocking_cells(occupancy: OccupancyMap, see_through: Sequence[BaseGeometry] = ()) -> np.ndarray:
    """(rows, cols) bool: the cells that stop a ray — occupied (≥ 50) or unknown (< 0) — less the
    pieces of furniture under ``see_through`` (the tracked tabletops, which the camera looks over).

    A piece is a connected (8-neighbour) blob of occupied cells; it is seen over when most of its
    cells lie under the footprints. A footprint that overlaps a wall (a tabletop estimated a few
    centimetres too large, a desk pushed against the wall) never opens the wall: the wall's blob
    is mostly not under any table, so it blocks, and so does a desk merged with it."""
    from scipy import ndimage

    g = _grid(occupancy)
    occupied = g.data >= 50
    block = occupied | (g.data < 0)
    geoms = [s for s in see_through if s is not None and not s.is_empty]
    if geoms and occupied.any():
        under = g.cell_mask(geoms) & occupied
        blobs, n = ndimage.label(occupied, structure=np.ones((3, 3), bool))
        size = np.bincount(blobs.ravel(), minlength=n + 1)
        covered = np.bincount(blobs[under], minlength=n + 1)
        low = covered >= 0.5 * size
        low[0] = False
        block &= ~low[blobs]
    return block


def reachable_cells(
    occupancy: OccupancyMap, robot_radius: float, robot_xy: np.ndarray | None = None
) -> tuple[np.ndarray, list[str]]:
    """(rows, cols) bool of the cells the robot's centre can reach, and notes.

    Free cells (0) with a clearance of at least ``robot_radius`` from every occupied or unknown
    cell's square, in the connected components that hold a position of ``robot_xy`` ((N, 2), the
    waypoints; None or empty: every component)."""
    from scipy import ndimage

    g = _grid(occupancy)
    free = g.data == 0
    notes: list[str] = []
    if not free.any():
        return free, ["the map has no free cell"]
    clearance = ndimage.distance_transform_edt(free) * g.res - g.res * math.sqrt(0.5)
    ok = free & (clearance >= robot_radius - 1e-9)
    if not ok.any():
        return ok, [f"no free cell has {robot_radius:g} m of clearance (robot_radius)"]
    labels, n = ndimage.label(ok)
    xy = np.asarray(robot_xy, float).reshape(-1, 2) if robot_xy is not None else np.zeros((0, 2))
    if len(xy) == 0:
        notes.append("no robot positions: every reachable component of the free space is a candidate")
        return ok, notes
    dist, (ir, ic) = ndimage.distance_transform_edt(~ok, return_indices=True)
    keep: set[int] = set()
    rows, cols = g.data.shape
    for x, y in xy:
        c, r = int(math.floor((x - g.ox) / g.res)), int(math.floor((y - g.oy) / g.res))
        if not (0 <= r < rows and 0 <= c < cols):
            notes.append(f"robot position ({x:.2f}, {y:.2f}) is outside the map")
            continue
        if dist[r, c] * g.res > SNAP_DISTANCE:
            notes.append(
                f"robot position ({x:.2f}, {y:.2f}) is farther than {SNAP_DISTANCE:g} m from reachable space"
            )
            continue
        keep.add(int(labels[ir[r, c], ic[r, c]]))
    if not keep:
        notes.append("no robot position lies in reachable free space: no candidate")
        return np.zeros_like(ok), notes
    return np.isin(labels, sorted(keep)), notes


def candidate_positions(occupancy: OccupancyMap, reachable: np.ndarray, grid_step: float) -> np.ndarray:
    """(K, 2) the reachable cells' centres on a lattice of ``grid_step`` (every k-th row/column)."""
    g = _grid(occupancy)
    k = max(1, int(round(grid_step / g.res)))
    sub = np.zeros_like(reachable)
    sub[::k, ::k] = reachable[::k, ::k]
    rows, cols = np.nonzero(sub)
    return g.centres(rows, cols)


def region_samples(polygon: BaseGeometry, step: float) -> np.ndarray:
    """(S, 2) points inside ``polygon`` on a lattice of ``step`` (aligned to multiples of it);
    its representative point when none falls inside."""
    x0, y0, x1, y1 = polygon.bounds
    xs = (np.arange(math.floor(x0 / step), math.ceil(x1 / step) + 1) + 0.5) * step
    ys = (np.arange(math.floor(y0 / step), math.ceil(y1 / step) + 1) + 0.5) * step
    gx, gy = np.meshgrid(xs, ys)
    inside = shapely.contains_xy(polygon, gx, gy)
    if not inside.any():
        p = polygon.representative_point()
        return np.array([[p.x, p.y]])
    return np.column_stack([gx[inside], gy[inside]])


# ----------------------------------------------------------------------------------------------
# Ray casting (Open3D)


def _side_mesh(block: np.ndarray, g: _Grid) -> tuple[np.ndarray, np.ndarray]:
    """The sides of the blocking cells extruded to [0, 1] m: one box per horizontal run of cells
    (its four side faces; rays travel at z = 0.5, so tops and bottoms are never met)."""
    b = np.pad(block.astype(np.int8), ((0, 0), (1, 1)))
    d = np.diff(b, axis=1)
    r_start, c_start = np.nonzero(d == 1)
    r_end, c_end = np.nonzero(d == -1)  # same row order (row-major), one end per start
    if len(r_start) == 0:
        return np.zeros((0, 3), np.float32), np.zeros((0, 3), np.uint32)
    x0 = g.ox + c_start * g.res
    x1 = g.ox + c_end * g.res
    y0 = g.oy + r_start * g.res
    y1 = y0 + g.res
    n = len(x0)
    corners = np.stack(
        [
            np.column_stack([x0, y0]),
            np.column_stack([x1, y0]),
            np.column_stack([x1, y1]),
            np.column_stack([x0, y1]),
        ],
        axis=1,
    )  # (n, 4, 2)
    v = np.zeros((n, 8, 3))
    v[:, :4, :2] = corners
    v[:, 4:, :2] = corners
    v[:, 4:, 2] = 1.0
    quad = np.array([[0, 1, 5], [0, 5, 4], [1, 2, 6], [1, 6, 5], [2, 3, 7], [2, 7, 6], [3, 0, 4], [3, 4, 7]])
    f = quad[None, :, :] + 8 * np.arange(n)[:, None, None]
    return v.reshape(-1, 3).astype(np.float32), f.reshape(-1, 3).astype(np.uint32)


class _RayCaster:
    """Horizontal rays against the blocking cells (Open3D ``RaycastingScene``)."""

    def __init__(self, block: np.ndarray, g: _Grid) -> None:
        import open3d as o3d

        self._o3d = o3d
        v, f = _side_mesh(block, g)
        self.scene: Any = None
        if len(f):
            self.scene = o3d.t.geometry.RaycastingScene()
            self.scene.add_triangles(o3d.core.Tensor.from_numpy(v), o3d.core.Tensor.from_numpy(f))

    def free_segments(self, origins: np.ndarray, targets: np.ndarray) -> np.ndarray:
        """(N,) bool: the segment from each origin to its target meets no blocking cell."""
        n = len(origins)
        if n == 0 or self.scene is None:
            return np.ones(n, bool)
        d = targets - origins
        length = np.hypot(d[:, 0], d[:, 1])
        out = np.empty(n, bool)
        for a in range(0, n, RAY_CHUNK):
            b = min(n, a + RAY_CHUNK)
            rays = np.zeros((b - a, 6), np.float32)
            rays[:, :2] = origins[a:b]
            rays[:, 2] = 0.5
            rays[:, 3:5] = d[a:b] / np.maximum(length[a:b], 1e-12)[:, None]
            t_hit = self.scene.cast_rays(self._o3d.core.Tensor.from_numpy(rays))["t_hit"].numpy()
            out[a:b] = t_hit >= length[a:b] - 1e-4
        return out


# ----------------------------------------------------------------------------------------------
# Field of view: the best yaw of each candidate, by sorted bearings


class _Windows:
    """Weighted counts of bearings in a field-of-view window, for every candidate and yaw.

    The visible pairs are sorted by (candidate, bearing) once; the window of a candidate and yaw is
    a range of that order (two where it wraps past 0), so a weighted count is a difference of a
    cumulative sum — the weights (1, or 0 for samples already covered) change without a re-sort."""

    def __init__(
        self, cand: np.ndarray, bearing: np.ndarray, n_cand: int, yaws: np.ndarray, hfov: float
    ) -> None:
        key = cand * _BEARING_ROW + bearing
        self.order = np.argsort(key, kind="stable")
        skey = key[self.order]
        self.n_yaws = len(yaws)
        rows = np.arange(n_cand, dtype=np.float64) * _BEARING_ROW
        self.start = np.searchsorted(skey, rows, "left")
        self.end = np.searchsorted(skey, rows + 2 * math.pi, "right")
        two_pi = 2 * math.pi
        if hfov >= two_pi - 1e-9:
            pieces = [(np.arange(len(yaws)), np.zeros_like(yaws), np.full_like(yaws, two_pi))]
        else:
            lo, hi = yaws - hfov / 2, yaws + hfov / 2  # yaws in [0, 2π)
            below, above = np.flatnonzero(lo < 0), np.flatnonzero(hi > two_pi)
            pieces = [
                (np.arange(len(yaws)), np.clip(lo, 0, two_pi), np.clip(hi, 0, two_pi)),
                (below, lo[below] + two_pi, np.full(len(below), two_pi)),  # the part that wrapped below 0
                (above, np.zeros(len(above)), hi[above] - two_pi),  # … above 2π
            ]
        self.bounds = [
            (
                cols,
                np.searchsorted(skey, (rows[:, None] + a[None, :]).ravel(), "left").reshape(n_cand, -1),
                np.searchsorted(skey, (rows[:, None] + b[None, :]).ravel(), "right").reshape(n_cand, -1),
            )
            for cols, a, b in pieces
            if len(cols)
        ]

    def pairs_of(self, k: int) -> np.ndarray:
        """Indices of candidate ``k``'s pairs."""
        return self.order[self.start[k] : self.end[k]]

    def counts_of(self, k: int, weights: np.ndarray) -> np.ndarray:
        """(J,) :meth:`counts` of candidate ``k`` alone (its pairs only)."""
        a = self.start[k]
        cw = np.concatenate([[0.0], np.cumsum(weights[self.order[a : self.end[k]]], dtype=np.float64)])
        total = np.zeros(self.n_yaws)
        for cols, lo, hi in self.bounds:
            total[cols] += cw[hi[k] - a] - cw[lo[k] - a]
        return total

    def counts(self, weights: np.ndarray) -> np.ndarray:
        """(K, J) the summed weights (one per pair) in each candidate's window at each yaw."""
        cw = np.concatenate([[0.0], np.cumsum(weights[self.order], dtype=np.float64)])
        total = np.zeros((len(self.start), self.n_yaws))
        for cols, lo, hi in self.bounds:
            total[:, cols] += cw[hi] - cw[lo]
        return total


def _in_view(bearing: np.ndarray, yaw: float, hfov: float) -> np.ndarray:
    if hfov >= 2 * math.pi - 1e-9:
        return np.ones(bearing.shape, bool)
    diff = (bearing - yaw + math.pi) % (2 * math.pi) - math.pi
    inside: np.ndarray = np.abs(diff) <= hfov / 2 + 1e-9
    return inside


# ----------------------------------------------------------------------------------------------


@dataclass
class _RegionRays:
    region_id: str
    samples: np.ndarray
    cand: np.ndarray
    """(P,) candidate index of each visible pair."""
    sample: np.ndarray
    """(P,) sample index (within the region) of each visible pair."""
    bearing: np.ndarray
    """(P,) bearing from the candidate to the sample, [0, 2π)."""
    n_candidates: int


def compute_viewpoints(
    occupancy: OccupancyMap,
    regions: Sequence[tuple[str, Polygon]],
    params: ViewpointParams | None = None,
    *,
    robot_xy: np.ndarray | Sequence[Sequence[float]] | None = None,
    see_through: Sequence[BaseGeometry] = (),
) -> ViewpointResult:
    """The best viewpoints of each region and a greedy cover of all of them (module docstring).

    ``occupancy``: an ``OccupancyMap`` (``data`` −1/0/100, ``resolution``, ``origin_xy``);
    ``regions``: (id, polygon) in map metres; ``robot_xy``: positions the robot drove (its
    waypoints), which pick the reachable components; ``see_through``: footprints the camera sees
    over (the tracked tabletops; used when ``params.see_over_tables``)."""
    p = params if params is not None else ViewpointParams()
    g = _grid(occupancy)
    reach, notes = reachable_cells(
        occupancy, p.robot_radius, None if robot_xy is None else np.asarray(robot_xy, float)
    )
    cands = candidate_positions(occupancy, reach, p.grid_step)
    polys = [poly for _rid, poly in regions]
    if p.outside_regions and polys and len(cands):
        # (a buffer's arcs are inscribed polygons: grown by a few mm more, it keeps the full radius)
        keep_out = shapely.union_all(polys).buffer(p.robot_radius + 0.005)
        cands = cands[~shapely.contains_xy(keep_out, cands[:, 0], cands[:, 1])]
    block = blocking_cells(occupancy, see_through if p.see_over_tables else ())
    caster = _RayCaster(block, g)
    hfov = math.radians(p.hfov_deg)
    yaws = np.arange(0.0, 2 * math.pi - 1e-9, math.radians(p.yaw_step_deg))

    per_region: list[_RegionRays] = []
    n_rays = 0
    for rid, poly in regions:
        samples = region_samples(poly, p.sample_step)
        reach_of = poly.buffer(p.camera_range + 0.01)  # a little more than the range: the pairs' own
        near = np.flatnonzero(shapely.contains_xy(reach_of, cands[:, 0], cands[:, 1]))  # distances decide
        if len(near) * len(samples) + n_rays > MAX_RAYS:
            raise HcvizError(
                f"viewpoints: region {rid}: more than {MAX_RAYS} rays; raise viewpoints.grid_step "
                f"({p.grid_step:g}) or viewpoints.sample_step ({p.sample_step:g})"
            )
        ci = np.repeat(near, len(samples))
        si = np.tile(np.arange(len(samples)), len(near))
        d = samples[si] - cands[ci]
        dist = np.hypot(d[:, 0], d[:, 1])
        keep = (dist <= p.camera_range) & (dist >= p.min_range)
        ci, si, d = ci[keep], si[keep], d[keep]
        n_rays += len(ci)
        vis = caster.free_segments(cands[ci], samples[si])
        ci, si, d = ci[vis], si[vis], d[vis]
        bearing = np.mod(np.arctan2(d[:, 1], d[:, 0]), 2 * math.pi)
        per_region.append(_RegionRays(str(rid), samples, ci, si, bearing, len(near)))

    results = [_best_of_region(rr, cands, yaws, hfov, p) for rr in per_region]
    cover, covered = _greedy_cover(per_region, cands, yaws, hfov, p)
    for rr, res in zip(per_region, results):
        if not res.best:
            notes.append(f"region {rr.region_id}: no reachable pose sees it")
    return ViewpointResult(
        regions=results,
        cover=cover,
        covered_fraction=covered,
        reachable=reach,
        candidates=cands,
        rays=n_rays,
        params=p,
        notes=notes,
    )


def _best_of_region(
    rr: _RegionRays, cands: np.ndarray, yaws: np.ndarray, hfov: float, p: ViewpointParams
) -> RegionViewpoints:
    n_s = len(rr.samples)
    coverable = len(np.unique(rr.sample)) / n_s if n_s else 0.0
    scores = np.zeros(len(cands))
    if len(rr.cand) == 0:
        return RegionViewpoints(rr.region_id, rr.samples, [], coverable, rr.n_candidates, scores)
    used, local = np.unique(rr.cand, return_inverse=True)
    win = _Windows(local, rr.bearing, len(used), yaws, hfov)
    counts = win.counts(np.ones(len(local)))
    best_j = np.argmax(counts, axis=1)
    score = counts[np.arange(len(used)), best_j] / n_s
    scores[used] = score
    centre = np.asarray(rr.samples.mean(axis=0))
    dist = np.hypot(*(cands[used] - centre).T)
    order = np.lexsort((dist, -np.round(score, 9)))
    chosen: list[Viewpoint] = []
    for k in order:
        if score[k] <= 0 or len(chosen) >= p.per_region:
            break
        x, y = cands[used[k]]
        if any(math.hypot(x - v.x, y - v.y) < p.min_separation for v in chosen):
            continue
        yaw = float(yaws[best_j[k]])
        mine = win.pairs_of(int(k))
        seen = np.unique(rr.sample[mine][_in_view(rr.bearing[mine], yaw, hfov)])
        chosen.append(Viewpoint(float(x), float(y), _wrap(yaw), len(seen) / n_s))
    return RegionViewpoints(rr.region_id, rr.samples, chosen, coverable, rr.n_candidates, scores)


def _greedy_cover(
    per_region: Sequence[_RegionRays], cands: np.ndarray, yaws: np.ndarray, hfov: float, p: ViewpointParams
) -> tuple[list[CoverPose], dict[str, float]]:
    sizes = np.array([len(r.samples) for r in per_region], np.int64)
    offset = np.concatenate([[0], np.cumsum(sizes)])
    if not per_region or len(cands) == 0:
        return [], {r.region_id: 0.0 for r in per_region}
    cand = np.concatenate([r.cand for r in per_region])
    sample = np.concatenate([r.sample + offset[i] for i, r in enumerate(per_region)])
    bearing = np.concatenate([r.bearing for r in per_region])
    region_of = np.repeat(np.arange(len(per_region)), sizes)
    covered = np.zeros(int(offset[-1]), bool)
    coverable = np.zeros(int(offset[-1]), bool)
    coverable[sample] = True
    need = np.array(
        [
            math.ceil(p.cover_fraction * coverable[offset[i] : offset[i + 1]].sum() - 1e-9)
            for i in range(len(sizes))
        ]
    )
    cover: list[CoverPose] = []
    if len(cand):
        used, local = np.unique(cand, return_inverse=True)
        win = _Windows(local, bearing, len(used), yaws, hfov)

        def weights() -> tuple[np.ndarray, bool]:
            have = np.bincount(region_of[covered], minlength=len(sizes))
            open_regions = have < need
            return (~covered[sample] & open_regions[region_of[sample]]).astype(np.float64), bool(
                open_regions.any()
            )

        w, still_open = weights()
        # lazy greedy: a candidate's gain only falls as the cover grows (coverage is submodular), so
        # its last computed gain bounds it; only the candidate on top is re-counted
        bound = win.counts(w).max(axis=1)
        fresh = np.ones(len(used), bool)
        recounts = 0
        while still_open:
            k = int(np.argmax(bound))
            if bound[k] <= 0:
                break
            if not fresh[k]:
                if recounts >= LAZY_RECOUNTS:  # many bounds went stale at once: recount all, vectorised
                    bound = win.counts(w).max(axis=1)
                    fresh[:] = True
                else:
                    bound[k] = win.counts_of(k, w).max()
                    fresh[k] = True
                    recounts += 1
                continue
            gains = win.counts_of(k, w)
            j = int(np.argmax(gains))
            yaw = float(yaws[j])
            mine = win.pairs_of(k)
            seen = np.unique(sample[mine][_in_view(bearing[mine], yaw, hfov)])
            covered[seen] = True
            regions_seen = np.bincount(region_of[seen], minlength=len(sizes))
            sees = {
                r.region_id: int(regions_seen[i]) / int(sizes[i])
                for i, r in enumerate(per_region)
                if regions_seen[i]
            }
            x, y = cands[used[k]]
            cover.append(CoverPose(float(x), float(y), _wrap(yaw), sees, int(round(gains[j]))))
            w, still_open = weights()
            fresh[:] = False
            recounts = 0
    fractions = {
        r.region_id: float(covered[offset[i] : offset[i + 1]].mean()) if sizes[i] else 0.0
        for i, r in enumerate(per_region)
    }
    return cover, fractions


def _wrap(yaw: float) -> float:
    """An angle in (-π, π]."""
    a = (yaw + math.pi) % (2 * math.pi) - math.pi
    return math.pi if a == -math.pi else a


def viewpoints_for_reasoning(
    occupancy: OccupancyMap,
    reasoning: ReasoningResult,
    params: ViewpointParams | None = None,
    *,
    robot_xy: np.ndarray | Sequence[Sequence[float]] | None = None,
) -> ViewpointResult:
    """:func:`compute_viewpoints` for a reasoning result's final regions, seeing over its tracked
    tables."""
    regions = [(str(r.id), r.polygon) for r in reasoning.regions]
    tables = [t.polygon for t in getattr(reasoning, "tables", ())]
    return compute_viewpoints(occupancy, regions, params, robot_xy=robot_xy, see_through=tables)


def viewpoint_lines(result: ViewpointResult, ids: Mapping[str, str] | None = None) -> list[str]:
    """The result as text lines (``hcviz viewpoints``): each region's best poses, then the cover."""
    lines = []
    for r in result.regions:
        name = (ids or {}).get(r.region_id, r.region_id)
        best = ", ".join(
            f"({v.x:.2f}, {v.y:.2f}) yaw {math.degrees(v.yaw):.0f}° sees {100 * v.visible_fraction:.0f}%"
            for v in r.best
        )
        lines.append(
            f"{name}: {best or 'no reachable pose sees it'} "
            f"[{len(r.samples)} samples, {100 * r.coverable_fraction:.0f}% visible from some pose]"
        )
    lines.append(f"greedy cover: {len(result.cover)} poses")
    for i, c in enumerate(result.cover, 1):
        sees = ", ".join(f"{k} {100 * v:.0f}%" for k, v in sorted(c.sees.items(), key=lambda kv: -kv[1]))
        lines.append(f"  {i}. ({c.x:.2f}, {c.y:.2f}) yaw {math.degrees(c.yaw):.0f}°: {sees}")
    if result.covered_fraction:
        worst = min(result.covered_fraction.items(), key=lambda kv: kv[1])
        lines.append(f"  the least covered region: {worst[0]} {100 * worst[1]:.0f}% of its area")
    return lines
