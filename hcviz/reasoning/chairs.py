"""Chairs: per-sweep de-duplication and DBSCAN clusters (Algorithm 1, step 1)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree
from shapely.geometry import Polygon
from sklearn.cluster import DBSCAN

from hcviz.observations import ObservationBatch
from hcviz.params import ReasoningParams
from hcviz.reasoning._geom import as_region_polygon, hulls_of_groups, kind_mask, take


def dedupe_chairs(chairs: ObservationBatch, tau_d: float) -> ObservationBatch:
    """Merge duplicate chair detections of one sweep (overlapping frames see the same chair).

    Within each sweep, detections whose xy centroids are closer than ``tau_d`` are one chair:
    greedily by descending score (ties: earlier row first), a detection is kept unless a kept
    detection of the same sweep lies closer than ``tau_d``. Rows of other kinds and rows without a
    finite position are dropped.
    The kept rows stay in their input order.
    """
    rows = np.flatnonzero(kind_mask(chairs, "chair") & np.isfinite(chairs.xyz[:, :2]).all(axis=1))
    n = len(rows)
    if n < 2 or tau_d <= 0:
        return chairs if n == len(chairs) else take(chairs, rows)
    xy = chairs.xyz[rows, :2]
    score = chairs.score[rows]
    # sweeps never pair: shift every sweep far apart along a third axis
    sweep_rank = np.unique(chairs.sweep_id[rows], return_inverse=True)[1].astype(np.float64)
    span = float(np.ptp(xy, axis=0).max()) + 10.0 * tau_d + 1.0
    pts = np.column_stack([xy, sweep_rank * span])
    pairs = cKDTree(pts).query_pairs(tau_d, output_type="ndarray")
    if len(pairs):
        d = np.linalg.norm(xy[pairs[:, 0]] - xy[pairs[:, 1]], axis=1)
        pairs = pairs[d < tau_d]  # strictly closer than tau_d
    if len(pairs) == 0:
        return chairs if n == len(chairs) else take(chairs, rows)
    order = np.lexsort((np.arange(n), -score))  # score desc, then row
    rank = np.empty(n, np.int64)
    rank[order] = np.arange(n)
    # orient each pair from the better (lower rank) to the worse detection
    a, b = pairs[:, 0], pairs[:, 1]
    swap = rank[a] > rank[b]
    hi, lo = np.where(swap, b, a), np.where(swap, a, b)
    keep = np.ones(n, bool)
    involved = np.unique(np.concatenate([hi, lo]))
    nbrs: dict[int, list[int]] = {}
    for h, w in zip(hi.tolist(), lo.tolist()):
        nbrs.setdefault(h, []).append(w)
    for i in involved[np.argsort(rank[involved])].tolist():
        if keep[i]:
            for w in nbrs.get(i, ()):
                keep[w] = False
    return take(chairs, rows[keep])


@dataclass(frozen=True)
class ChairCluster:
    """A DBSCAN cluster of chair detections."""

    id: int
    centroid: tuple[float, float]
    """Mean xy of the members (m)."""
    footprint: Polygon
    """Aggregate footprint: convex hull of the members' footprints (buffered slightly if degenerate)."""
    members: np.ndarray
    """Row indices into the chair batch given to :func:`cluster_chairs`."""
    n: int


def dbscan_labels(xy: np.ndarray, params: ReasoningParams) -> np.ndarray:
    """scikit-learn's DBSCAN labels (``dbscan_eps``, ``dbscan_min_samples``) of (N, 2) positions."""
    return np.asarray(
        DBSCAN(eps=params.dbscan_eps, min_samples=params.dbscan_min_samples, algorithm="ball_tree")
        .fit(xy)
        .labels_
    )


def finite_chairs(chairs: ObservationBatch, warnings: list[str] | None = None) -> ObservationBatch:
    """The rows with a finite xy (a message in ``warnings`` for the others)."""
    finite = np.isfinite(chairs.xyz[:, :2]).all(axis=1)
    if finite.all():
        return chairs
    if warnings is not None:
        warnings.append(f"{int((~finite).sum())} chair detection(s) without a finite position ignored")
    return take(chairs, finite)


