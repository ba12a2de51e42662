"""Incremental Algorithm 1 for slider moves: each piece keeps what its inputs left unchanged.

Every class here gives exactly what the full computation (:func:`~hcviz.reasoning.run_reasoning`
and its parts) gives for the same inputs — the same clusters, tables, regions and counts, built
with the same arithmetic — only doing less of it when one parameter moves:

* :class:`ChairClustering` — DBSCAN of one chair batch for any ε. With ``min_samples`` ≤ 2 (the
  paper's 2) a point is core exactly when it has another point within ε, so DBSCAN's clusters are
  the connected components of the ε-graph, which are the components of the Euclidean minimum
  spanning forest cut at ε. The forest (Delaunay edges, then an MST: O(n log n), once per chair
  batch) answers every ε in O(n); only clusters whose members changed are built again.
  ``min_samples`` ≥ 3 falls back to scikit-learn. Distances compare as scikit-learn's ball tree
  compares them (``dx² + dy² <= ε²``).
* :class:`TableTracking` — the tracked tables for any table rules. The tracking of
  :func:`~hcviz.reasoning.tables.track_tables` is local: an observation or a track meets another
  only where their bounding boxes overlap, and a table's box is the union of its members' boxes.
  Tables are grouped into *components* whose boxes are pairwise disjoint; a rule move re-tracks
  only the components that an added or removed candidate touches (until the re-tracked tables
  touch no kept component), the others keep their tables. The re-tracked components are tracked
  side by side (:func:`~hcviz.reasoning.track_groups.track_groups`: one vectorised step for all of
  them), and the tables' members are renumbered as arrays.
* :class:`RegionBuilder` — steps 3–4 vectorised, with the initial regions cached per τe and the
  table–chair distances cached up to the largest τp asked, so a τp move only re-draws the
  regions whose chair set changed.
"""

from __future__ import annotations

from typing import Any, cast

import numpy as np
import shapely
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components, minimum_spanning_tree
from scipy.spatial import Delaunay, QhullError, cKDTree

from hcviz.observations import ObservationBatch
from hcviz.params import ReasoningParams, TableRules
from hcviz.reasoning._geom import concat_ranges, kind_mask
from hcviz.reasoning.chairs import (
    ChairCluster,
    clusters_from_labels,
    dbscan_labels,
    finite_chairs,
)
from hcviz.reasoning.regions import Association, Region, TauEMode, associate, initial_regions
from hcviz.reasoning.tables import TableRows, Track, TrackedTable, track_rows
from hcviz.reasoning.track_groups import track_groups

# ---------------------------------------------------------------------------------------- chairs


