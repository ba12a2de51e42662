"""Tabletops: the paper's table rules and the tracking of tables over time (Algorithm 1, step 2)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple, cast

import numpy as np
import shapely
from scipy.spatial import cKDTree
from shapely.geometry import Polygon

from hcviz.observations import ObservationBatch
from hcviz.params import TableRules
from hcviz.reasoning._geom import (
    MIN_AREA,
    hull_of_points,
    kind_mask,
    points_in_rings,
    ragged_area_centroid,
    ragged_bounds,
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
    members: np.ndarray
    """Row indices (int64, read-only) into the tabletop batch given to :func:`track_tables`, in
    time order."""

    @property
    def centroid(self) -> tuple[float, float]:
        c = self.polygon.centroid
        return (float(c.x), float(c.y))


def table_hull(points: np.ndarray) -> Polygon:
    h = cast(Polygon, hull_of_points(points))  # tabletop vertices: a hull with an area
    shapely.prepare(h)
    return h


def _rule(hull_a: Polygon, cen_a: np.ndarray, polys_b: np.ndarray, cen_b: np.ndarray) -> np.ndarray:
    """The merge rule between one track and other tracks: either centroid inside (or on) the other's polygon."""
    return shapely.intersects_xy(hull_a, cen_b[:, 0], cen_b[:, 1]) | shapely.intersects_xy(
        polys_b, cen_a[0], cen_a[1]
    )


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
    rows = TableRows.of(tabletops)
    if not rows.ok.all() and warnings is not None:
        warnings.append(f"{int((~rows.ok).sum())} tabletop observation(s) with a degenerate polygon skipped")
    return [
        TrackedTable(
            id=i,
            polygon=tr.polygon,
            height=tr.height,
            n_obs=len(tr.members),
            first_seen=tr.first_seen,
            last_seen=tr.last_seen,
            members=tr.members,
        )
        for i, tr in enumerate(track_rows(rows, np.flatnonzero(rows.ok)))
    ]


class TableRows(NamedTuple):
    """Per-row geometry of a tabletop batch, computed once (each row's values depend on that row
    alone, so a subset's are the whole batch's rows)."""

    coords: np.ndarray
    """The batch's ``poly_coords``."""
    start: np.ndarray
    """Each row's first vertex in ``coords``."""
    length: np.ndarray
    """Each row's vertex count."""
    t: np.ndarray
    z: np.ndarray
    cen: np.ndarray
    """(N, 2) area centroids."""
    box: np.ndarray
    """(N, 4) bounds."""
    ok: np.ndarray
    """Rows with a usable polygon (three vertices or more, an area)."""

    @classmethod
    def of(cls, tabletops: ObservationBatch) -> TableRows:
        """The rows of ``tabletops``."""
        off = tabletops.poly_offsets
        lengths = np.diff(off)
        area, cen = ragged_area_centroid(tabletops.poly_coords, off)
        z = tabletops.xyz[:, 2] if len(tabletops) else np.zeros(0)
        return cls(
            coords=tabletops.poly_coords,
            start=off[:-1],
            length=lengths,
            t=tabletops.t,
            z=z,
            cen=cen,
            box=ragged_bounds(tabletops.poly_coords, off),
            ok=(lengths >= 3) & (np.abs(area) > MIN_AREA),
        )


class Track(NamedTuple):
    """One tracked table of :func:`track_rows`."""

    polygon: Polygon
    members: np.ndarray
    """Row indices, in time order."""
    height: float
    first_seen: float
    last_seen: float


_SCAN = 256
"""Positions looked at per step when searching the next unassigned observation."""


