"""Fusing the RGB-D frames of a sweep into one map-frame point cloud."""

from __future__ import annotations

from functools import lru_cache

import numpy as np
import open3d as o3d

from hcviz.geometry import CameraIntrinsics
from hcviz.recording.types import Frame

FLOOR_CELL = 0.2
"""Cell size of the observed-floor mask (m)."""
FLOOR_Z = 0.05
"""Points with |z| below this are floor."""


@lru_cache(maxsize=16)
def _rays(intr: CameraIntrinsics, stride: int) -> np.ndarray:
    """(H', W', 3) float32 optical-frame rays with z = 1 (cached per camera and stride)."""
    return intr.ray_directions(stride).astype(np.float32)


def frame_points(frame: Frame, stride: int, max_range: float) -> np.ndarray:
    """(N, 3) float32 map-frame points of one frame: every ``stride``-th pixel with depth in (0, max_range].

    Equivalent to ``CameraIntrinsics.backproject`` followed by ``T_map_camera`` (float32 for speed).
    """
    d = np.asarray(frame.depth)[::stride, ::stride]
    rays = _rays(frame.intrinsics, stride)
    if rays.shape[:2] != d.shape:
        raise ValueError(
            f"frame {frame.index}: depth {frame.depth.shape} does not match the camera "
            f"({frame.intrinsics.height}x{frame.intrinsics.width})"
        )
    with np.errstate(invalid="ignore"):
        valid = (d > 0) & (d <= max_range)  # NaN compares False
    if not valid.any():
        return np.zeros((0, 3), np.float32)
    pts = rays[valid] * d[valid].astype(np.float32)[:, None]
    t = np.asarray(frame.T_map_camera, dtype=np.float32)
    typed: np.ndarray = pts @ t[:3, :3].T + t[:3, 3]
    return typed


def fuse_frames(frames: list[Frame], stride: int, max_range: float) -> np.ndarray:
    """(N, 3) float32 map-frame cloud of all frames (no downsampling)."""
    parts = [frame_points(f, stride, max_range) for f in frames]
    parts = [p for p in parts if len(p)]
    return np.concatenate(parts) if parts else np.zeros((0, 3), np.float32)


def fuse_frames_columns(frames: list[Frame], stride: int, max_range: float) -> np.ndarray:
    """(3, N) float64: the columns x, y, z of :func:`fuse_frames`'s cloud (the same values), written
    frame by frame into one array (no concatenated copy, no strided column reads later)."""
    parts = [frame_points(f, stride, max_range) for f in frames]
    out = np.empty((3, sum(len(p) for p in parts)))
    at = 0
    for p in parts:
        out[:, at : at + len(p)] = p.T
        at += len(p)
    return out


def voxel_downsample(points: np.ndarray, voxel: float) -> np.ndarray:
    """(M, 3) float64 voxel-grid centroids (Open3D)."""
    if len(points) == 0 or voxel <= 0:
        return np.asarray(points, dtype=np.float64)
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, dtype=np.float64)))
    return np.asarray(pcd.voxel_down_sample(voxel).points)


DENSE_GRID_CELLS = 64_000_000
""":func:`voxel_downsample_fast` indexes voxels in a dense grid up to this many cells (np.unique beyond)."""


def voxel_downsample_fast(points: np.ndarray, voxel: float) -> np.ndarray:
    """:func:`voxel_downsample`'s result, bit for bit, at a fraction of its cost (see
    :func:`voxel_downsample_columns`)."""
    pts = np.asarray(points)
    if len(pts) == 0 or voxel <= 0:
        return np.asarray(pts, dtype=np.float64)
    return voxel_downsample_columns(np.ascontiguousarray(pts.T, dtype=np.float64), voxel)


