"""The world model of the office simulator (static layout + who uses what).

A world is plain data; ``hcviz.sim.worldfile`` reads and validates its JSON form
(docs/world-format.md). Dynamics (chairs moving, people's schedules) live in
``hcviz.sim.dynamics``; rendering in ``hcviz.sim.render``.
Coordinates: map frame, metres, z up, floor at z = 0.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

RoomKind = Literal["office", "meeting", "kitchen", "storage", "corridor"]
TableKind = Literal["desk", "meeting", "counter", "kitchen_table", "storage"]
SurfaceKind = Literal["safebox", "cabinet", "coffee_table", "shelf"]

Point2 = tuple[float, float]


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