def clusters_from_labels(
    chairs: ObservationBatch,
    labels: np.ndarray,
    *,
    reuse: dict[int, tuple[ChairCluster, bool]] | None = None,
) -> tuple[list[ChairCluster], np.ndarray]:
    """The clusters of DBSCAN ``labels`` (0..C-1, -1 noise) over ``chairs``, and per cluster
    whether its footprint was degenerate (buffered).

    ``reuse``: label -> (a cluster with exactly these members, its degenerate flag), computed
    before (its centroid and footprint are taken as they are; only its id changes), so that only
    the clusters whose members changed are built again — with the same arithmetic in the same
    order, so the result is the same as building every cluster.
    """
    n = len(chairs)
    n_clusters = int(labels.max()) + 1 if n else 0
    if n_clusters <= 0:
        return [], np.zeros(0, bool)
    reuse = reuse or {}
    xy = chairs.xyz[:, :2]
    build = np.ones(n_clusters, bool)
    if reuse:
        build[np.fromiter(reuse.keys(), np.int64, len(reuse))] = False
    # only the rows of the clusters to build (their sums add the same values in the same order)
    inl = labels >= 0
    mine = inl.copy()
    mine[inl] = build[labels[inl]]
    rows = np.flatnonzero(mine)
    li = labels[rows]
    o = np.argsort(li, kind="stable")
    order = rows[o]
    bounds = np.searchsorted(li[o], np.arange(n_clusters + 1))
    # bincount adds the weights in row order, as np.add.at does: the same sums
    sums = np.column_stack(
        [
            np.bincount(li, xy[rows, 0], minlength=n_clusters),
            np.bincount(li, xy[rows, 1], minlength=n_clusters),
        ]
    )
    counts = np.bincount(li, minlength=n_clusters)
    cent = sums / np.maximum(counts, 1)[:, None]
    hulls = np.empty(n_clusters, dtype=object)
    todo = np.flatnonzero(build)
    if len(todo):
        # the vertices of those rows (row order), then their centroids
        offsets = chairs.poly_offsets
        lens = offsets[rows + 1] - offsets[rows]
        ends = np.cumsum(lens)
        vidx = np.repeat(offsets[rows] - (ends - lens), lens) + np.arange(int(ends[-1]) if len(ends) else 0)
        coords = np.concatenate([chairs.poly_coords[vidx], xy[rows]])
        group = np.concatenate([np.repeat(li, lens), li])
        # groups renumbered 0..len(todo)-1 keep their order, so each hull sees the same points
        local = np.full(n_clusters, -1, np.int64)
        local[todo] = np.arange(len(todo))
        hulls[todo] = hulls_of_groups(coords, local[group], len(todo))
    out: list[ChairCluster] = [None] * n_clusters  # type: ignore[list-item]
    degenerate = np.zeros(n_clusters, bool)
    for c, (old, deg) in reuse.items():
        out[c] = old if old.id == c else ChairCluster(c, old.centroid, old.footprint, old.members, old.n)
        degenerate[c] = deg
    todo_l = todo.tolist()
    cent_l = cent[todo].tolist()
    bounds_l = bounds.tolist()
    counts_l = counts[todo].tolist()
    for k, c in enumerate(todo_l):
        h = hulls[c]
        fp = as_region_polygon(h)
        degenerate[c] = fp is not h
        out[c] = ChairCluster(
            id=c,
            centroid=(cent_l[k][0], cent_l[k][1]),
            footprint=fp,
            members=order[bounds_l[c] : bounds_l[c + 1]].copy(),
            n=counts_l[k],
        )
    return out, degenerate


def cluster_chairs(
    chairs: ObservationBatch, params: ReasoningParams, *, warnings: list[str] | None = None
) -> list[ChairCluster]:
    """DBSCAN (``dbscan_eps``, ``dbscan_min_samples``) over the chairs' xy; noise is dropped.

    Cluster ids follow scikit-learn's labels (0..C-1). A member without a footprint polygon
    contributes its centroid to the aggregate footprint; a cluster whose hull is degenerate (a
    point or a line) is buffered by a few centimetres, with a message in ``warnings``.
    """
    chairs = finite_chairs(chairs, warnings)
    # members index the finite rows only; callers pass de-duplicated (finite) chairs
    if len(chairs) == 0:
        return []
    labels = dbscan_labels(chairs.xyz[:, :2], params)
    out, degenerate = clusters_from_labels(chairs, labels)
    if degenerate.any() and warnings is not None:
        warnings.append(f"{int(degenerate.sum())} chair cluster(s) with a degenerate footprint buffered")
    return out


def cluster_polygons(clusters: list[ChairCluster]) -> np.ndarray:
    """The clusters' footprints as a shapely array."""
    return np.array([c.footprint for c in clusters], dtype=object) if clusters else np.zeros(0, object)


__all__ = [
    "ChairCluster",
    "cluster_chairs",
    "cluster_polygons",
    "clusters_from_labels",
    "dbscan_labels",
    "dedupe_chairs",
    "finite_chairs",
]