def voxel_downsample_columns(columns: np.ndarray, voxel: float) -> np.ndarray:
    """:func:`voxel_downsample` of the cloud whose x, y, z are the rows of ``columns`` (3, N) float64:
    the same (M, 3) centroids in the same order, bit for bit.

    The centroids are numpy sums (``np.bincount`` adds a voxel's points in input order, in float64,
    as Open3D does) over Open3D's voxel index (``floor((p - (min - voxel / 2)) / voxel)``). Open3D
    emits the voxels in its hash map's order, which depends only on the sequence of distinct voxels
    in order of first appearance; so Open3D is run on one point per voxel (its centre, in that
    order; a cloud 10-20x smaller) and the output order is taken from there. Equality with
    :func:`voxel_downsample` is tested (tests/perception/test_perception_fast.py).
    """
    cols = [np.ascontiguousarray(columns[j], dtype=np.float64) for j in range(3)]
    n = len(cols[0])
    if n == 0 or voxel <= 0:
        return np.stack(cols, 1)
    origin = np.array([c.min() for c in cols]) - voxel * 0.5
    # the largest index from the largest coordinate (floor of a monotonic function)
    dims = np.floor((np.array([c.max() for c in cols]) - origin) / voxel).astype(np.int64) + 1
    n_cells = int(dims[0]) * int(dims[1]) * int(dims[2])
    keys = []
    for j in range(3):
        k = cols[j] - origin[j]
        k /= voxel
        np.floor(k, out=k)
        keys.append(k.astype(np.int64))
    remap: np.ndarray | None = None
    if n_cells <= DENSE_GRID_CELLS:
        lin = keys[0] * dims[1]
        lin += keys[1]
        lin *= dims[2]
        lin += keys[2]
        counts_dense = np.bincount(lin, minlength=n_cells)
        occupied = np.flatnonzero(counts_dense)
        counts = counts_dense[occupied]
        del counts_dense
        remap = np.empty(n_cells, np.int64)
        remap[occupied] = np.arange(len(occupied))
        vid = remap[lin]
        del lin
    else:  # a huge extent for the voxel size: sort instead of a dense grid
        _, vid, counts = np.unique(np.stack(keys, 1), axis=0, return_inverse=True, return_counts=True)
        vid = vid.ravel()
    m = len(counts)
    centroids = np.empty((m, 3))
    for j in range(3):
        centroids[:, j] = np.bincount(vid, weights=cols[j], minlength=m)
    centroids /= counts[:, None].astype(np.float64)
    first = np.full(m, n, np.int64)
    np.minimum.at(first, vid, np.arange(n))
    seen = np.stack([k[np.sort(first)] for k in keys], 1)  # one key per voxel, by first appearance
    # Open3D on one point per voxel (the voxel's centre), in order of first appearance: its output
    # order is the full cloud's
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(origin + (seen + 0.5) * voxel))
    out = np.asarray(pcd.voxel_down_sample(voxel).points)
    if len(out) != m:  # not seen on any cloud; the plain path is the reference
        return voxel_downsample(np.stack(cols, 1), voxel)
    out_keys = np.floor((out - origin) / voxel).astype(np.int64)
    if remap is not None:
        typed: np.ndarray = centroids[
            remap[(out_keys[:, 0] * dims[1] + out_keys[:, 1]) * dims[2] + out_keys[:, 2]]
        ]
        return typed
    by_first = np.argsort(first, kind="stable")
    typed_first: np.ndarray = centroids[by_first[_rows_in(out_keys, seen)]]
    return typed_first


def _rows_in(query: np.ndarray, table: np.ndarray) -> np.ndarray:
    """For each row of ``query`` (M, 3) int, its index in ``table`` (M, 3) int (the same set of rows)."""
    lo = table.min(axis=0)
    span = table.max(axis=0) - lo + 1
    t = ((table[:, 0] - lo[0]) * span[1] + (table[:, 1] - lo[1])) * span[2] + (table[:, 2] - lo[2])
    q = ((query[:, 0] - lo[0]) * span[1] + (query[:, 1] - lo[1])) * span[2] + (query[:, 2] - lo[2])
    order = np.argsort(t)
    typed: np.ndarray = order[np.searchsorted(t[order], q)]
    return typed


def observed_floor_cells(
    points: np.ndarray, cell: float = FLOOR_CELL, floor_z: float = FLOOR_Z
) -> np.ndarray:
    """The observed floor of a cloud: (K, 2) int32 unique cells ``floor(x / cell), floor(y / cell)``
    of the points with |z| < floor_z (``hcviz.memory.lattice_cells`` puts any xy on a lattice)."""
    if len(points) == 0:
        return np.zeros((0, 2), np.int32)
    p = points[np.abs(points[:, 2]) < floor_z]
    if len(p) == 0:
        return np.zeros((0, 2), np.int32)
    cells = np.floor(p[:, :2] / cell).astype(np.int32)
    return np.unique(cells, axis=0).astype(np.int32)


def observed_floor_cells_fast(
    points: np.ndarray, cell: float = FLOOR_CELL, floor_z: float = FLOOR_Z
) -> np.ndarray:
    """:func:`observed_floor_cells`, the same array: the unique rows found as unique int64 keys
    (row-major over the cells' bounding box, so sorted the same way) instead of ``np.unique(axis=0)``."""
    if len(points) == 0:
        return np.zeros((0, 2), np.int32)
    p = points[np.abs(points[:, 2]) < floor_z]
    if len(p) == 0:
        return np.zeros((0, 2), np.int32)
    cells = np.floor(p[:, :2] / cell).astype(np.int32).astype(np.int64)
    lo = cells.min(axis=0)
    span = int(cells[:, 1].max() - lo[1]) + 1
    keys = np.unique((cells[:, 0] - lo[0]) * span + (cells[:, 1] - lo[1]))
    out = np.empty((len(keys), 2), np.int32)
    out[:, 0] = keys // span + lo[0]
    out[:, 1] = keys % span + lo[1]
    return out
