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
    return pts @ t[:3, :3].T + t[:3, 3]


def fuse_frames(frames: list[Frame], stride: int, max_range: float) -> np.ndarray:
    """(N, 3) float32 map-frame cloud of all frames (no downsampling)."""
    parts = [frame_points(f, stride, max_range) for f in frames]
    parts = [p for p in parts if len(p)]
    return np.concatenate(parts) if parts else np.zeros((0, 3), np.float32)


def voxel_downsample(points: np.ndarray, voxel: float) -> np.ndarray:
    """(M, 3) float64 voxel-grid centroids (Open3D)."""
    if len(points) == 0 or voxel <= 0:
        return np.asarray(points, dtype=np.float64)
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, dtype=np.float64)))
    return np.asarray(pcd.voxel_down_sample(voxel).points)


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
