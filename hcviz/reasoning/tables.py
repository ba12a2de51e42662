"""Tabletops: the paper's table rules and the tracking of tables over time (Algorithm 1, step 2)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely
from shapely.geometry import Polygon

from hcviz.observations import ObservationBatch
from hcviz.params import TableRules
from hcviz.reasoning._geom import (
    batch_polygons,
    hull_of_points,
    kind_mask,
    ragged_bounds,
    row_of_vertex,
    take,
)


def filter_tabletops(candidates: ObservationBatch, rules: TableRules) -> ObservationBatch:
    """The candidates that satisfy the table rules (vectorised).

    Keeps rows of kind ``tabletop`` with ``angle_deg <= max_normal_angle_deg``,
    ``min_height <= z <= max_height`` and ``area >= min_area``. Other kinds are dropped.
    """
    if len(candidates) == 0:
        return candidates
    z = candidates.xyz[:, 2]
    mask = (
        kind_mask(candidates, "tabletop")
        & (candidates.angle_deg <= rules.max_normal_angle_deg)
        & (z >= rules.min_height)
        & (z <= rules.max_height)
        & (candidates.area >= rules.min_area)
    )
    return take(candidates, mask)


@dataclass(frozen=True)
class TrackedTable:
    """A table tracked over many tabletop observations."""

    id: int
    polygon: Polygon
    """Convex hull of the union of the members' polygons (map frame, m)."""
    height: float
    """Mean height of the members (m)."""
    n_obs: int
    first_seen: float
    last_seen: float
    members: tuple[int, ...]
    """Row indices into the tabletop batch given to :func:`track_tables`, in time order."""

    @property
    def centroid(self) -> tuple[float, float]:
        c = self.polygon.centroid
        return (float(c.x), float(c.y))


def _hull(points: np.ndarray) -> Polygon:
    h = hull_of_points(points)
    shapely.prepare(h)
    return h


def _rule(hull_a: Polygon, cen_a: np.ndarray, polys_b: np.ndarray, cen_b: np.ndarray,
          bbox_b: np.ndarray | None = None) -> np.ndarray:
    """The merge rule between one polygon and many: either centroid inside (or on) the other polygon.

    ``bbox_b`` (N, 4: xmin, ymin, xmax, ymax), when given, skips the exact tests for polygons whose
    box misses ``hull_a``'s box (both halves of the rule need the boxes to meet).
    """
    out = np.zeros(len(polys_b), bool)
    if bbox_b is None:
        cand = np.arange(len(polys_b))
    else:
        x0, y0, x1, y1 = shapely.bounds(hull_a)
        cand = np.flatnonzero((bbox_b[:, 0] <= x1) & (bbox_b[:, 2] >= x0) & (bbox_b[:, 1] <= y1) & (bbox_b[:, 3] >= y0))
    if len(cand):
        cb = cen_b[cand]
        out[cand] = shapely.intersects_xy(hull_a, cb[:, 0], cb[:, 1]) | shapely.intersects_xy(polys_b[cand], cen_a[0], cen_a[1])
    return out


