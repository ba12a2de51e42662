"""Horizontal plane candidates (tabletops) of one sweep.

The frames are fused into one map-frame cloud, voxel-downsampled, and every near-horizontal plane
piece is emitted as a ``tabletop`` :class:`~hcviz.observations.Observation` *candidate* with its
statistics; the paper's table rules (:class:`~hcviz.params.TableRules`) are applied later, by
reasoning, to the stored candidates, so that a rule change re-filters without re-running RANSAC.

Speed-up over plain multi-plane RANSAC (``plain_multiplane_ransac``, the baseline):

1. normals are estimated once on the voxel cloud and only points whose normal is within
   ``candidate_max_angle_deg`` of vertical are kept (walls, chair backs, monitors are gone — in an
   office they are most of the cloud, and plain RANSAC spends most of its planes on them);
2. the remaining points' height histogram has one peak per horizontal plane; RANSAC runs per height
   slab around each peak, on a few thousand points instead of the whole cloud;
3. each plane's inliers are split into connected pieces (radius graph, ``cluster_distance``):
   two tables at the same height are two candidates; the floor is a candidate at z ≈ 0 that the
   rules reject.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import open3d as o3d
from scipy.signal import find_peaks
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import ConvexHull, QhullError, cKDTree

from hcviz.blas import one_blas_thread
from hcviz.observations import Observation
from hcviz.params import PerceptionParams, TableRules
from hcviz.perception.fusion import (
    fuse_frames,
    fuse_frames_columns,
    observed_floor_cells,
    observed_floor_cells_fast,
    voxel_downsample,
    voxel_downsample_columns,
)
from hcviz.recording.types import Sweep


@dataclass
class PlanePiece:
    """One connected piece of a horizontal plane."""

    points: np.ndarray
    """(N, 3) map-frame points of the piece."""
    normal: np.ndarray
    """Unit normal (z >= 0) fitted to the piece."""

    @property
    def angle_deg(self) -> float:
        return float(np.degrees(np.arccos(np.clip(abs(self.normal[2]), 0.0, 1.0))))


# ---------------------------------------------------------------------------------------------
# building blocks


RANSAC_BATCH = 32
"""Plane hypotheses scored together by :func:`_ransac` (one (N, batch) distance array at a time)."""
RANSAC_SCORE_POINTS = 8192
"""Hypotheses are scored on at most this many points (a seeded draw); the winner's inliers are
then taken from all the points."""


def _ransac(points: np.ndarray, params: PerceptionParams, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """RANSAC plane, deterministic: (a, b, c, d) with c >= 0 and the inlier indices (ascending).

    Not Open3D's ``segment_plane``: Open3D 0.19 scores its iterations in parallel threads and keeps
    whichever best model a thread reports first, so with a fixed ``o3d.utility.random.seed`` the
    inliers still change from run to run (measured: 93 or 94 inliers on one slab, and 48-51
    tabletop candidates over four runs of one recording, also with ``OMP_NUM_THREADS=1``).

    Here every draw comes from ``np.random.default_rng([params.ransac_seed, seed])``:
    ``params.ransac_iterations`` triples of points are drawn at once, scored in batches of
    :data:`RANSAC_BATCH` with element-wise numpy (no BLAS reduction whose order could depend on
    threads) on a seeded draw of at most :data:`RANSAC_SCORE_POINTS` points (Open3D stops early
    instead; scoring every point would cost ~10x its time); the hypothesis with most inliers wins
    (the first one on a tie), the plane is refitted to its inliers among all the points by least
    squares and the inliers are those within ``params.ransac_distance`` of the refitted plane.
    """
    pts = np.asarray(points, dtype=np.float64)
    n = len(pts)
    if n < 3:
        return np.array([0.0, 0.0, 1.0, 0.0]), np.zeros(0, np.int64)
    rng = np.random.default_rng([int(params.ransac_seed), int(seed) & 0xFFFFFFFF])
    centre = pts.mean(axis=0)
    c = pts - centre  # planes through the centred cloud: d stays small, float32 loses nothing
    tri = rng.integers(0, n, size=(int(params.ransac_iterations), 3))
    score = c if n <= RANSAC_SCORE_POINTS else c[np.sort(rng.choice(n, RANSAC_SCORE_POINTS, replace=False))]
    x, y, z = (np.ascontiguousarray(score[:, k], dtype=np.float32)[:, None] for k in range(3))
    p0, p1, p2 = c[tri[:, 0]], c[tri[:, 1]], c[tri[:, 2]]
    normals = np.cross(p1 - p0, p2 - p0)
    norm = np.linalg.norm(normals, axis=1)
    ok = norm > 1e-12
    normals, p0 = normals[ok] / norm[ok, None], p0[ok]
    if len(normals) == 0:
        return np.array([0.0, 0.0, 1.0, -centre[2]]), np.zeros(0, np.int64)
    offsets = -np.einsum("ij,ij->i", normals, p0)
    thr = np.float32(params.ransac_distance)
    counts = np.empty(len(normals), np.int64)
    nf, of = normals.astype(np.float32), offsets.astype(np.float32)
    for k in range(0, len(normals), RANSAC_BATCH):
        a, b, cc, d = (v[None, k : k + RANSAC_BATCH] for v in (nf[:, 0], nf[:, 1], nf[:, 2], of))
        dist = np.abs(x * a + y * b + z * cc + d)
        counts[k : k + RANSAC_BATCH] = np.count_nonzero(dist <= thr, axis=0)
    best = int(np.argmax(counts))
    normal, offset = normals[best], offsets[best]
    inl = np.flatnonzero(np.abs(c @ normal + offset) <= params.ransac_distance)
    if len(inl) >= 3:  # least-squares refit to the inliers
        q = c[inl]
        m = q.mean(axis=0)
        _, _, vt = np.linalg.svd(q - m, full_matrices=False)
        normal = vt[-1]
        offset = -float(normal @ m)
        inl = np.flatnonzero(np.abs(c @ normal + offset) <= params.ransac_distance)
    if normal[2] < 0:
        normal, offset = -normal, -offset
    model = np.array([normal[0], normal[1], normal[2], offset - float(normal @ centre)])
    return model, inl.astype(np.int64)


def _o3d_ransac(points: np.ndarray, params: PerceptionParams, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Open3D RANSAC plane (the baseline's): (a, b, c, d) with c >= 0 and the inlier indices.
    Not reproducible run to run (see :func:`_ransac`)."""
    o3d.utility.random.seed(seed)
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.ascontiguousarray(points, dtype=np.float64)))
    model, inliers = pcd.segment_plane(params.ransac_distance, 3, params.ransac_iterations)
    model = np.asarray(model, dtype=np.float64)
    if model[2] < 0:
        model = -model
    return model, np.asarray(inliers, dtype=np.int64)


