"""The robot's patrol: which waypoint it sweeps when, and the static occupancy map it navigates by.

The KTH robot patrolled around the clock; ``patrol_schedule`` spreads ``sweeps_per_day`` sweeps
evenly over each day and visits the waypoints round-robin, shifted by one each day, so every
waypoint is swept at many different hours of the day (nights and weekends included).
"""

from __future__ import annotations

import datetime as dt
from dataclasses import dataclass

import numpy as np
import shapely
from shapely.geometry import LineString, Polygon

from hcviz.recording.types import OccupancyMap
from hcviz.sim.world import Waypoint, World

PANS: list[float] = [float(p) for p in range(-160, 161, 20)]
PAN_TILT_PATTERNS: dict[str, list[tuple[float, float]]] = {
    "complete": [(pan, tilt) for tilt in (-30.0, 0.0, 30.0) for pan in PANS],
    "medium": [(pan, -30.0) for pan in PANS],
}
"""Camera (pan, tilt) in degrees for each frame of a sweep: the KTH robot's patterns."""
FRAME_INTERVAL_S = 1.2
"""Seconds between two frames of a sweep (the pan-tilt unit moves, settles, captures)."""


def sweep_duration(pattern: str) -> float:
    """Seconds a sweep of ``pattern`` takes (complete: 61.2 s, medium: 20.4 s)."""
    if pattern not in PAN_TILT_PATTERNS:
        raise ValueError(f"unknown pan-tilt pattern {pattern!r} (known: {', '.join(PAN_TILT_PATTERNS)})")
    return len(PAN_TILT_PATTERNS[pattern]) * FRAME_INTERVAL_S


@dataclass(frozen=True)
class PlannedSweep:
    sweep_id: int
    waypoint: Waypoint
    start_t: float
    """Seconds since the epoch (UTC) of the first frame."""
    pattern: str

    @property
    def frames(self) -> list[tuple[float, float]]:
        """(pan, tilt) degrees of each frame."""
        return PAN_TILT_PATTERNS[self.pattern]

    @property
    def frame_times(self) -> list[float]:
        """Epoch seconds of each frame."""
        return [self.start_t + i * FRAME_INTERVAL_S for i in range(len(self.frames))]

    @property
    def end_t(self) -> float:
        return self.start_t + sweep_duration(self.pattern)


def start_epoch(start_date: str) -> float:
    """Epoch seconds of ``start_date`` (YYYY-MM-DD) at 00:00 UTC."""
    try:
        d = dt.date.fromisoformat(start_date)
    except (TypeError, ValueError):
        raise ValueError(f"start date must be YYYY-MM-DD, got {start_date!r}") from None
    return dt.datetime(d.year, d.month, d.day, tzinfo=dt.UTC).timestamp()


def default_sweeps_per_day(world: World) -> int:
    """The world's own default (the replica: 24), else 4 per waypoint."""
    return world.patrol_sweeps_per_day or 4 * max(1, len(world.waypoints))


def patrol_schedule(
    world: World,
    days: int,
    seed: int,
    *,
    pattern: str = "complete",
    sweeps_per_day: int | None = None,
    start_date: str = "2026-03-02",
) -> list[PlannedSweep]:
    """The sweeps of ``days`` days of patrol, in time order, ids 0, 1, ...

    Day ``d`` has ``sweeps_per_day`` slots of equal length; slot ``j`` sweeps waypoint
    ``(j + d) mod n`` and starts at a seeded random offset within its first ten minutes.
    """
    if not world.waypoints:
        raise ValueError(f"world {world.name!r} has no waypoints to patrol")
    if days < 0:
        raise ValueError(f"days must be >= 0, got {days}")
    duration = sweep_duration(pattern)
    spd = sweeps_per_day if sweeps_per_day is not None else default_sweeps_per_day(world)
    if spd < 1:
        raise ValueError(f"sweeps_per_day must be >= 1, got {spd}")
    slot = 86400.0 / spd
    if slot < duration + 5.0:
        raise ValueError(f"{spd} sweeps a day do not fit: a {pattern} sweep takes {duration:.1f} s")
    t0 = start_epoch(start_date)
    n = len(world.waypoints)
    rng = np.random.default_rng([int(seed) & 0xFFFFFFFF, 0x9A7, days, spd])
    max_jitter = min(600.0, slot - duration - 5.0)
    out: list[PlannedSweep] = []
    for d in range(days):
        offsets = rng.uniform(0.0, max_jitter, size=spd)
        for j in range(spd):
            wp = world.waypoints[(j + d) % n]
            start = t0 + d * 86400.0 + j * slot + float(offsets[j])
            out.append(PlannedSweep(len(out), wp, round(start, 3), pattern))
    return out


def occupancy_map(world: World, resolution: float = 0.05) -> OccupancyMap:
    """The static map: walls, tables and surfaces occupied (100), room floors free (0), outside
    unknown (-1). Chairs and people move, so they are not in it. Row 0 is at the origin's y."""
    if resolution <= 0:
        raise ValueError(f"resolution must be > 0, got {resolution}")
    xmin, ymin, xmax, ymax = world.bounds()
    margin = 0.5
    ox = np.floor((xmin - margin) / resolution) * resolution
    oy = np.floor((ymin - margin) / resolution) * resolution
    cols = int(np.ceil((xmax + margin - ox) / resolution))
    rows = int(np.ceil((ymax + margin - oy) / resolution))
    xs = ox + (np.arange(cols) + 0.5) * resolution
    ys = oy + (np.arange(rows) + 0.5) * resolution
    gx, gy = np.meshgrid(xs, ys)
    data = np.full((rows, cols), -1, dtype=np.int8)
    floor = shapely.union_all([Polygon(r.polygon) for r in world.rooms])
    data[shapely.contains_xy(floor, gx, gy)] = 0
    solids = [
        LineString([(w.x0, w.y0), (w.x1, w.y1)]).buffer(
            max(w.thickness / 2, 0.75 * resolution), cap_style="flat"
        )
        for w in world.walls
    ]
    solids += [Polygon(t.polygon) for t in world.tables] + [Polygon(s.polygon) for s in world.surfaces]
    if solids:
        occ = shapely.union_all(solids)
        # a cell is occupied when its centre is within a quarter cell of a solid (thin walls stay closed)
        data[shapely.intersects_xy(occ.buffer(resolution * 0.25), gx, gy)] = 100
    return OccupancyMap(data=data, resolution=float(resolution), origin_xy=(float(ox), float(oy)))
