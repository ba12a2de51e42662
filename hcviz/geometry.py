"""Poses, quaternions and cameras.

Conventions: poses are 4x4 homogeneous matrices ``T_a_b`` mapping points in frame ``b`` to frame
``a``. ROS quaternions are (x, y, z, w); viser wants (w, x, y, z): convert only through
:func:`xyzw_to_wxyz` here. Camera optical frames follow ROS (z forward, x right, y down).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt


def quat_xyzw_to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrix of a unit quaternion in ROS order (x, y, z, w)."""
    x, y, z, w = np.asarray(q, dtype=np.float64) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def matrix_to_quat_xyzw(r: np.ndarray) -> np.ndarray:
    """Unit quaternion (x, y, z, w) of a rotation matrix, w >= 0."""
    m = np.asarray(r, dtype=np.float64)[:3, :3]
    tr = np.trace(m)
    if tr > 0:
        s = np.sqrt(tr + 1.0) * 2
        w, x, y, z = 0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2]) * 2
        w, x, y, z = (m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s
    elif m[1, 1] > m[2, 2]:
        s = np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2]) * 2
        w, x, y, z = (m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s
    else:
        s = np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1]) * 2
        w, x, y, z = (m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s
    q = np.array([x, y, z, w])
    q /= np.linalg.norm(q)
    return -q if q[3] < 0 else q


def xyzw_to_wxyz(q: np.ndarray) -> np.ndarray:
    """ROS (x, y, z, w) → viser (w, x, y, z). The only place the two orders meet."""
    q = np.asarray(q, dtype=np.float64)
    return np.array([q[3], q[0], q[1], q[2]])


def make_pose(rotation: npt.ArrayLike, translation: npt.ArrayLike) -> np.ndarray:
    """4x4 pose from a 3x3 rotation and a translation."""
    t = np.eye(4)
    t[:3, :3] = rotation
    t[:3, 3] = translation
    return t


def rot_z(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rot_y(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_x(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


# Rotation from a camera *link* frame (x forward, y left, z up) to its *optical* frame
# (z forward, x right, y down): T_link_optical.
R_LINK_OPTICAL = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def pan_tilt_camera_pose(x: float, y: float, height: float, pan_rad: float, tilt_rad: float) -> np.ndarray:
    """T_map_camera (optical frame) of a pan-tilt head at (x, y, height); positive tilt looks down."""
    t_map_link = make_pose(rot_z(pan_rad) @ rot_y(tilt_rad), np.array([x, y, height]))
    pose: np.ndarray = t_map_link @ make_pose(R_LINK_OPTICAL, np.zeros(3))
    return pose


def transform_points(t: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply a 4x4 pose to (N, 3) points."""
    out: np.ndarray = points @ t[:3, :3].T + t[:3, 3]
    return out


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole intrinsics (pixels), as in sensor_msgs/CameraInfo."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    @classmethod
    def xtion(cls, width: int = 640, height: int = 480) -> CameraIntrinsics:
        """An Asus Xtion-like camera (58° horizontal field of view), scaled to the size."""
        s = width / 640.0
        return cls(width, height, 525.0 * s, 525.0 * s, (width - 1) / 2.0, (height - 1) / 2.0)

    @property
    def K(self) -> np.ndarray:  # noqa: N802 - the usual name
        return np.array([[self.fx, 0, self.cx], [0, self.fy, self.cy], [0, 0, 1.0]])

    def scaled(self, factor: float) -> CameraIntrinsics:
        """Intrinsics of the image resized by ``factor``."""
        return CameraIntrinsics(
            int(round(self.width * factor)),
            int(round(self.height * factor)),
            self.fx * factor,
            self.fy * factor,
            (self.cx + 0.5) * factor - 0.5,
            (self.cy + 0.5) * factor - 0.5,
        )

    def ray_directions(self, stride: int = 1) -> np.ndarray:
        """(H', W', 3) optical-frame directions with z = 1 for every ``stride``-th pixel."""
        us = np.arange(0, self.width, stride, dtype=np.float64)
        vs = np.arange(0, self.height, stride, dtype=np.float64)
        u, v = np.meshgrid(us, vs)
        return np.stack([(u - self.cx) / self.fx, (v - self.cy) / self.fy, np.ones_like(u)], axis=-1)

    def backproject(self, depth: np.ndarray, stride: int = 1) -> np.ndarray:
        """(N, 3) optical-frame points of the finite, positive depth pixels (metres)."""
        d = depth[::stride, ::stride].astype(np.float64)
        rays = self.ray_directions(stride)
        valid = np.isfinite(d) & (d > 0)
        points: np.ndarray = rays[valid] * d[valid][:, None]
        return points