def _fit_normal(points: np.ndarray) -> np.ndarray:
    """Least-squares plane normal (z >= 0)."""
    if len(points) < 3:
        return np.array([0.0, 0.0, 1.0])
    c = points - points.mean(axis=0)
    _, _, vt = np.linalg.svd(c[:: max(1, len(c) // 4000)], full_matrices=False)
    n = vt[-1]
    typed: np.ndarray = -n if n[2] < 0 else n
    return typed


def connected_pieces(points: np.ndarray, distance: float, min_points: int) -> list[np.ndarray]:
    """Index arrays of the connected pieces of ``points`` (xy distance ≤ ``distance`` links two points).

    Exactly DBSCAN with ``min_samples=1`` on the plane's xy coordinates; pieces with fewer than
    ``min_points`` points are dropped. Largest piece first.
    """
    n = len(points)
    if n == 0:
        return []
    tree = cKDTree(points[:, :2])
    pairs = tree.query_pairs(distance, output_type="ndarray")
    graph = coo_matrix((np.ones(len(pairs), np.int8), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    _, labels = connected_components(graph, directed=False)
    counts = np.bincount(labels)
    order = np.argsort(-counts, kind="stable")
    sort_idx = np.argsort(labels, kind="stable")
    starts = np.concatenate([[0], np.cumsum(counts)])
    return [sort_idx[starts[lab] : starts[lab + 1]] for lab in order if counts[lab] >= min_points]


def horizontal_mask(points: np.ndarray, params: PerceptionParams) -> np.ndarray:
    """Points whose local normal (PCA of the nearest neighbours) is near vertical."""
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    pcd.estimate_normals(
        o3d.geometry.KDTreeSearchParamHybrid(radius=3.0 * params.voxel_size, max_nn=12),
        fast_normal_computation=True,
    )
    nz = np.abs(np.asarray(pcd.normals)[:, 2])
    typed: np.ndarray = nz >= np.cos(np.radians(params.candidate_max_angle_deg))
    return typed


def _height_peaks(z: np.ndarray, params: PerceptionParams) -> np.ndarray:
    """Heights of the histogram peaks that could hold a plane, most populated first."""
    if len(z) == 0:
        return np.zeros(0)
    b = params.ransac_distance
    lo, hi = float(z.min()) - 2 * b, float(z.max()) + 2 * b
    edges = np.arange(lo, hi + b, b)
    hist, _ = np.histogram(z, bins=edges)
    smooth = np.convolve(hist, [1, 2, 1], mode="same") / 2.0
    peaks, props = find_peaks(smooth, height=params.min_piece_points, distance=2)
    order = np.argsort(-props["peak_heights"], kind="stable")
    centres = 0.5 * (edges[:-1] + edges[1:])
    typed: np.ndarray = centres[peaks[order]]
    return typed


# ---------------------------------------------------------------------------------------------
# the extraction


def find_horizontal_pieces(points: np.ndarray, params: PerceptionParams, seed: int = 0) -> list[PlanePiece]:
    """Every near-horizontal plane piece of a (voxel-downsampled) map-frame cloud (slab RANSAC)."""
    points = np.asarray(points, dtype=np.float64)
    if len(points) < params.min_plane_points:
        return []
    horiz = horizontal_mask(points, params)
    cand = points[horiz]
    cos_max = np.cos(np.radians(params.candidate_max_angle_deg))
    free = np.ones(len(cand), bool)
    pieces: list[PlanePiece] = []
    rim_pool: tuple[np.ndarray, np.ndarray] | None = None
    n_planes = 0
    for z0 in _height_peaks(cand[:, 2], params):
        if n_planes >= params.max_planes:
            break
        slab = np.flatnonzero(free & (np.abs(cand[:, 2] - z0) <= params.slab_half_width))
        for _ in range(3):  # a slab may hold a few planes at close heights
            if len(slab) < params.min_plane_points:
                break
            model, inl = _ransac(cand[slab], params, seed + n_planes)
            if len(inl) < params.min_plane_points or abs(model[2]) < cos_max:
                break
            idx = slab[inl]
            free[idx] = False
            slab = np.setdiff1d(slab, idx, assume_unique=True)
            n_planes += 1
            plane_pts = cand[idx]
            for piece in connected_pieces(plane_pts, params.cluster_distance, params.min_piece_points):
                pts = plane_pts[piece]
                # give back the rim (edge points have tilted normals): non-horizontal inliers of the
                # plane within one voxel of the piece, not chained further
                if rim_pool is None or rim_pool[0] is not model:
                    d_all = np.abs(points @ model[:3] + model[3])
                    rim_pool = (model, points[(d_all <= params.ransac_distance) & ~horiz])
                rim = rim_pool[1]
                if len(rim):
                    dd, _ = cKDTree(pts).query(rim, k=1, distance_upper_bound=1.5 * params.voxel_size)
                    rim = rim[np.isfinite(dd)]
                allp = np.concatenate([pts, rim]) if len(rim) else pts
                pieces.append(PlanePiece(allp, _fit_normal(allp)))
            if n_planes >= params.max_planes:
                break
    return pieces


def plain_multiplane_ransac(
    points: np.ndarray, params: PerceptionParams, seed: int = 0, max_planes: int | None = None
) -> list[PlanePiece]:
    """Baseline: plain iterative Open3D RANSAC on the whole cloud, then the same piece splitting.

    Extracts up to ``max_planes`` planes of any orientation (largest first), keeps the
    near-horizontal ones and splits them into connected pieces. For clustering only, the inliers of
    a plane are voxel-downsampled (``voxel_size``) so that the full-resolution floor stays tractable.
    """
    points = np.asarray(points, dtype=np.float64)
    max_planes = params.max_planes if max_planes is None else max_planes
    cos_max = np.cos(np.radians(params.candidate_max_angle_deg))
    rest = points
    pieces: list[PlanePiece] = []
    for k in range(max_planes):
        if len(rest) < params.min_plane_points:
            break
        model, inl = _o3d_ransac(rest, params, seed + k)
        if len(inl) < params.min_plane_points:
            break
        plane_pts = rest[inl]
        keep = np.ones(len(rest), bool)
        keep[inl] = False
        rest = rest[keep]
        if abs(model[2]) < cos_max:
            continue
        ds = voxel_downsample(plane_pts, params.voxel_size)
        for piece in connected_pieces(ds, params.cluster_distance, params.min_piece_points):
            pts = ds[piece]
            pieces.append(PlanePiece(pts, _fit_normal(pts)))
    return pieces


def piece_to_observation(piece: PlanePiece, sweep_id: int, waypoint: str, t: float) -> Observation | None:
    """A ``tabletop`` candidate record: convex hull xy (CCW), mean height, angle, area, points."""
    xy = piece.points[:, :2]
    try:
        hull = ConvexHull(xy)
    except (QhullError, ValueError):
        return None
    poly = xy[hull.vertices]  # counter-clockwise for 2-D hulls
    area = float(hull.volume)
    # polygon centroid (shoelace)
    x, y = poly[:, 0], poly[:, 1]
    cross = x * np.roll(y, -1) - np.roll(x, -1) * y
    a2 = cross.sum()
    if abs(a2) > 1e-12:
        cx = float(((x + np.roll(x, -1)) * cross).sum() / (3 * a2))
        cy = float(((y + np.roll(y, -1)) * cross).sum() / (3 * a2))
    else:
        cx, cy = float(x.mean()), float(y.mean())
    z = piece.points[:, 2]
    return Observation(
        kind="tabletop",
        sweep_id=sweep_id,
        waypoint=waypoint,
        t=t,
        x=cx,
        y=cy,
        z=float(z.mean()),
        score=1.0,
        polygon=poly.astype(np.float64),
        area=area,
        angle_deg=piece.angle_deg,
        n_points=int(len(z)),
        meta={"z_std": float(z.std()), "normal": [float(v) for v in piece.normal]},
    )


def pieces_to_observations(
    pieces: list[PlanePiece], sweep_id: int, waypoint: str, t: float
) -> list[Observation]:
    """Observations of the pieces (degenerate pieces skipped), most points first."""
    obs = [piece_to_observation(p, sweep_id, waypoint, t) for p in pieces]
    out = [o for o in obs if o is not None]
    out.sort(key=lambda o: -o.n_points)
    return out


def extract_tabletop_candidates(
    sweep: Sweep,
    params: PerceptionParams,
    timings: dict[str, float] | None = None,
    *,
    reference: bool = False,
) -> tuple[list[Observation], np.ndarray]:
    """Every near-horizontal plane piece of the sweep (rules NOT applied) and its observed-floor cells.

    Returns ``(candidates, floor_cells)``: ``candidates`` are ``tabletop`` observations (polygon =
    convex hull xy, z = mean height, angle_deg, area, n_points); ``floor_cells`` is (K, 2) int32,
    the unique ``floor(x / 0.2), floor(y / 0.2)`` cells of the points with |z| < 0.05.
    ``timings`` (optional) receives the seconds per stage. ``reference``: the code path before
    issue 26 (Open3D's voxel grid on the whole cloud, BLAS on every core), kept as the benchmark's
    baseline; the default path (:func:`~hcviz.perception.fusion.voxel_downsample_columns`, BLAS on one
    thread: :mod:`hcviz.blas`) gives the same cloud, bit for bit.
    """
    if reference:  # BLAS on every core, as before
        return _extract_tabletop_candidates(sweep, params, timings, reference)
    with one_blas_thread():  # small products: threads only cost (hcviz.blas)
        return _extract_tabletop_candidates(sweep, params, timings, reference)


def _extract_tabletop_candidates(
    sweep: Sweep, params: PerceptionParams, timings: dict[str, float] | None, reference: bool
) -> tuple[list[Observation], np.ndarray]:
    tm = timings if timings is not None else {}
    t0 = time.perf_counter()
    if reference:
        raw = fuse_frames(sweep.frames, params.depth_stride, params.max_range)
        t1 = time.perf_counter()
        pts = voxel_downsample(raw, params.voxel_size)
    else:
        raw = fuse_frames_columns(sweep.frames, params.depth_stride, params.max_range)
        t1 = time.perf_counter()
        pts = voxel_downsample_columns(raw, params.voxel_size)
    del raw
    t2 = time.perf_counter()
    cells = (observed_floor_cells if reference else observed_floor_cells_fast)(pts)
    pieces = find_horizontal_pieces(pts, params, seed=int(sweep.sweep_id) & 0xFFFF)
    obs = pieces_to_observations(pieces, sweep.sweep_id, sweep.waypoint, sweep.t)
    t3 = time.perf_counter()
    tm.update(fuse=t1 - t0, voxel=t2 - t1, planes=t3 - t2, n_points=float(len(pts)))
    return obs, cells


def apply_table_rules(candidates: list[Observation], rules: TableRules) -> list[Observation]:
    """The candidates that satisfy the paper's table rules (via ``hcviz.reasoning.filter_tabletops``)."""
    from hcviz.observations import ObservationBatch
    from hcviz.reasoning import filter_tabletops

    if not candidates:
        return []
    kept = filter_tabletops(ObservationBatch.from_observations(candidates), rules)
    return [candidates[int(i)] for i in kept.id]