def track_tables(tabletops: ObservationBatch, *, warnings: list[str] | None = None) -> list[TrackedTable]:
    """Track tables over the tabletop observations (the paper's merge rule, Algorithm 1 step 2).

    Rule: an observation joins a tracked table when the observation's centroid lies inside (or on)
    the table's polygon, or the table's centroid lies inside the observation's polygon. Joining
    replaces the table's polygon by the convex hull of the union and its height by the mean of its
    members' heights. After each merge, tables are re-checked against each other by the same rule
    (either table's centroid inside the other's polygon) and merged until none applies; an
    observation that satisfies the rule with several tables joins them all into one.

    Observations are taken in time order: the earliest one that joins no table starts a new
    table. Instead of one observation at a time, each round tests every still-unassigned
    observation against the tables that grew in the last round (one vectorised call per table),
    so the result is the fixed point of time-ordered processing with re-checking: no unassigned
    observation and no pair of tables satisfies the rule any more. An observation is judged against
    the table as grown by all its members, also later ones, which makes the result insensitive to
    small changes of order (an early observation that the table's later growth covers would have
    started its own table, and the re-check would have merged that table back in).

    Observations whose polygon is degenerate (fewer than three non-collinear vertices) are skipped,
    with a message appended to ``warnings`` when it is given. Table ids follow first sighting;
    ``members`` are row indices into ``tabletops``.
    """
    n = len(tabletops)
    if n == 0:
        return []
    polys, ok, cen_all = batch_polygons(tabletops)
    if not ok.all() and warnings is not None:
        warnings.append(f"{int((~ok).sum())} tabletop observation(s) with a degenerate polygon skipped")
    valid = np.flatnonzero(ok)
    if len(valid) == 0:
        return []
    order = valid[np.argsort(tabletops.t[valid], kind="stable")]
    m = len(order)
    p = polys[order]
    cen = cen_all[order]
    bbox = ragged_bounds(tabletops.poly_coords, tabletops.poly_offsets)[order]
    # vertices of each observation, by position in 'order'
    pos_of_row = np.full(n, -1, np.int64)
    pos_of_row[order] = np.arange(m)
    vpos = pos_of_row[row_of_vertex(tabletops.poly_offsets)]
    keep = vpos >= 0
    vpos, vcoords = vpos[keep], tabletops.poly_coords[keep]

    owner = np.full(m, -1, np.int64)  # track key per observation (resolved through 'parent')
    parent: list[int] = []
    hull: dict[int, Polygon] = {}
    tcen: dict[int, np.ndarray] = {}

    def find(a: int) -> int:
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    def set_hull(k: int, h: Polygon) -> bool:
        """Store a track's hull; True when it changed."""
        old = hull.get(k)
        hull[k] = h
        c = h.centroid
        tcen[k] = np.array([c.x, c.y])
        return old is None or not h.equals_exact(old, 0.0)

    def merge(keys: list[int]) -> int:
        """Merge tracks; returns the surviving key."""
        root = min(keys)
        pts = [shapely.get_coordinates(hull[k]) for k in keys]
        for k in keys:
            if k != root:
                parent[k] = root
                del hull[k], tcen[k]
        set_hull(root, _hull(np.concatenate(pts)))
        return root

    nxt = 0
    isnew = np.zeros(m, bool)
    while True:
        while nxt < m and owner[nxt] >= 0:
            nxt += 1
        if nxt >= m:
            break
        seed = len(parent)
        parent.append(seed)
        owner[nxt] = seed
        set_hull(seed, _hull(vcoords[vpos == nxt]))
        frontier = {seed}
        while frontier:
            un = np.flatnonzero(owner < 0)
            grown: set[int] = set()
            if len(un):
                keys = sorted(frontier)
                pu, cu, bu = p[un], cen[un], bbox[un]
                hits = np.stack([_rule(hull[k], tcen[k], pu, cu, bu) for k in keys])
                nhit = hits.sum(axis=0)
                for j in np.flatnonzero(nhit > 1):  # an observation bridging tracks merges them
                    ks = sorted({find(keys[i]) for i in np.flatnonzero(hits[:, j])})
                    if len(ks) > 1:
                        grown.add(merge(ks))
                for i, k in enumerate(keys):
                    sel = un[hits[i]]
                    if len(sel) == 0:
                        continue
                    r = find(k)
                    owner[sel] = r
                    isnew[:] = False
                    isnew[sel] = True
                    pts = np.concatenate([shapely.get_coordinates(hull[r]), vcoords[isnew[vpos]]])
                    if set_hull(r, _hull(pts)):
                        grown.add(r)
            # re-check the grown tracks against all tracks
            todo = sorted(grown)
            while todo:
                k = todo.pop()
                if k not in hull or len(hull) < 2:
                    continue
                others = [o for o in hull if o != k]
                hit = _rule(hull[k], tcen[k], np.array([hull[o] for o in others], dtype=object),
                            np.array([tcen[o] for o in others]))
                if hit.any():
                    r = merge([k, *(others[i] for i in np.flatnonzero(hit))])
                    grown = {find(g) for g in grown} | {r}
                    todo = sorted({find(g) for g in todo} | {r})
            frontier = {find(g) for g in grown}

    keys, inv = np.unique(owner, return_inverse=True)
    roots = np.array([find(int(k)) for k in keys], dtype=np.int64)[inv]
    z, t = tabletops.xyz[order, 2], tabletops.t[order]
    first_pos = {r: int(np.argmax(roots == r)) for r in hull}
    tables: list[TrackedTable] = []
    for new_id, r in enumerate(sorted(hull, key=first_pos.__getitem__)):
        pos = np.flatnonzero(roots == r)
        tables.append(TrackedTable(
            id=new_id, polygon=hull[r], height=float(z[pos].mean()), n_obs=int(len(pos)),
            first_seen=float(t[pos].min()), last_seen=float(t[pos].max()),
            members=tuple(order[pos].tolist()),
        ))
    return tables