def track_rows(table_rows: TableRows, rows: np.ndarray) -> list[Track]:
    """:func:`track_tables` on ``rows`` (usable rows of ``table_rows``), tables by first sighting."""
    if len(rows) == 0:
        return []
    order = rows[np.argsort(table_rows.t[rows], kind="stable")]
    m = len(order)
    cen = table_rows.cen[order]
    box = table_rows.box[order]
    box_c = (box[:, :2] + box[:, 2:]) / 2
    box_r = float(np.hypot(box[:, 2] - box[:, 0], box[:, 3] - box[:, 1]).max()) / 2
    kd = cKDTree(box_c)
    # vertices of the observations, grouped by position in 'order'
    coords = table_rows.coords
    vstart = table_rows.start[order]
    vlen = table_rows.length[order]

    def vertices(pos: np.ndarray) -> np.ndarray:
        lens = vlen[pos]
        csum = np.cumsum(lens)
        idx = np.repeat(vstart[pos] - (csum - lens), lens) + np.arange(int(csum[-1]))
        typed: np.ndarray = coords[idx]
        return typed

    def joining(k: int) -> np.ndarray:
        """Unassigned observations that satisfy the rule with track k."""
        x0, y0, x1, y1 = tbox[k]
        cand: np.ndarray = np.asarray(
            kd.query_ball_point(
                ((x0 + x1) / 2, (y0 + y1) / 2), np.hypot(x1 - x0, y1 - y0) / 2 + box_r + 1e-9
            ),
            dtype=np.int64,
        )
        if len(cand) == 0:
            return cand
        cand.sort()  # in time order, whatever order the tree found them in
        b = box[cand]
        cand = cand[(owner[cand] < 0) & (b[:, 0] <= x1) & (b[:, 2] >= x0) & (b[:, 1] <= y1) & (b[:, 3] >= y0)]
        if len(cand) == 0:
            none_left: np.ndarray = cand
            return none_left
        tx, ty = tcen[k]
        hit = shapely.intersects_xy(hulls[k], cen[cand, 0], cen[cand, 1])
        hit |= points_in_rings(tx, ty, vertices(cand), vlen[cand])
        typed: np.ndarray = cand[hit]
        return typed

    owner = np.full(m, -1, np.int64)  # track per observation (resolve through 'parent')
    parent = np.arange(m, dtype=np.int64)
    alive = np.zeros(m, bool)
    hulls = np.empty(m, dtype=object)
    tcen = np.zeros((m, 2))
    tbox = np.zeros((m, 4))
    n_tracks = 0

    def find(a: int) -> int:
        root = a
        while parent[root] != root:
            root = int(parent[root])
        while parent[a] != root:
            parent[a], a = root, int(parent[a])
        return root

    def set_hull(k: int, pts: np.ndarray) -> None:
        h = table_hull(pts)
        hulls[k] = h
        c = h.centroid
        tcen[k] = (c.x, c.y)
        tbox[k] = h.bounds

    def merge(keys: list[int]) -> int:
        root = min(keys)
        pts = np.concatenate([shapely.get_coordinates(hulls[k]) for k in keys])
        for k in keys:
            if k != root:
                parent[k] = root
                alive[k] = False
        set_hull(root, pts)
        return root

    nxt = 0
    while True:
        while nxt < m:  # the next unassigned position, a chunk at a time
            free = np.flatnonzero(owner[nxt : nxt + _SCAN] < 0)
            if len(free):
                nxt += int(free[0])
                break
            nxt += _SCAN
        if nxt >= m:
            break
        seed = n_tracks
        n_tracks += 1
        alive[seed] = True
        owner[nxt] = seed
        set_hull(seed, vertices(np.array([nxt])))
        frontier = [seed]
        while frontier:
            grown: set[int] = set()
            # 1. unassigned observations that satisfy the rule with a track that changed
            found: list[tuple[int, np.ndarray]] = []
            for k in frontier:
                sel = joining(k)
                if len(sel):
                    found.append((k, sel))
            if len(found) > 1:  # an observation satisfying the rule with several tracks joins them
                allsel = np.concatenate([s for _, s in found])
                labels = np.concatenate([np.full(len(s), k) for k, s in found])
                uniq, counts = np.unique(allsel, return_counts=True)
                for j in uniq[counts > 1]:
                    ks = sorted({find(int(k)) for k in labels[allsel == j]})
                    if len(ks) > 1:
                        grown.add(merge(ks))
            for k, sel in found:
                r = find(k)
                sel = sel[owner[sel] < 0]
                if len(sel):
                    owner[sel] = r
                    set_hull(r, np.concatenate([shapely.get_coordinates(hulls[r]), vertices(sel)]))
                    grown.add(r)
            # 2. re-check the grown tracks against every other track, merging until none applies
            todo = sorted({find(g) for g in grown})
            while todo:
                k = find(todo.pop())
                x0, y0, x1, y1 = tbox[k]
                tb = tbox[:n_tracks]
                cand = np.flatnonzero(
                    alive[:n_tracks]
                    & (tb[:, 0] <= x1)
                    & (tb[:, 2] >= x0)
                    & (tb[:, 1] <= y1)
                    & (tb[:, 3] >= y0)
                )
                cand = cand[cand != k]
                if len(cand) == 0:
                    continue
                hit = cand[_rule(hulls[k], tcen[k], hulls[cand], tcen[cand])]
                if len(hit):
                    r = merge([k, *hit.tolist()])
                    grown.add(r)
                    todo.append(r)
            frontier = sorted({find(g) for g in grown})

    # resolve every observation's track to its root
    roots_of = parent[:n_tracks].copy()
    while True:
        nxt_roots = roots_of[roots_of]
        if np.array_equal(nxt_roots, roots_of):
            break
        roots_of = nxt_roots
    roots = roots_of[owner]
    z, t = table_rows.z[order], table_rows.t[order]
    by_root = np.argsort(roots, kind="stable")
    bounds = np.searchsorted(roots[by_root], np.arange(n_tracks + 1))
    live = np.flatnonzero(alive[:n_tracks])  # every observation's root is one of these
    t_by = t[by_root]
    # each live root's members are one run of 'by_root', the runs in root order: min and max
    # per run (exact in any grouping)
    first_seen = np.minimum.reduceat(t_by, bounds[live])
    last_seen = np.maximum.reduceat(t_by, bounds[live])
    by_first = np.argsort(by_root[bounds[live]], kind="stable")  # by the earliest member
    live = live[by_first]
    first_seen, last_seen = first_seen[by_first].tolist(), last_seen[by_first].tolist()
    lo, hi = bounds[live].tolist(), bounds[live + 1].tolist()
    members = order[by_root]
    members.flags.writeable = False  # shared by the tracks' views
    return [
        Track(
            polygon=hulls[r],
            members=members[a:b],
            height=float(z[by_root[a:b]].mean()),
            first_seen=f,
            last_seen=la,
        )
        for r, a, b, f, la in zip(live.tolist(), lo, hi, first_seen, last_seen)
    ]
