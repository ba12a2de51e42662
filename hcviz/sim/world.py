"""The world model of the office simulator (static layout + who uses what).

A world is plain data; ``hcviz.sim.worldfile`` reads and validates its JSON form
(docs/world-format.md). Dynamics (chairs moving, people's schedules) live in
``hcviz.sim.dynamics``; rendering in ``hcviz.sim.render``.
Coordinates: map frame, metres, z up, floor at z = 0. Angles (yaw) in radians, counter-clockwise
from +x. A chair's yaw is the direction a person sitting on it faces (towards its table); a person's
yaw is the direction they face. Hours of the day are UTC hours (0–24).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

import shapely
from shapely.geometry import LineString, MultiLineString, Point, Polygon

RoomKind = Literal["office", "meeting", "kitchen", "storage", "corridor"]
TableKind = Literal["desk", "meeting", "counter", "kitchen_table", "storage"]
SurfaceKind = Literal["safebox", "cabinet", "coffee_table", "shelf"]

ROOM_KINDS: tuple[RoomKind, ...] = ("office", "meeting", "kitchen", "storage", "corridor")
TABLE_KINDS: tuple[TableKind, ...] = ("desk", "meeting", "counter", "kitchen_table", "storage")
SURFACE_KINDS: tuple[SurfaceKind, ...] = ("safebox", "cabinet", "coffee_table", "shelf")

Point2 = tuple[float, float]

# Physical sizes shared by dynamics, the renderer and the truth (metres).
CHAIR_SIZE = 0.5
"""A chair's footprint is a CHAIR_SIZE x CHAIR_SIZE square centred on (x, y), turned by yaw."""
CHAIR_SEAT_HEIGHT = 0.45
CHAIR_BACK_HEIGHT = 0.9
CHAIR_RADIUS = CHAIR_SIZE / math.sqrt(2.0)
"""Circumradius of the chair footprint: a chair centre this far from a table never touches it."""
PERSON_RADIUS = 0.25
PERSON_HEIGHT = 1.75
ROBOT_RADIUS = 0.3
WAYPOINT_CLEARANCE = 0.8
"""Waypoints keep at least this distance from tables and surfaces."""


@dataclass(frozen=True)
class Room:
    name: str
    kind: RoomKind
    polygon: list[Point2]
    """Floor outline, counter-clockwise."""


@dataclass(frozen=True)
class Wall:
    """A straight wall segment from (x0, y0) to (x1, y1)."""

    x0: float
    y0: float
    x1: float
    y1: float
    height: float = 2.5
    thickness: float = 0.1


@dataclass(frozen=True)
class Door:
    """A gap of ``width`` metres in the walls, centred on (x, y) (on a room boundary)."""

    x: float
    y: float
    width: float = 1.0


@dataclass(frozen=True)
class Table:
    """A tabletop people may use: a convex top polygon at ``height`` on legs."""

    id: str
    room: str
    kind: TableKind
    polygon: list[Point2]
    height: float
    used: bool = True
    """Whether people use it (a storage table nobody uses: False)."""


@dataclass(frozen=True)
class Surface:
    """A flat surface that is not a table (safebox, cabinet, coffee table, shelf): a solid box."""

    id: str
    room: str
    kind: SurfaceKind
    polygon: list[Point2]
    height: float


@dataclass(frozen=True)
class Chair:
    """A chair's home: the table it belongs to and its nominal pose."""

    id: str
    table: str
    x: float
    y: float
    yaw: float


@dataclass(frozen=True)
class Person:
    """Someone who works here: a home desk (table id) and a chair they sit on."""

    id: str
    desk: str
    chair: str | None = None
    arrive_hour: float = 8.5
    leave_hour: float = 17.0
    breaks: list[tuple[float, float]] = field(
        default_factory=lambda: [(10.25, 0.25), (12.0, 0.5), (15.0, 0.2)]
    )
    """Kitchen breaks as (start hour, duration in hours)."""
    workdays: list[int] = field(default_factory=lambda: [0, 1, 2, 3, 4])
    """Days of the week this person works (0 = Monday)."""
    absence_rate: float = 0.08
    """Probability of missing a workday (holiday, sick, travel)."""


@dataclass(frozen=True)
class Meeting:
    """A recurring meeting at a (meeting) table."""

    id: str
    table: str
    weekdays: list[int]
    start_hour: float
    duration_h: float
    attendees: list[str]


