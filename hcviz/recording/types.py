"""What a recording yields: sweeps of RGB-D frames with their resolved poses."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from hcviz.geometry import CameraIntrinsics

# Names used by the simulator and expected (by default) of real recordings; see README.
MAP_FRAME = "map"
ODOM_FRAME = "odom"
BASE_FRAME = "base_link"
CAMERA_OPTICAL_FRAME = "head_xtion_rgb_optical_frame"


@dataclass
class Frame:
    """One RGB-D frame of a sweep."""

    stamp_ns: int
    color: np.ndarray
    """(H, W, 3) uint8 RGB."""
    depth: np.ndarray
    """(H, W) float32 metres, NaN where missing."""
    intrinsics: CameraIntrinsics
    T_map_camera: np.ndarray
    """4x4 map → camera optical frame pose, resolved from /tf + /tf_static at ``stamp_ns``."""
    index: int = 0
    camera_frame: str = CAMERA_OPTICAL_FRAME


@dataclass
class Sweep:
    """One pan-tilt sweep at a waypoint."""

    sweep_id: int
    waypoint: str
    start_ns: int
    end_ns: int
    frames: list[Frame] = field(default_factory=list)
    pattern: str = "complete"
    warnings: list[str] = field(default_factory=list)
    """Frames skipped while reading (missing transform, undecodable image...)."""

    @property
    def t(self) -> float:
        """Sweep time, seconds since the epoch (its start)."""
        return self.start_ns * 1e-9


@dataclass(frozen=True)
class StampedTransform:
    """A transform to publish on /tf or /tf_static: ``matrix`` is T_parent_child."""

    parent: str
    child: str
    matrix: np.ndarray
    stamp_ns: int = 0


@dataclass(frozen=True)
class OccupancyMap:
    """A 2D occupancy grid (nav_msgs/OccupancyGrid): -1 unknown, 0 free, 100 occupied."""

    data: np.ndarray
    """(rows, cols) int8, row 0 at origin y."""
    resolution: float
    origin_xy: tuple[float, float]


@dataclass(frozen=True)
class SweepInfo:
    """One entry of a recording's sweep index (from the ``/hcviz/sweep`` marker topic)."""

    sweep_id: int
    waypoint: str
    start_ns: int
    end_ns: int
    pattern: str = "complete"

    @property
    def t(self) -> float:
        """Sweep time, seconds since the epoch (its start)."""
        return self.start_ns * 1e-9
