"""Chairs: per-sweep de-duplication and DBSCAN clusters (Algorithm 1, step 1)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree
from shapely.geometry import Polygon
from sklearn.cluster import DBSCAN

from hcviz.observations import ObservationBatch
from hcviz.params import ReasoningParams
from hcviz.reasoning._geom import as_region_polygon, hulls_of_groups, kind_mask, row_of_vertex, take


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


def cluster_chairs(
    chairs: ObservationBatch, params: ReasoningParams, *, warnings: list[str] | None = None
) -> list[ChairCluster]:
    """DBSCAN (``dbscan_eps``, ``dbscan_min_samples``) over the chairs' xy; noise is dropped.

    Cluster ids follow scikit-learn's labels (0..C-1). A member without a footprint polygon
    contributes its centroid to the aggregate footprint; a cluster whose hull is degenerate (a
    point or a line) is buffered by a few centimetres, with a message in ``warnings``.
    """
    finite = np.isfinite(chairs.xyz[:, :2]).all(axis=1)
    if not finite.all():
        if warnings is not None:
            warnings.append(f"{int((~finite).sum())} chair detection(s) without a finite position ignored")
        chairs = take(chairs, finite)
        # members index the finite rows only; callers pass de-duplicated (finite) chairs
    n = len(chairs)
    if n == 0:
        return []
    xy = chairs.xyz[:, :2]
    labels = (
        DBSCAN(eps=params.dbscan_eps, min_samples=params.dbscan_min_samples, algorithm="ball_tree")
        .fit(xy)
        .labels_
    )
    n_clusters = int(labels.max()) + 1 if len(labels) else 0
    if n_clusters == 0:
        return []
    vrow = row_of_vertex(chairs.poly_offsets)
    coords = np.concatenate([chairs.poly_coords, xy])
    group = labels[np.concatenate([vrow, np.arange(n)])]
    inl = group >= 0
    hulls = hulls_of_groups(coords[inl], group[inl], n_clusters)
    order = np.argsort(labels, kind="stable")
    bounds = np.searchsorted(labels[order], np.arange(n_clusters + 1))
    sums = np.zeros((n_clusters, 2))
    np.add.at(sums, labels[labels >= 0], xy[labels >= 0])
    counts = np.bincount(labels[labels >= 0], minlength=n_clusters)
    cent = sums / counts[:, None]
    out: list[ChairCluster] = []
    degenerate = 0
    for c in range(n_clusters):
        h = hulls[c]
        fp = as_region_polygon(h)
        degenerate += fp is not h
        out.append(
            ChairCluster(
                id=c,
                centroid=(float(cent[c, 0]), float(cent[c, 1])),
                footprint=fp,
                members=order[bounds[c] : bounds[c + 1]].copy(),
                n=int(counts[c]),
            )
        )
    if degenerate and warnings is not None:
        warnings.append(f"{degenerate} chair cluster(s) with a degenerate footprint buffered")
    return out


def cluster_polygons(clusters: list[ChairCluster]) -> np.ndarray:
    """The clusters' footprints as a shapely array."""
    return np.array([c.footprint for c in clusters], dtype=object) if clusters else np.zeros(0, object)


__all__ = ["ChairCluster", "cluster_chairs", "cluster_polygons", "dedupe_chairs"]