@dataclass(frozen=True)
class Waypoint:
    id: str
    room: str
    x: float
    y: float


@dataclass(frozen=True)
class World:
    name: str
    rooms: list[Room]
    walls: list[Wall]
    tables: list[Table]
    surfaces: list[Surface] = field(default_factory=list)
    chairs: list[Chair] = field(default_factory=list)
    people: list[Person] = field(default_factory=list)
    waypoints: list[Waypoint] = field(default_factory=list)
    seed: int = 0
    doors: list[Door] = field(default_factory=list)
    meetings: list[Meeting] = field(default_factory=list)
    patrol_sweeps_per_day: int | None = None
    """Default sweeps a day for ``patrol_schedule`` (None: 4 x number of waypoints)."""

    def bounds(self) -> tuple[float, float, float, float]:
        """(xmin, ymin, xmax, ymax) of all rooms."""
        xs = [p[0] for r in self.rooms for p in r.polygon]
        ys = [p[1] for r in self.rooms for p in r.polygon]
        return min(xs), min(ys), max(xs), max(ys)

    def table(self, table_id: str) -> Table:
        for t in self.tables:
            if t.id == table_id:
                return t
        raise KeyError(table_id)

    def room(self, name: str) -> Room:
        for r in self.rooms:
            if r.name == name:
                return r
        raise KeyError(name)

    def chair(self, chair_id: str) -> Chair:
        for c in self.chairs:
            if c.id == chair_id:
                return c
        raise KeyError(chair_id)

    def person(self, person_id: str) -> Person:
        for p in self.people:
            if p.id == person_id:
                return p
        raise KeyError(person_id)

    def waypoint(self, waypoint_id: str) -> Waypoint:
        for w in self.waypoints:
            if w.id == waypoint_id:
                return w
        raise KeyError(waypoint_id)

    def used_tables(self) -> list[Table]:
        """The tables people use (those that get a reference region)."""
        return [t for t in self.tables if t.used]

    def chairs_of(self, table_id: str) -> list[Chair]:
        """The chairs whose home is ``table_id``."""
        return [c for c in self.chairs if c.table == table_id]


def chair_footprint(x: float, y: float, yaw: float, size: float = CHAIR_SIZE) -> list[Point2]:
    """The chair's square footprint (counter-clockwise corners) at pose (x, y, yaw)."""
    c, s = math.cos(yaw), math.sin(yaw)
    h = size / 2.0
    return [(x + c * dx - s * dy, y + s * dx + c * dy) for dx, dy in ((-h, -h), (h, -h), (h, h), (-h, h))]


def rect(x0: float, y0: float, x1: float, y1: float) -> list[Point2]:
    """Counter-clockwise axis-aligned rectangle."""
    return [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]


def walls_from_rooms(
    rooms: list[Room], doors: list[Door], height: float = 2.5, thickness: float = 0.1
) -> list[Wall]:
    """Wall segments on every room boundary (shared boundaries once), with a gap at each door."""
    lines = shapely.union_all([Polygon(r.polygon).exterior for r in rooms])
    for d in doors:
        lines = lines.difference(Point(d.x, d.y).buffer(d.width / 2.0, cap_style="square"))
    lines = shapely.line_merge(lines) if not lines.is_empty else lines
    parts = list(lines.geoms) if isinstance(lines, MultiLineString) or hasattr(lines, "geoms") else [lines]
    walls: list[Wall] = []
    for part in parts:
        if not isinstance(part, LineString) or part.length < 1e-6:
            continue
        coords = [tuple(c) for c in part.coords]
        # merge collinear consecutive segments
        pts = [coords[0]]
        for c in coords[1:]:
            if len(pts) >= 2:
                (ax, ay), (bx, by) = pts[-2], pts[-1]
                cross = (bx - ax) * (c[1] - ay) - (by - ay) * (c[0] - ax)
                if abs(cross) < 1e-9:
                    pts[-1] = c
                    continue
            pts.append(c)
        for (x0, y0), (x1, y1) in zip(pts[:-1], pts[1:]):
            if math.hypot(x1 - x0, y1 - y0) > 1e-6:
                walls.append(Wall(round(x0, 4), round(y0, 4), round(x1, 4), round(y1, 4), height, thickness))
    walls.sort(key=lambda w: (w.x0, w.y0, w.x1, w.y1))
    return walls