def spanning_forest(xy: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A Euclidean minimum spanning forest of (N, 2) points: edges ``(i, j)`` and their squared
    lengths ``dx² + dy²`` (N - 1 edges; coincident points are joined by length-0 edges).

    The MST is a subgraph of the Delaunay triangulation; collinear points (no triangulation) are
    chained along their line, and points the triangulation leaves out (closer than Qhull's
    precision to another) are joined to their nearest ones."""
    n = len(xy)
    if n < 2:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0)
    uniq, first, inv = np.unique(xy, axis=0, return_index=True, return_inverse=True)
    inv = inv.reshape(-1)
    rep = first  # each unique position's first row
    dup = np.flatnonzero(rep[inv] != np.arange(n))
    ei, ej = [rep[inv[dup]]], [dup]
    m = len(uniq)
    if m >= 2:
        parts_a: list[np.ndarray] = []
        parts_b: list[np.ndarray] = []
        loose = np.zeros(0, np.int64)  # points that no triangle uses (near-coincident ones)
        flat = m < 3
        if not flat:
            try:
                s = Delaunay(uniq).simplices
                parts_a += [s[:, 0], s[:, 1], s[:, 2]]
                parts_b += [s[:, 1], s[:, 2], s[:, 0]]
                loose = np.setdiff1d(np.arange(m), s.ravel())
            except QhullError:
                flat = True
        if flat:  # collinear: consecutive points along the line
            c = uniq - uniq.mean(axis=0)
            axis = np.linalg.svd(c, full_matrices=False)[2][0]
            o = np.argsort(c @ axis, kind="stable")
            parts_a.append(o[:-1])
            parts_b.append(o[1:])
            loose = np.arange(m)
        tree = cKDTree(uniq)
        if len(loose):  # and each such point to its nearest few
            k = min(m - 1, 8)
            _, nn = tree.query(uniq[loose], k=k + 1)
            nn = np.asarray(nn).reshape(len(loose), -1)[:, 1:]
            parts_a.append(np.repeat(loose, nn.shape[1]))
            parts_b.append(nn.ravel())
        # every point to its nearest other point too: that edge is in every Euclidean MST, and Qhull
        # may leave it out of a triangulation of points closer than its precision (1e-245 apart)
        _, nearest = tree.query(uniq, k=2)
        parts_a.append(np.arange(m))
        parts_b.append(np.asarray(nearest)[:, 1])
        a, b = np.concatenate(parts_a), np.concatenate(parts_b)
        lo, hi = np.minimum(a, b), np.maximum(a, b)
        key = np.unique((lo.astype(np.int64) * m + hi)[lo != hi])
        lo, hi = key // m, key % m
        d = uniq[lo] - uniq[hi]
        w = d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1]
        # csgraph drops zero weights: distinct points whose squared distance underflows keep an edge
        g = coo_matrix((np.maximum(w, np.finfo(float).tiny), (lo, hi)), shape=(m, m)).tocsr()
        t = minimum_spanning_tree(g).tocoo()
        ei.append(rep[t.row])
        ej.append(rep[t.col])
    i = np.concatenate(ei).astype(np.int64)
    j = np.concatenate(ej).astype(np.int64)
    d = xy[i] - xy[j]
    return i, j, d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1]


def forest_labels(
    n: int, i: np.ndarray, j: np.ndarray, w: np.ndarray, eps: float, min_samples: int
) -> np.ndarray:
    """DBSCAN labels (scikit-learn's numbering) from a spanning forest, for ``min_samples`` ≤ 2.

    Components of the forest's edges with ``w <= eps²``; with ``min_samples`` 2 a lone point is
    noise. Labels follow each cluster's lowest row, as scikit-learn's scan assigns them.
    """
    if min_samples > 2:
        raise ValueError("forest_labels answers min_samples <= 2 only")
    if n == 0:
        return np.zeros(0, np.int64)
    keep = w <= eps * eps
    g = coo_matrix((np.ones(int(keep.sum()), np.int8), (i[keep], j[keep])), shape=(n, n))
    _, comp = connected_components(g, directed=False)
    size = np.bincount(comp)
    first = np.full(len(size), n, np.int64)
    np.minimum.at(first, comp, np.arange(n))
    is_cluster = size >= min_samples
    order = np.argsort(np.where(is_cluster, first, n + 1), kind="stable")
    label_of = np.full(len(size), -1, np.int64)
    nc = int(is_cluster.sum())
    label_of[order[:nc]] = np.arange(nc)
    typed: np.ndarray = label_of[comp]
    return typed


class ChairClustering:
    """DBSCAN chair clusters of one (de-duplicated) chair batch, for any ε and min samples.

    :meth:`clusters` equals :func:`~hcviz.reasoning.chairs.cluster_chairs` (with its warnings);
    clusters whose members did not change since the last call are reused."""

    def __init__(self, chairs: ObservationBatch) -> None:
        self._warn: list[str] = []
        self.chairs = finite_chairs(chairs, self._warn)
        self.xy = np.ascontiguousarray(self.chairs.xyz[:, :2], dtype=np.float64)
        self._forest: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self._last: tuple[np.ndarray, list[ChairCluster], np.ndarray] | None = None

    def labels(self, params: ReasoningParams) -> np.ndarray:
        """DBSCAN labels of the batch's chairs."""
        n = len(self.chairs)
        if params.dbscan_min_samples > 2:
            return dbscan_labels(self.xy, params) if n else np.zeros(0, np.int64)
        if self._forest is None:
            self._forest = spanning_forest(self.xy)
        return forest_labels(n, *self._forest, params.dbscan_eps, params.dbscan_min_samples)

    def clusters(self, params: ReasoningParams, warnings: list[str] | None = None) -> list[ChairCluster]:
        """The clusters for ``params`` (``dbscan_eps``, ``dbscan_min_samples``)."""
        if warnings is not None:
            warnings.extend(self._warn)
        if len(self.chairs) == 0:
            return []
        labels = self.labels(params)
        reuse: dict[int, tuple[ChairCluster, bool]] = {}
        if self._last is not None:
            reuse = _unchanged_clusters(labels, *self._last)
        out, degenerate = clusters_from_labels(self.chairs, labels, reuse=reuse)
        self._last = (labels, out, degenerate)
        if degenerate.any() and warnings is not None:
            warnings.append(f"{int(degenerate.sum())} chair cluster(s) with a degenerate footprint buffered")
        return out


def _unchanged_clusters(
    labels: np.ndarray, old_labels: np.ndarray, old: list[ChairCluster], old_deg: np.ndarray
) -> dict[int, tuple[ChairCluster, bool]]:
    """New label -> (old cluster, its flag) for the new clusters whose member set is an old one's."""
    inl = labels >= 0
    if not inl.any() or not len(old):
        return {}
    new_n = np.bincount(labels[inl])
    old_n = np.bincount(old_labels[old_labels >= 0], minlength=len(old))
    lab, prev = labels[inl], old_labels[inl]
    nc = len(new_n)
    lo = np.full(nc, np.iinfo(np.int64).max)
    hi = np.full(nc, -2, np.int64)
    np.minimum.at(lo, lab, prev)
    np.maximum.at(hi, lab, prev)
    same = (lo == hi) & (lo >= 0)
    same[same] = old_n[lo[same]] == new_n[same]
    return {int(c): (old[int(lo[c])], bool(old_deg[int(lo[c])])) for c in np.flatnonzero(same)}


# ---------------------------------------------------------------------------------------- tables


class LazySelection(ObservationBatch):
    """``source.select(rows)``, gathered on first use of a column (its length is known at once)."""

    def __init__(self, source: ObservationBatch, rows: np.ndarray) -> None:  # noqa: D107
        self.__dict__["_lazy"] = (source, rows)
        self.__dict__["_n"] = len(rows)

    def __len__(self) -> int:
        return int(self.__dict__["_n"])

    def __getattr__(self, name: str) -> object:
        lazy = self.__dict__.get("_lazy")
        if lazy is None or name.startswith("__"):
            raise AttributeError(name)
        self.__dict__.update(lazy[0].select(lazy[1]).__dict__)
        del self.__dict__["_lazy"]
        return self.__dict__[name]


def _overlap_components(boxes: np.ndarray) -> np.ndarray:
    """Connected components of boxes (N, 4) that overlap or touch."""
    n = len(boxes)
    if n == 0:
        return np.zeros(0, np.int64)
    a, b = _box_pairs(boxes, boxes)
    _, comp = connected_components(coo_matrix((np.ones(len(a), np.int8), (a, b)), shape=(n, n)))
    typed: np.ndarray = comp.astype(np.int64)
    return typed


def _box_pairs(boxes: np.ndarray, targets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The pairs (i, j) where ``boxes[i]`` and ``targets[j]`` (N, 4 and M, 4) overlap or touch.

    Candidates are the pairs whose centres lie within the two largest half-diagonals of each other
    (boxes that overlap are that close), then the exact test on the coordinates."""
    if len(boxes) == 0 or len(targets) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)

    def centres(b: np.ndarray) -> tuple[np.ndarray, float]:
        return (b[:, :2] + b[:, 2:]) / 2, float(np.hypot(b[:, 2] - b[:, 0], b[:, 3] - b[:, 1]).max()) / 2

    (ca, ra), (cb, rb) = centres(boxes), centres(targets)
    near = cKDTree(ca).sparse_distance_matrix(cKDTree(cb), ra + rb + 1e-9, output_type="ndarray")
    i, j = near["i"].astype(np.int64), near["j"].astype(np.int64)  # distance 0 included
    a, b = boxes[i], targets[j]
    ok = (a[:, 0] <= b[:, 2]) & (a[:, 2] >= b[:, 0]) & (a[:, 1] <= b[:, 3]) & (a[:, 3] >= b[:, 1])
    return i[ok], j[ok]


def _boxes_hit(boxes: np.ndarray, targets: np.ndarray) -> np.ndarray:
    """Which of ``targets`` (M, 4) overlap (or touch) any of ``boxes`` (N, 4)."""
    hit = np.zeros(len(targets), bool)
    hit[_box_pairs(boxes, targets)[1]] = True
    return hit


def _bounds(tracks: list[Track]) -> np.ndarray:
    """(N, 4) bounds of the tracks' polygons."""
    polys = np.fromiter((t.polygon for t in tracks), dtype=object, count=len(tracks))
    typed: np.ndarray = shapely.bounds(polys).reshape(-1, 4)
    return typed


class TableTracking:
    """The table rules and the tracked tables over one batch of tabletop candidates.

    :meth:`update` equals ``filter_tabletops`` then ``track_tables`` (its tables, the accepted
    rows and the warnings), re-tracking only the components a rule move touched.

    Why that is exact: during tracking a track only meets an observation or a track whose
    bounding box overlaps its own, a track's box is the union of its members' boxes and so lies
    in its final table's box, and the order of the work on one group of observations does not
    depend on the others. So tables whose boxes overlap no other group's tables come out the same
    whether the rest is tracked with them or not (``track_tables`` on a subset keeps the time
    order, the seeds and the merge roots of the whole). Components are the connected groups of
    overlapping table boxes; a move re-tracks the components holding a removed candidate or
    overlapping an added one, and repeats with any kept component that a re-tracked table reaches.
    The components re-tracked are the groups of :func:`~hcviz.reasoning.track_groups.track_groups`
    (an added candidate joins the components it touches), which checks its own exactness.
    """

    compact_slack = 1024
    """Component ids are renumbered when there are more than twice the tables' count plus this."""

    def __init__(self, candidates: ObservationBatch) -> None:
        self.candidates = candidates
        n = len(candidates)
        self._rows = TableRows.of(candidates)  # per-candidate centroids, boxes, vertex runs
        self._z = self._rows.z
        self._is_top = kind_mask(candidates, "tabletop")
        self._ok = self._rows.ok
        self._box = self._rows.box
        self._mask: np.ndarray | None = None
        self._base: tuple[tuple[float, float, float], np.ndarray] | None = None  # the rules but min area
        self._tracks: list[Track] = []  # members as candidate rows
        self._tbox = np.zeros((0, 4))  # per table: its polygon's box
        self._comp = np.zeros(0, np.int64)  # per table: its component
        self._comp_of_row = np.full(n, -1, np.int64)
        self._next_comp = 0  # the id the next new component gets
        self._rank = np.zeros(n, np.int64)  # _renumbered's buffer (kept: no fresh pages per move)
        self._first = np.zeros(0, np.int64)  # per table: its first member
        self._flat = np.zeros(0, np.int64)  # every table's members, one after the other
        self._cut = np.zeros(1, np.int64)  # table i's members are _flat[_cut[i]:_cut[i + 1]]
        self.retracked = 0
        """Candidates given to ``track_tables`` by the last :meth:`update` (a measure of its work)."""

    def accepted(self, rules: TableRules) -> np.ndarray:
        """The rows that satisfy ``rules`` (as :func:`~hcviz.reasoning.tables.filter_tabletops`)."""
        c = self.candidates
        if len(c) == 0:
            return np.zeros(0, bool)
        key = (rules.max_normal_angle_deg, rules.min_height, rules.max_height)
        if self._base is None or self._base[0] != key:  # kept across min-area moves
            base = (
                self._is_top
                & (c.angle_deg <= rules.max_normal_angle_deg)
                & (self._z >= rules.min_height)
                & (self._z <= rules.max_height)
            )
            self._base = (key, base)
        ok: np.ndarray = self._base[1] & (c.area >= rules.min_area)
        return ok

    def update(self, rules: TableRules) -> tuple[ObservationBatch, list[TrackedTable], list[str]]:
        """The accepted candidates (a lazily gathered batch), their tracked tables and the warnings."""
        mask = self.accepted(rules)
        rows = np.flatnonzero(mask)
        tops: ObservationBatch = (
            LazySelection(self.candidates, rows) if len(rows) < len(mask) else self.candidates
        )
        bad = int((mask & ~self._ok).sum())
        warn = [f"{bad} tabletop observation(s) with a degenerate polygon skipped"] if bad else []
        self.retracked = 0
        if self._mask is None:
            tables = self._track(np.flatnonzero(mask & self._ok))
            self._install(np.zeros(0, np.int64), tables)
        elif not np.array_equal(mask, self._mask):
            self._retrack(mask)
        self._mask = mask
        return tops, self._renumbered(rows), warn

    # -- internals ----------------------------------------------------------------------------

    def _track(self, rows: np.ndarray) -> list[Track]:
        """``track_tables`` on some candidate rows (its tracks, members as candidate rows)."""
        self.retracked += len(rows)
        return track_rows(self._rows, rows)

    def _install(self, keep: np.ndarray, new: list[Track], nb: np.ndarray | None = None) -> None:
        """The kept tables (``keep``: indices, with their components) and the new ones (new
        components among themselves). Component ids of kept tables stay (the rows' map changes
        only where tables went or came) until there are many more ids than tables."""
        old_n = len(self._tracks)
        gone = np.ones(old_n, bool)
        gone[keep] = False
        if gone.any():  # the rows of the tables that went: in no component
            idx, _ = concat_ranges(self._cut[:-1][gone], self._cut[1:][gone])
            self._comp_of_row[self._flat[idx]] = -1
        tracks = [self._tracks[i] for i in keep.tolist()] + new
        nb = _bounds(new) if nb is None else nb
        tbox = np.concatenate([self._tbox[keep], nb])
        new_comp = self._next_comp + _overlap_components(nb)
        comp = np.concatenate([self._comp[keep], new_comp])
        if len(new_comp):
            self._next_comp = int(new_comp.max()) + 1
        self._tracks, self._tbox, self._comp = tracks, tbox, comp
        lens = np.fromiter((len(t.members) for t in tracks), np.int64, len(tracks))
        self._cut = np.concatenate([[0], np.cumsum(lens)])
        self._flat = np.concatenate([t.members for t in tracks]) if tracks else np.zeros(0, np.int64)
        self._first = self._flat[self._cut[:-1]]
        n_kept = int(self._cut[len(keep)])
        if self._next_comp > 2 * len(tracks) + self.compact_slack:  # renumber the components 0..
            _, comp = np.unique(comp, return_inverse=True)
            self._comp = comp.reshape(-1).astype(np.int64)
            self._next_comp = int(self._comp.max()) + 1 if len(self._comp) else 0
            n_kept = 0
        self._comp_of_row[self._flat[n_kept:]] = np.repeat(self._comp, lens)[n_kept:]

    def _retrack(self, mask: np.ndarray) -> None:
        old = cast(np.ndarray, self._mask)
        change = (mask != old) & self._ok
        added = np.flatnonzero(change & mask)
        removed = np.flatnonzero(change & old)
        n_c = int(self._comp.max()) + 1 if len(self._comp) else 0
        dirty = np.zeros(n_c + 1, bool)  # the last entry: rows in no component
        dirty[self._comp_of_row[removed]] = True
        ai, ti = _box_pairs(self._box[added], self._tbox)
        dirty[self._comp[ti]] = True
        dirty[-1] = False
        # groups to track side by side: a component's rows, with the added rows that touch it
        # (joining the components they touch); an added row that touches no table joins the
        # added rows it touches
        added_box = self._box[added]
        orphan = np.ones(len(added), bool)
        orphan[ai] = False
        orphan = np.flatnonzero(orphan)
        a2, b2 = _box_pairs(added_box[orphan], added_box)
        n_a = len(added)
        graph = coo_matrix(
            (
                np.ones(len(ai) + len(a2), np.int8),
                (np.concatenate([n_c + ai, n_c + orphan[a2]]), np.concatenate([self._comp[ti], n_c + b2])),
            ),
            shape=(n_c + n_a, n_c + n_a),
        )
        _, label = connected_components(graph, directed=False)
        while True:
            # the accepted members of the dirty components' tables, and the added rows
            tabs = np.flatnonzero(dirty[self._comp])
            members = self._flat[concat_ranges(self._cut[tabs], self._cut[tabs + 1])[0]]
            rows = np.union1d(members[mask[members]], added)
            node = self._comp_of_row[rows]
            fresh = node < 0  # the added rows
            node[fresh] = n_c + np.searchsorted(added, rows[fresh])
            self.retracked += len(rows)
            new = track_groups(self._rows, rows, label[node])
            nb = _bounds(new)
            clean = np.flatnonzero(~dirty[self._comp])
            hit = _boxes_hit(nb, self._tbox[clean])
            if not hit.any():
                break
            dirty[self._comp[clean[hit]]] = True  # a re-tracked table reached a kept component
        self._install(np.flatnonzero(~dirty[self._comp]), new, nb)

    def _renumbered(self, rows: np.ndarray) -> list[TrackedTable]:
        """The tables in ``track_tables``' order (by first sighting) with its ids and members as
        rows of the accepted batch (``rows``: the accepted candidate rows, sorted)."""
        tracks = self._tracks
        if not tracks:
            return []
        first = self._first
        order = np.lexsort((first, self.candidates.t[first])).tolist()
        rank = self._rank
        rank[rows] = np.arange(len(rows))  # every member is an accepted row
        flat = rank[self._flat]
        flat.flags.writeable = False  # shared by the tables' views
        cut = self._cut.tolist()
        out = []
        for new_id, i in enumerate(order):
            t = tracks[i]
            a, b = cut[i], cut[i + 1]
            # (positional: id, polygon, height, n_obs, first_seen, last_seen, members)
            out.append(TrackedTable(new_id, t.polygon, t.height, b - a, t.first_seen, t.last_seen, flat[a:b]))
        return out


# --------------------------------------------------------------------------------------- regions


class _Key:
    """A cache key that holds its object (compared by identity, so a freed object's id reused
    by a new one never matches) and some values (compared by equality)."""

    __slots__ = ("obj", "values")

    def __init__(self, obj: Any, *values: Any) -> None:
        self.obj, self.values = obj, values

    def __eq__(self, other: object) -> bool:
        return isinstance(other, _Key) and other.obj is self.obj and other.values == self.values

    def __hash__(self) -> int:
        return hash((id(self.obj), self.values))


def _same_objects(new: np.ndarray, old: np.ndarray) -> np.ndarray:
    """For each object of ``new``, the index in ``old`` of the same object (-1 when none). The
    caller holds ``old``, so an id found there is that very object."""
    if len(new) == 0 or len(old) == 0:
        return np.full(len(new), -1, np.int64)
    new_ids = np.fromiter(map(id, new), np.int64, len(new))
    old_ids = np.fromiter(map(id, old), np.int64, len(old))
    o = np.argsort(old_ids, kind="stable")
    s = old_ids[o]
    pos = np.minimum(np.searchsorted(s, new_ids), len(s) - 1)
    typed: np.ndarray = np.where(s[pos] == new_ids, o[pos], -1)
    return typed


class _InitCache:
    """Footprints (held, so that their ids stay theirs), their centroids and initial regions."""

    __slots__ = ("cen", "fps", "ids", "ids_sorted", "mode", "order", "out")

    def __init__(
        self, mode: tuple[float, TauEMode], fps: np.ndarray, ids: np.ndarray, cen: np.ndarray, out: np.ndarray
    ) -> None:
        self.mode, self.fps, self.ids, self.cen, self.out = mode, fps, ids, cen, out
        self.order = np.argsort(ids, kind="stable")
        self.ids_sorted = ids[self.order]


_Pairs = tuple[Any, float, np.ndarray, np.ndarray, np.ndarray, np.ndarray, shapely.STRtree]
"""Key, reach, the pairs (table, chair) within reach and their distances, the initial table
regions they were measured for (held: their ids stay theirs) and the chair regions' tree."""


class RegionBuilder:
    """Algorithm 1 steps 3–4 (:func:`~hcviz.reasoning.regions.regions_and_initial`), vectorised
    and cached: the initial regions per (tables or clusters, τe, reading), the table–chair
    distances up to the largest τp asked, and each region while its table's chairs stay the same."""

    def __init__(self) -> None:
        self._t: tuple[Any, np.ndarray] | None = None
        self._c: tuple[Any, np.ndarray] | None = None
        self._tcache: _InitCache | None = None
        self._ccache: _InitCache | None = None
        self._pairs: _Pairs | None = None
        self._last: tuple[Any, np.ndarray, list[Region]] | None = None
        self._prev: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, list[Any]] | None = None
        """The last call's initial regions, pairs and regions (held: their ids stay theirs)."""

    @staticmethod
    def _inits(
        footprints: list[Any],
        cache: _InitCache | None,
        mode: tuple[float, TauEMode],
    ) -> tuple[np.ndarray, _InitCache]:
        """The initial regions of footprints, reusing those of the same footprint objects (and,
        for a new τe, each footprint's centroid: the scaling about it is the same arithmetic).

        The cache holds its footprints, so an id found in it is that very object (a live
        object's id is never another's): the look-up is one sorted search over the ids."""
        tau_e, reading = mode
        n = len(footprints)
        fps = np.fromiter(footprints, dtype=object, count=n)
        ids = np.fromiter(map(id, footprints), dtype=np.int64, count=n)
        cen = np.full((n, 2), np.nan)
        out = np.empty(n, dtype=object)
        have = np.zeros(n, bool)
        if cache is not None and len(cache.ids) and n:
            pos = np.minimum(np.searchsorted(cache.ids_sorted, ids), len(cache.ids) - 1)
            found = cache.ids_sorted[pos] == ids
            src = cache.order[pos[found]]
            cen[found] = cache.cen[src]
            if cache.mode == mode:
                out[found] = cache.out[src]
                have = found
        todo = np.flatnonzero(~have)
        if len(todo):
            if reading == "scale" and tau_e >= 0:
                miss = todo[np.isnan(cen[todo, 0])]
                if len(miss):
                    cen[miss] = shapely.get_coordinates(shapely.centroid(fps[miss]))
                out[todo] = initial_regions(fps[todo], tau_e, reading, centroids=cen[todo])
            else:
                out[todo] = initial_regions(fps[todo], tau_e, reading)
        return out, _InitCache(mode, fps, ids, cen, out)

    def regions(
        self,
        tables: list[TrackedTable],
        clusters: list[ChairCluster],
        params: ReasoningParams,
        association: Association,
    ) -> tuple[np.ndarray, np.ndarray, list[Region]]:
        """The initial table and chair regions and the regions, as ``regions_and_initial``."""
        mode = (params.tau_e, params.tau_e_mode)
        tkey = _Key(tables, *mode)
        ckey = _Key(clusters, *mode)
        if self._t is None or self._t[0] != tkey:
            arr, self._tcache = self._inits([t.polygon for t in tables], self._tcache, mode)
            self._t = (tkey, arr)
        if self._c is None or self._c[0] != ckey:
            arr, self._ccache = self._inits([c.footprint for c in clusters], self._ccache, mode)
            self._c = (ckey, arr)
        t_init, c_init = self._t[1], self._c[1]
        nt, nc = len(t_init), len(c_init)
        pkey = (tkey, ckey)
        ti, cj = self._near(t_init, c_init, pkey, params.tau_p, association)
        code = ti * max(nc, 1) + cj
        cut = np.searchsorted(ti, np.arange(nt + 1))
        out: list[Any] = [None] * nt
        todo = np.arange(nt)
        same_inputs = self._last is not None and self._last[0] == pkey
        if same_inputs:  # a τp move: only the tables whose chairs changed
            moved = np.setxor1d(code, self._last[1], assume_unique=True) // max(nc, 1)  # type: ignore[index]
            keep = np.ones(nt, bool)
            keep[moved] = False
            old = self._last[2]  # type: ignore[index]
            for i in np.flatnonzero(keep).tolist():
                out[i] = old[i]
            todo = np.flatnonzero(~keep)
        elif self._prev is not None and self._last is not None and self._last[0][0].values == tkey.values:
            # new tables or clusters, the same τe: reuse each region whose initial regions are the
            # same objects (a new τe makes every initial region new: nothing to look up)
            todo = self._reuse(tables, clusters, t_init, c_init, cj, cut, out)
        if len(todo):
            self._build(todo, tables, clusters, t_init, c_init, ti, cj, cut, out)
        self._prev = (t_init, c_init, cj, cut, out)
        self._last = (pkey, code, out)
        return t_init, c_init, list(out)

    def _reuse(
        self,
        tables: list[TrackedTable],
        clusters: list[ChairCluster],
        t_init: np.ndarray,
        c_init: np.ndarray,
        cj: np.ndarray,
        cut: np.ndarray,
        out: list[Any],
    ) -> np.ndarray:
        """Fill ``out`` with the last call's regions whose table and chairs (in order) have the same
        initial region objects; the tables left to build. The last call's arrays hold those
        objects, so a matching id is the same object."""
        pt, pc, pcj, pcut, pout = cast(
            tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, list[Any]], self._prev
        )
        nt = len(t_init)
        mt, mc = _same_objects(t_init, pt), _same_objects(c_init, pc)
        cnt = np.diff(cut)
        ok = mt >= 0
        ok[ok] = np.diff(pcut)[mt[ok]] == cnt[ok]
        if len(cj):
            row = np.repeat(np.arange(nt), cnt)  # each pair's table
            sel = np.flatnonzero(ok[row])
            old_pos = pcut[mt[row[sel]]] + (sel - cut[row[sel]])
            ok[row[sel[mc[cj[sel]] != pcj[old_pos]]]] = False
        ids = np.fromiter((c.id for c in clusters), np.int64, len(clusters))
        chair_ids = ids[cj].tolist()
        cutl = cut.tolist()
        mtl = mt.tolist()
        for i in np.flatnonzero(ok).tolist():
            r = pout[mtl[i]]
            chairs = tuple(chair_ids[cutl[i] : cutl[i + 1]])
            if r.id != i or r.source_table != tables[i].id or r.chair_clusters != chairs:
                r = Region(i, r.polygon, tables[i].id, chairs, r.expanded, r.area)
            out[i] = r
        return np.flatnonzero(~ok)

    @staticmethod
    def _build(
        todo: np.ndarray,
        tables: list[TrackedTable],
        clusters: list[ChairCluster],
        t_init: np.ndarray,
        c_init: np.ndarray,
        ti: np.ndarray,
        cj: np.ndarray,
        cut: np.ndarray,
        out: list[Any],
    ) -> None:
        """The regions of tables ``todo`` into ``out``."""
        polys = np.empty(len(todo), dtype=object)
        count = cut[todo + 1] - cut[todo]
        grow = count > 0
        polys[~grow] = t_init[todo[~grow]]
        gi = todo[grow]
        if len(gi):
            # the pairs of the growing tables, each table's chairs in order
            cg = count[grow]
            rows = np.repeat(np.arange(len(gi)), cg)
            sel = np.repeat(cut[gi], cg) + np.arange(int(cg.sum())) - np.repeat(np.cumsum(cg) - cg, cg)
            cols = cj[sel]
            tcoords = shapely.get_coordinates(t_init[gi])
            tcount = shapely.get_num_coordinates(t_init[gi])
            ccount = shapely.get_num_coordinates(c_init)
            cstart = np.concatenate([[0], np.cumsum(ccount)])
            per_c = ccount[cols]
            gather = np.repeat(cstart[cols] - np.concatenate([[0], np.cumsum(per_c)[:-1]]), per_c)
            gather += np.arange(int(per_c.sum()))
            ccoords = shapely.get_coordinates(c_init)[gather]
            coords = np.concatenate([tcoords, ccoords])
            group = np.concatenate([np.repeat(np.arange(len(gi)), tcount), np.repeat(rows, per_c)])
            o = np.argsort(group, kind="stable")  # per table: its own coordinates, then its chairs'
            # GEOS hulls the distinct coordinates of any geometry: a linestring of the points
            # gives the multipoint's hull without making a point per coordinate
            polys[grow] = shapely.convex_hull(shapely.linestrings(coords[o], indices=group[o]))
        areas = shapely.area(polys).tolist()
        ids = [c.id for c in clusters]
        cjl = cj.tolist()
        cutl = cut.tolist()
        for k, i in enumerate(todo.tolist()):
            out[i] = Region(
                id=i,
                polygon=polys[k],
                source_table=tables[i].id,
                chair_clusters=tuple(ids[j] for j in cjl[cutl[i] : cutl[i + 1]]),
                expanded=cutl[i + 1] > cutl[i],
                area=areas[k],
            )

    @staticmethod
    def _pairs_within(
        tree: shapely.STRtree, t_init: np.ndarray, c_init: np.ndarray, rows: np.ndarray, reach: float
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The pairs (table ``rows[k]``, chair) within ``reach`` and their distances, sorted:
        candidates by envelope (grown by reach), then one exact distance per candidate pair."""
        t = np.asarray(t_init, object)[rows]
        b = shapely.bounds(t)
        k, cj = tree.query(shapely.box(b[:, 0] - reach, b[:, 1] - reach, b[:, 2] + reach, b[:, 3] + reach))
        d = shapely.distance(t[k], np.asarray(c_init, object)[cj])
        ok = d <= reach
        ti, cj, d = rows[k[ok]], cj[ok], d[ok]
        o = np.lexsort((cj, ti))
        return ti[o], cj[o], d[o]

    def _repaired(self, t_init: np.ndarray, c_init: np.ndarray, key: Any, prev: _Pairs) -> _Pairs:
        """The last pairs for new initial table regions over the same chair regions: a region
        that is the same object keeps its pairs (the same distances), the others are measured."""
        _, reach, pti, pcj, pd, pt, tree = prev
        same = _same_objects(t_init, pt)  # new table -> its old index (-1: new)
        new_of_old = np.full(len(pt), -1, np.int64)
        new_of_old[same[same >= 0]] = np.flatnonzero(same >= 0)
        moved = new_of_old[pti]
        kept = moved >= 0
        ti, cj, d = self._pairs_within(tree, t_init, c_init, np.flatnonzero(same < 0), reach)
        ti = np.concatenate([moved[kept], ti])
        cj = np.concatenate([pcj[kept], cj])
        d = np.concatenate([pd[kept], d])
        o = np.lexsort((cj, ti))
        return (key, reach, ti[o], cj[o], d[o], t_init, tree)

    def _near(
        self, t_init: np.ndarray, c_init: np.ndarray, key: Any, tau_p: float, association: Association
    ) -> tuple[np.ndarray, np.ndarray]:
        """``associate``'s pairs (table, chair), sorted, from the pairs within the largest τp asked
        so far for these initial regions."""
        nt, nc = len(t_init), len(c_init)
        empty = np.zeros(0, np.int64)
        if association not in ("all", "nearest"):
            associate(t_init[:1], c_init[:1], tau_p, association)  # its error
        if nt == 0 or nc == 0:
            return empty, empty
        if self._pairs is None or self._pairs[0] != key or self._pairs[1] < tau_p:
            prev = self._pairs
            if prev is not None and prev[0][1] == key[1] and prev[1] >= tau_p:
                # new tables, the same chairs: the pairs of the tables that stayed are kept
                self._pairs = self._repaired(t_init, c_init, key, prev)
            else:
                # a new geometry: the pairs within tau_p; a larger tau_p: room for it to grow on
                old = prev[1] if prev is not None and prev[0] == key else 0.0
                reach = max(tau_p, 1.5 * old)
                tree = shapely.STRtree(np.asarray(c_init, object))
                ti, cj, d = self._pairs_within(tree, t_init, c_init, np.arange(nt), reach)
                self._pairs = (key, reach, ti, cj, d, t_init, tree)
        _, _, ti, cj, d, _, _ = self._pairs
        ok = d <= tau_p
        ti, cj, d = ti[ok], cj[ok], d[ok]
        if association == "nearest" and len(ti):
            o = np.lexsort((ti, d, cj))
            first = np.ones(len(o), bool)
            first[1:] = cj[o][1:] != cj[o][:-1]
            ti, cj = ti[o][first], cj[o][first]
            o = np.lexsort((cj, ti))
            ti, cj = ti[o], cj[o]
        return ti.astype(np.int64), cj.astype(np.int64)


__all__ = [
    "ChairClustering",
    "LazySelection",
    "RegionBuilder",
    "TableTracking",
    "forest_labels",
    "spanning_forest",
]
