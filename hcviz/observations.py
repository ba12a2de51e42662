"""The observation records perception produces, memory stores and reasoning consumes.

``Observation`` is one record (what perception emits, what the store writes).
``ObservationBatch`` is the columnar form a store query returns: numpy arrays, no per-row objects;
polygons are flattened (``poly_coords`` with ``poly_offsets``, like a ragged array).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

Kind = Literal["tabletop", "chair", "person"]
KINDS: tuple[Kind, ...] = ("tabletop", "chair", "person")


@dataclass
class Observation:
    """One perceived object in the map frame.

    tabletop: a horizontal plane *candidate* (rules are applied later); ``polygon`` is its convex
    hull, ``z`` its height, ``angle_deg`` its normal's angle from vertical, ``n_points`` inliers.
    chair / person: ``polygon`` is the floor footprint (convex), (x, y, z) the 3D centroid,
    ``score`` the detector score; ``meta`` may hold the image box and frame index.
    """

    kind: Kind
    sweep_id: int
    waypoint: str
    t: float
    """Seconds since the epoch."""
    x: float
    y: float
    z: float
    score: float
    polygon: np.ndarray
    """(N, 2) map-frame xy, convex, counter-clockwise."""
    area: float = 0.0
    angle_deg: float = 0.0
    n_points: int = 0
    meta: dict[str, Any] = field(default_factory=dict)


@dataclass
class ObservationBatch:
    """Columnar observations (the result of a store query)."""

    id: np.ndarray
    kind: np.ndarray
    """(N,) str (object array or unicode)."""
    sweep_id: np.ndarray
    t: np.ndarray
    xyz: np.ndarray
    """(N, 3) float64."""
    score: np.ndarray
    area: np.ndarray
    angle_deg: np.ndarray
    n_points: np.ndarray
    poly_coords: np.ndarray
    """(M, 2) float64, all polygons concatenated."""
    poly_offsets: np.ndarray
    """(N + 1,) int64: polygon i is poly_coords[poly_offsets[i]:poly_offsets[i + 1]]."""
    waypoint: np.ndarray | None = None

    def __len__(self) -> int:
        return int(self.id.shape[0])

    def polygon(self, i: int) -> np.ndarray:
        return self.poly_coords[self.poly_offsets[i] : self.poly_offsets[i + 1]]

    def select(self, mask: np.ndarray) -> ObservationBatch:
        """The rows where ``mask`` (bool or index array) holds."""
        idx = np.asarray(mask)
        idx = np.flatnonzero(idx) if idx.dtype == bool else idx.astype(np.int64, copy=False)
        starts = self.poly_offsets[idx]
        lengths = self.poly_offsets[idx + 1] - starts
        offsets = np.zeros(len(idx) + 1, np.int64)
        np.cumsum(lengths, out=offsets[1:])
        gather = np.repeat(starts - offsets[:-1], lengths) + np.arange(int(offsets[-1]), dtype=np.int64)
        return ObservationBatch(
            id=self.id[idx],
            kind=self.kind[idx],
            sweep_id=self.sweep_id[idx],
            t=self.t[idx],
            xyz=self.xyz[idx],
            score=self.score[idx],
            area=self.area[idx],
            angle_deg=self.angle_deg[idx],
            n_points=self.n_points[idx],
            poly_coords=self.poly_coords[gather].reshape(-1, 2),
            poly_offsets=offsets,
            waypoint=None if self.waypoint is None else self.waypoint[idx],
        )

    @classmethod
    def empty(cls) -> ObservationBatch:
        z = np.zeros(0)
        return cls(
            id=np.zeros(0, np.int64),
            kind=np.zeros(0, dtype=object),
            sweep_id=np.zeros(0, np.int64),
            t=z,
            xyz=np.zeros((0, 3)),
            score=z,
            area=z,
            angle_deg=z,
            n_points=np.zeros(0, np.int64),
            poly_coords=np.zeros((0, 2)),
            poly_offsets=np.zeros(1, np.int64),
            waypoint=np.zeros(0, dtype=object),
        )

    @classmethod
    def from_observations(cls, obs: list[Observation]) -> ObservationBatch:
        """Columnar form of a list of records (perception output, tests)."""
        if not obs:
            return cls.empty()
        polys = [np.asarray(o.polygon, dtype=np.float64).reshape(-1, 2) for o in obs]
        lengths = np.array([len(p) for p in polys], dtype=np.int64)
        return cls(
            id=np.arange(len(obs), dtype=np.int64),
            kind=np.array([o.kind for o in obs], dtype=object),
            sweep_id=np.array([o.sweep_id for o in obs], dtype=np.int64),
            t=np.array([o.t for o in obs], dtype=np.float64),
            xyz=np.array([[o.x, o.y, o.z] for o in obs], dtype=np.float64),
            score=np.array([o.score for o in obs], dtype=np.float64),
            area=np.array([o.area for o in obs], dtype=np.float64),
            angle_deg=np.array([o.angle_deg for o in obs], dtype=np.float64),
            n_points=np.array([o.n_points for o in obs], dtype=np.int64),
            poly_coords=np.concatenate(polys) if lengths.sum() else np.zeros((0, 2)),
            poly_offsets=np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64),
            waypoint=np.array([o.waypoint for o in obs], dtype=object),
        )
