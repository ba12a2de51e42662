"""Vectorised helpers shared by the reasoning modules (no per-row Python loops)."""

from __future__ import annotations

from typing import cast

import numpy as np
import shapely
from shapely.geometry import Polygon

from hcviz.observations import ObservationBatch

MIN_AREA = 1e-9
"""Polygons with less area than this (m²) are degenerate."""
DEGENERATE_PAD = 0.05
"""A degenerate chair footprint (a point or a line) is buffered by this much (m) to become a region."""


def take(batch: ObservationBatch, idx: np.ndarray) -> ObservationBatch:
    """Rows ``idx`` (int array or bool mask) of ``batch``."""
    return batch.select(idx)


def kind_mask(batch: ObservationBatch, kind: str) -> np.ndarray:
    """Boolean mask of the rows of one kind."""
    if len(batch) == 0:
        return np.zeros(0, bool)
    return np.asarray(batch.kind == kind, dtype=bool)


def row_of_vertex(offsets: np.ndarray) -> np.ndarray:
    """For a ragged offsets array, the row index of every coordinate."""
    lengths = np.diff(offsets)
    return np.repeat(np.arange(len(lengths), dtype=np.int64), lengths)


def concat_ranges(starts: np.ndarray, stops: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The ranges ``starts[i]:stops[i]`` concatenated and, for each element, its range ``i``."""
    lens = stops - starts
    which = np.repeat(np.arange(len(starts)), lens)
    csum = np.cumsum(lens)
    total = int(csum[-1]) if len(csum) else 0
    typed: np.ndarray = np.repeat(starts - (csum - lens), lens) + np.arange(total)
    return typed, which


def hulls_of_groups(coords: np.ndarray, group: np.ndarray, n_groups: int) -> np.ndarray:
    """Convex hull of the points of each group (``group[i]`` is point i's group, 0..n_groups-1).

    Returns an object array of length ``n_groups``: Polygon, LineString, Point or an empty
    Polygon (a group with no points).
    """
    out = np.empty(n_groups, dtype=object)
    if n_groups == 0:
        return out
    out[:] = shapely.Polygon()
    if len(coords) == 0:
        return out
    order = np.argsort(group, kind="stable")
    g, c = group[order], coords[order]
    present, counts = np.unique(g, return_counts=True)
    single = present[counts == 1]
    if len(single):  # a linestring needs two points: repeat the lone one
        extra = np.isin(g, single)
        g = np.concatenate([g, g[extra]])
        c = np.concatenate([c, c[extra]])
        o = np.argsort(g, kind="stable")
        g, c = g[o], c[o]
    lines = shapely.linestrings(c, indices=np.searchsorted(present, g))
    out[present] = shapely.convex_hull(lines)
    return out


def hull_of_points(points: np.ndarray) -> shapely.Geometry:
    """Convex hull of an (N, 2) point array (one geometry)."""
    if len(points) == 1:
        points = np.concatenate([points, points])
    return cast(shapely.Geometry, shapely.convex_hull(shapely.linestrings(points)))  # one in, one out


def ragged_bounds(coords: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """(N, 4) xmin, ymin, xmax, ymax of each ragged row (NaN for rows without vertices)."""
    n = len(offsets) - 1
    out = np.full((n, 4), np.nan)
    nonempty = np.flatnonzero(np.diff(offsets) > 0)
    if len(nonempty):
        s = offsets[nonempty]
        x, y = coords[:, 0], coords[:, 1]
        # rows are contiguous and in order, so reduceat over the non-empty starts is exact
        out[nonempty] = np.column_stack(
            [
                np.minimum.reduceat(x, s),
                np.minimum.reduceat(y, s),
                np.maximum.reduceat(x, s),
                np.maximum.reduceat(y, s),
            ]
        )
    return out


def ragged_area_centroid(coords: np.ndarray, offsets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Signed shoelace area and area centroid of each ragged polygon ring (open or closed)."""
    n = len(offsets) - 1
    if n == 0:
        return np.zeros(0), np.zeros((0, 2))
    lengths = np.diff(offsets)
    idx = np.arange(len(coords))
    nxt = idx + 1
    last = offsets[1:][lengths > 0] - 1
    nxt[last] = offsets[:-1][lengths > 0]
    x, y = coords[:, 0], coords[:, 1]
    cross = x * y[nxt] - x[nxt] * y
    row = row_of_vertex(offsets)
    area2 = np.bincount(row, cross, minlength=n)
    sx = np.bincount(row, (x + x[nxt]) * cross, minlength=n)
    sy = np.bincount(row, (y + y[nxt]) * cross, minlength=n)
    with np.errstate(invalid="ignore", divide="ignore"):
        cen = np.column_stack([sx, sy]) / (3.0 * area2[:, None])
    return area2 / 2.0, cen


def points_in_rings(
    px: float | np.ndarray, py: float | np.ndarray, coords: np.ndarray, lengths: np.ndarray
) -> np.ndarray:
    """Whether the point (px, py) lies inside each ragged ring (even-odd rule), vectorised.

    ``coords`` are the rings' vertices concatenated, ``lengths`` their counts; open or closed rings.
    ``px``, ``py``: one point for every ring, or one point per ring (arrays as long as ``lengths``).
    A point exactly on an edge may go either way.
    """
    n = len(lengths)
    if n == 0:
        return np.zeros(0, bool)
    offsets = np.zeros(n + 1, np.int64)
    np.cumsum(lengths, out=offsets[1:])
    idx = np.arange(len(coords))
    nxt = idx + 1
    nonempty = lengths > 0
    nxt[offsets[1:][nonempty] - 1] = offsets[:-1][nonempty]
    x1, y1 = coords[:, 0], coords[:, 1]
    x2, y2 = x1[nxt], y1[nxt]
    if np.ndim(px):  # a point per ring: each vertex gets its ring's point (the same arithmetic)
        px, py = np.repeat(px, lengths), np.repeat(py, lengths)
    straddle = (y1 > py) != (y2 > py)
    with np.errstate(invalid="ignore", divide="ignore"):
        xcross = x1 + (py - y1) * (x2 - x1) / (y2 - y1)
    crossing = straddle & (px < xcross)
    counts = np.bincount(row_of_vertex(offsets), crossing, minlength=n)
    typed: np.ndarray = (counts.astype(np.int64) % 2) == 1
    return typed


def batch_polygons(batch: ObservationBatch) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Each row's polygon (shapely array), a mask of the usable ones and their area centroids.

    A row is degenerate when it has fewer than three vertices or (next to) zero area; its entry is
    an empty Polygon. Rows are taken as given (perception stores convex rings).
    """
    n = len(batch)
    out = np.empty(n, dtype=object)
    if n == 0:
        return out, np.zeros(0, bool), np.zeros((0, 2))
    out[:] = shapely.Polygon()
    area, cen = ragged_area_centroid(batch.poly_coords, batch.poly_offsets)
    ok = (np.diff(batch.poly_offsets) >= 3) & (np.abs(area) > MIN_AREA)
    rows = np.flatnonzero(ok)
    if len(rows):
        vrow = row_of_vertex(batch.poly_offsets)
        vmask = ok[vrow]
        ring_idx = np.searchsorted(rows, vrow[vmask])
        out[rows] = shapely.polygons(shapely.linearrings(batch.poly_coords[vmask], indices=ring_idx))
    return out, ok, cen


def as_region_polygon(geom: shapely.Geometry, pad: float = DEGENERATE_PAD) -> Polygon:
    """A proper Polygon from any hull: degenerate ones (point, line, zero area) are buffered by ``pad``."""
    if isinstance(geom, Polygon) and not geom.is_empty and geom.area > MIN_AREA:
        return geom
    return cast(Polygon, shapely.convex_hull(shapely.buffer(geom, pad)))  # a buffer by pad > 0 is 2-D


def scale_about_centroids(
    geoms: np.ndarray, factor: float, centroids: np.ndarray | None = None
) -> np.ndarray:
    """Scale each geometry by ``factor`` about its own centroid (vectorised shapely.affinity.scale).
    ``centroids``: the geometries' centroids when the caller already has them ((N, 2))."""
    if len(geoms) == 0:
        return geoms
    if centroids is None:
        centroids = shapely.get_coordinates(shapely.centroid(geoms))
    counts = shapely.get_num_coordinates(geoms)
    c = np.repeat(centroids, counts, axis=0)
    coords = shapely.get_coordinates(geoms)
    scaled = c + (coords - c) * factor
    if (
        (counts >= 4).all()
        and (shapely.get_type_id(geoms) == shapely.GeometryType.POLYGON).all()
        and (shapely.get_num_interior_rings(geoms) == 0).all()
    ):
        # plain polygons (every region footprint): built from the scaled rings at once, the same
        # coordinates as a copy with them set, at a fraction of set_coordinates' cost
        ring = np.repeat(np.arange(len(geoms)), counts)
        return cast(np.ndarray, shapely.polygons(shapely.linearrings(scaled, indices=ring)))
    return shapely.set_coordinates(shapely.transform(geoms, lambda x: x), scaled)
