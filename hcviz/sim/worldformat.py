"""The world file's JSON form: a World to and from its dict, with validation (format in
docs/world-format.md).

Validation errors are :class:`hcviz.errors.WorldFileError` with one line naming the file, the field
path and the problem, e.g. ``office.json: tables[3].height: must be a number > 0, got 'abc'``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Literal, NoReturn, TypeVar, cast, overload

import shapely
from shapely.geometry import Point, Polygon

from hcviz.errors import WorldFileError
from hcviz.sim.world import (
    ROOM_KINDS,
    SURFACE_KINDS,
    TABLE_KINDS,
    Chair,
    Door,
    Meeting,
    Person,
    Room,
    Surface,
    Table,
    Wall,
    Waypoint,
    World,
    walls_from_rooms,
)

FORMAT_NAME = "hcviz-world"
FORMAT_VERSION = 1
_INSIDE_TOLERANCE = 0.02
"""Furniture and waypoints may stick out of their room by at most this much (m)."""


def world_to_dict(world: World) -> dict[str, Any]:
    """The JSON-able form of ``world`` (the world file format)."""

    def poly(p: list[tuple[float, float]]) -> list[list[float]]:
        return [[float(x), float(y)] for x, y in p]

    return {
        "format": FORMAT_NAME,
        "version": FORMAT_VERSION,
        "name": world.name,
        "seed": world.seed,
        "patrol_sweeps_per_day": world.patrol_sweeps_per_day,
        "rooms": [{"name": r.name, "kind": r.kind, "polygon": poly(r.polygon)} for r in world.rooms],
        "doors": [{"x": d.x, "y": d.y, "width": d.width} for d in world.doors],
        "walls": [
            {"x0": w.x0, "y0": w.y0, "x1": w.x1, "y1": w.y1, "height": w.height, "thickness": w.thickness}
            for w in world.walls
        ],
        "tables": [
            {
                "id": t.id,
                "room": t.room,
                "kind": t.kind,
                "polygon": poly(t.polygon),
                "height": t.height,
                "used": t.used,
            }
            for t in world.tables
        ],
        "surfaces": [
            {"id": s.id, "room": s.room, "kind": s.kind, "polygon": poly(s.polygon), "height": s.height}
            for s in world.surfaces
        ],
        "chairs": [{"id": c.id, "table": c.table, "x": c.x, "y": c.y, "yaw": c.yaw} for c in world.chairs],
        "people": [
            {
                "id": p.id,
                "desk": p.desk,
                "chair": p.chair,
                "arrive_hour": p.arrive_hour,
                "leave_hour": p.leave_hour,
                "breaks": [[a, b] for a, b in p.breaks],
                "workdays": list(p.workdays),
                "absence_rate": p.absence_rate,
            }
            for p in world.people
        ],
        "meetings": [
            {
                "id": m.id,
                "table": m.table,
                "weekdays": list(m.weekdays),
                "start_hour": m.start_hour,
                "duration_h": m.duration_h,
                "attendees": list(m.attendees),
            }
            for m in world.meetings
        ],
        "waypoints": [{"id": w.id, "room": w.room, "x": w.x, "y": w.y} for w in world.waypoints],
    }


def world_from_dict(d: dict[str, Any], source: str = "<dict>") -> World:
    """Validate the world-file dict ``d`` and build the World (polygons made counter-clockwise).

    Raises :class:`WorldFileError` naming ``source``, the field path and the problem.
    """
    return _Reader(source).world(d)


# -------------------------------------------------------------------------------------- validation


def _fmt(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 40 else text[:37] + "..."


_K = TypeVar("_K", bound=str)


class _Reader:
    """Walks a world dict, building dataclasses; every error names the field path."""

    def __init__(self, source: str) -> None:
        self.source = source

    def fail(self, path: str, problem: str) -> NoReturn:
        raise WorldFileError(f"{self.source}: {path}: {problem}")

    # -- primitives
    def obj(self, v: Any, path: str) -> dict[str, Any]:
        if not isinstance(v, dict):
            self.fail(path, f"must be an object, got {_fmt(v)}")
        return v

    def get(self, d: dict[str, Any], key: str, path: str, required: bool = True, default: Any = None) -> Any:
        if key not in d or (d[key] is None and required):
            if required:
                self.fail(f"{path}.{key}" if path else key, "missing required field")
            return default
        return d[key]

    @overload
    def string(
        self, d: dict[str, Any], key: str, path: str, required: Literal[True] = True, default: None = None
    ) -> str: ...
    @overload
    def string(self, d: dict[str, Any], key: str, path: str, required: bool, default: str) -> str: ...
    @overload
    def string(
        self, d: dict[str, Any], key: str, path: str, required: bool, default: None = None
    ) -> str | None: ...
    def string(
        self, d: dict[str, Any], key: str, path: str, required: bool = True, default: str | None = None
    ) -> str | None:
        v = self.get(d, key, path, required, default)
        if v is None and not required:
            return default
        if not isinstance(v, str) or not v:
            self.fail(f"{path}.{key}", f"must be a non-empty string, got {_fmt(v)}")
        return v

    def number(
        self,
        d: dict[str, Any],
        key: str,
        path: str,
        required: bool = True,
        default: float | None = None,
        lo: float | None = None,
        hi: float | None = None,
        lo_open: bool = False,
    ) -> float:
        v = self.get(d, key, path, required, default)
        fp = f"{path}.{key}"
        ok = isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(float(v))
        if ok:
            f = float(v)
            if lo is not None and (f < lo or (lo_open and f <= lo)):
                ok = False
            if hi is not None and f > hi:
                ok = False
        if not ok:
            bits = []
            if lo is not None:
                bits.append(f"{'>' if lo_open else '>='} {lo:g}")
            if hi is not None:
                bits.append(f"<= {hi:g}")
            rng = (" " + " and ".join(bits)) if bits else ""
            self.fail(fp, f"must be a number{rng}, got {_fmt(v)}")
        return float(v)

    def integer(self, v: Any, path: str, lo: int | None = None, hi: int | None = None) -> int:
        if (
            not isinstance(v, int)
            or isinstance(v, bool)
            or (lo is not None and v < lo)
            or (hi is not None and v > hi)
        ):
            rng = f" in {lo}..{hi}" if lo is not None and hi is not None else ""
            self.fail(path, f"must be an integer{rng}, got {_fmt(v)}")
        return int(v)

    def boolean(self, d: dict[str, Any], key: str, path: str, default: bool) -> bool:
        v = d.get(key, default)
        if not isinstance(v, bool):
            self.fail(f"{path}.{key}", f"must be true or false, got {_fmt(v)}")
        return v

    def choice(self, d: dict[str, Any], key: str, path: str, options: tuple[_K, ...]) -> _K:
        v = self.get(d, key, path)
        if v not in options:
            self.fail(f"{path}.{key}", f"must be one of {', '.join(options)}, got {_fmt(v)}")
        return cast(_K, v)  # one of ``options`` (``fail`` raises otherwise)

    def array(self, d: dict[str, Any], key: str, path: str, required: bool = False) -> list[Any]:
        v = self.get(d, key, path, required, [])
        if v is None:
            return []
        if not isinstance(v, list):
            self.fail(f"{path}.{key}" if path else key, f"must be a list, got {_fmt(v)}")
        return v

    def polygon(self, d: dict[str, Any], key: str, path: str, convex: bool) -> list[tuple[float, float]]:
        fp = f"{path}.{key}"
        v = self.get(d, key, path)
        if not isinstance(v, list):
            self.fail(fp, f"must be a list of [x, y] points, got {_fmt(v)}")
        pts: list[tuple[float, float]] = []
        for i, p in enumerate(v):
            if (
                not isinstance(p, list | tuple)
                or len(p) != 2
                or not all(
                    isinstance(c, int | float) and not isinstance(c, bool) and math.isfinite(c) for c in p
                )
            ):
                self.fail(f"{fp}[{i}]", f"must be a point [x, y] of two numbers, got {_fmt(p)}")
            pts.append((float(p[0]), float(p[1])))
        if len(pts) >= 2 and pts[0] == pts[-1]:
            pts = pts[:-1]
        if len(pts) < 3:
            self.fail(fp, f"must have at least 3 points, got {len(pts)}")
        poly = Polygon(pts)
        if poly.convex_hull.area < 1e-6:
            self.fail(fp, "has zero area")
        if not poly.is_valid or poly.area < 1e-6:
            self.fail(fp, "crosses itself (not a simple polygon)")
        if convex and poly.convex_hull.area - poly.area > 1e-6 * max(1.0, poly.area):
            self.fail(fp, "must be convex")
        if not shapely.is_ccw(poly.exterior):
            pts = pts[::-1]
        return pts

    def unique(self, ids: list[str], path: str) -> None:
        seen: set[str] = set()
        for i, x in enumerate(ids):
            if x in seen:
                self.fail(
                    f"{path}[{i}].id" if path != "rooms" else f"{path}[{i}].name", f"duplicate id {x!r}"
                )
            seen.add(x)

    # -- the world
    def world(self, d: Any) -> World:
        d = self.obj(d, "<top level>")
        fmt = d.get("format", FORMAT_NAME)
        if fmt != FORMAT_NAME:
            self.fail("format", f"must be {FORMAT_NAME!r}, got {_fmt(fmt)}")
        version = d.get("version", FORMAT_VERSION)
        if version != FORMAT_VERSION:
            self.fail(
                "version", f"version {_fmt(version)} is not supported (this hcviz reads {FORMAT_VERSION})"
            )
        name = self.string(d, "name", "", required=False, default=Path(self.source).stem or "world")
        seed_v = d.get("seed", 0)
        seed = self.integer(seed_v, "seed", 0, 2**63 - 1)
        spd_v = d.get("patrol_sweeps_per_day")
        spd = None if spd_v is None else self.integer(spd_v, "patrol_sweeps_per_day", 1, 1000)

        rooms = [self.room(r, f"rooms[{i}]") for i, r in enumerate(self.array(d, "rooms", "", required=True))]
        if not rooms:
            self.fail("rooms", "must list at least one room")
        self.unique([r.name for r in rooms], "rooms")
        room_polys = {r.name: Polygon(r.polygon) for r in rooms}

        doors = [self.door(x, f"doors[{i}]") for i, x in enumerate(self.array(d, "doors", ""))]
        if "walls" in d and d["walls"] is not None:
            walls = [self.wall(x, f"walls[{i}]") for i, x in enumerate(self.array(d, "walls", ""))]
        else:
            walls = walls_from_rooms(rooms, doors)

        tables = [self.table(x, f"tables[{i}]") for i, x in enumerate(self.array(d, "tables", ""))]
        surfaces = [self.surface(x, f"surfaces[{i}]") for i, x in enumerate(self.array(d, "surfaces", ""))]
        self.unique([t.id for t in tables], "tables")
        self.unique([s.id for s in surfaces], "surfaces")
        groups: tuple[tuple[str, Sequence[Table | Surface]], ...] = (
            ("tables", tables),
            ("surfaces", surfaces),
        )
        for group, items in groups:
            for i, item in enumerate(items):
                self.in_room(item.room, room_polys, f"{group}[{i}].room")
                if not room_polys[item.room].buffer(_INSIDE_TOLERANCE).contains(Polygon(item.polygon)):
                    self.fail(f"{group}[{i}].polygon", f"is not inside its room {item.room!r}")
        table_ids = {t.id for t in tables}

        chairs = [self.chair(x, f"chairs[{i}]") for i, x in enumerate(self.array(d, "chairs", ""))]
        self.unique([c.id for c in chairs], "chairs")
        for i, c in enumerate(chairs):
            if c.table not in table_ids:
                self.fail(f"chairs[{i}].table", f"unknown table {c.table!r}")
        chair_ids = {c.id for c in chairs}

        people = [self.person(x, f"people[{i}]") for i, x in enumerate(self.array(d, "people", ""))]
        self.unique([p.id for p in people], "people")
        for i, p in enumerate(people):
            if p.desk not in table_ids:
                self.fail(f"people[{i}].desk", f"unknown table {p.desk!r}")
            if p.chair is not None and p.chair not in chair_ids:
                self.fail(f"people[{i}].chair", f"unknown chair {p.chair!r}")
        person_ids = {p.id for p in people}

        meetings = [self.meeting(x, f"meetings[{i}]") for i, x in enumerate(self.array(d, "meetings", ""))]
        self.unique([m.id for m in meetings], "meetings")
        for i, m in enumerate(meetings):
            if m.table not in table_ids:
                self.fail(f"meetings[{i}].table", f"unknown table {m.table!r}")
            for j, a in enumerate(m.attendees):
                if a not in person_ids:
                    self.fail(f"meetings[{i}].attendees[{j}]", f"unknown person {a!r}")

        waypoints = [
            self.waypoint(x, f"waypoints[{i}]") for i, x in enumerate(self.array(d, "waypoints", ""))
        ]
        self.unique([w.id for w in waypoints], "waypoints")
        for i, w in enumerate(waypoints):
            self.in_room(w.room, room_polys, f"waypoints[{i}].room")
            if not room_polys[w.room].buffer(_INSIDE_TOLERANCE).contains(Point(w.x, w.y)):
                self.fail(f"waypoints[{i}]", f"({w.x:g}, {w.y:g}) is not inside its room {w.room!r}")

        return World(
            name=name,
            rooms=rooms,
            walls=walls,
            tables=tables,
            surfaces=surfaces,
            chairs=chairs,
            people=people,
            waypoints=waypoints,
            seed=seed,
            doors=doors,
            meetings=meetings,
            patrol_sweeps_per_day=spd,
        )

    def in_room(self, room: str, rooms: dict[str, Polygon], path: str) -> None:
        if room not in rooms:
            self.fail(path, f"unknown room {room!r}")

    def room(self, v: Any, path: str) -> Room:
        d = self.obj(v, path)
        return Room(
            self.string(d, "name", path),
            self.choice(d, "kind", path, ROOM_KINDS),
            self.polygon(d, "polygon", path, convex=False),
        )

    def door(self, v: Any, path: str) -> Door:
        d = self.obj(v, path)
        return Door(
            self.number(d, "x", path),
            self.number(d, "y", path),
            self.number(d, "width", path, required=False, default=1.0, lo=0.0, lo_open=True),
        )

    def wall(self, v: Any, path: str) -> Wall:
        d = self.obj(v, path)
        w = Wall(
            self.number(d, "x0", path),
            self.number(d, "y0", path),
            self.number(d, "x1", path),
            self.number(d, "y1", path),
            self.number(d, "height", path, required=False, default=2.5, lo=0.0, lo_open=True),
            self.number(d, "thickness", path, required=False, default=0.1, lo=0.0, lo_open=True),
        )
        if math.hypot(w.x1 - w.x0, w.y1 - w.y0) < 1e-6:
            self.fail(path, "has zero length")
        return w

    def table(self, v: Any, path: str) -> Table:
        d = self.obj(v, path)
        return Table(
            self.string(d, "id", path),
            self.string(d, "room", path),
            self.choice(d, "kind", path, TABLE_KINDS),
            self.polygon(d, "polygon", path, convex=True),
            self.number(d, "height", path, lo=0.0, lo_open=True, hi=3.0),
            self.boolean(d, "used", path, True),
        )

    def surface(self, v: Any, path: str) -> Surface:
        d = self.obj(v, path)
        return Surface(
            self.string(d, "id", path),
            self.string(d, "room", path),
            self.choice(d, "kind", path, SURFACE_KINDS),
            self.polygon(d, "polygon", path, convex=True),
            self.number(d, "height", path, lo=0.0, lo_open=True, hi=3.0),
        )

    def chair(self, v: Any, path: str) -> Chair:
        d = self.obj(v, path)
        return Chair(
            self.string(d, "id", path),
            self.string(d, "table", path),
            self.number(d, "x", path),
            self.number(d, "y", path),
            self.number(d, "yaw", path, required=False, default=0.0),
        )

    def person(self, v: Any, path: str) -> Person:
        d = self.obj(v, path)
        default = Person("_", "_")
        arrive = self.number(
            d, "arrive_hour", path, required=False, default=default.arrive_hour, lo=0.0, hi=24.0
        )
        leave = self.number(
            d, "leave_hour", path, required=False, default=default.leave_hour, lo=0.0, hi=24.0
        )
        if leave <= arrive:
            self.fail(f"{path}.leave_hour", f"must be later than arrive_hour ({arrive:g}), got {leave:g}")
        breaks_v = d.get("breaks")
        if breaks_v is None:
            breaks = list(default.breaks)
        else:
            if not isinstance(breaks_v, list):
                self.fail(
                    f"{path}.breaks", f"must be a list of [start_hour, duration_h], got {_fmt(breaks_v)}"
                )
            breaks = []
            for i, b in enumerate(breaks_v):
                bp = f"{path}.breaks[{i}]"
                if not isinstance(b, list | tuple) or len(b) != 2:
                    self.fail(bp, f"must be [start_hour, duration_h], got {_fmt(b)}")
                tmp = {"start_hour": b[0], "duration_h": b[1]}
                breaks.append(
                    (
                        self.number(tmp, "start_hour", bp, lo=0.0, hi=24.0),
                        self.number(tmp, "duration_h", bp, lo=0.0, lo_open=True, hi=24.0),
                    )
                )
        wd_v = d.get("workdays", default.workdays)
        if not isinstance(wd_v, list):
            self.fail(f"{path}.workdays", f"must be a list of weekdays 0..6, got {_fmt(wd_v)}")
        workdays = [self.integer(x, f"{path}.workdays[{i}]", 0, 6) for i, x in enumerate(wd_v)]
        chair = self.string(d, "chair", path, required=False, default=None)
        return Person(
            self.string(d, "id", path),
            self.string(d, "desk", path),
            chair,
            arrive,
            leave,
            breaks,
            workdays,
            self.number(
                d, "absence_rate", path, required=False, default=default.absence_rate, lo=0.0, hi=1.0
            ),
        )

    def meeting(self, v: Any, path: str) -> Meeting:
        d = self.obj(v, path)
        wd_v = self.get(d, "weekdays", path)
        if not isinstance(wd_v, list):
            self.fail(f"{path}.weekdays", f"must be a list of weekdays 0..6, got {_fmt(wd_v)}")
        weekdays = [self.integer(x, f"{path}.weekdays[{i}]", 0, 6) for i, x in enumerate(wd_v)]
        att_v = self.get(d, "attendees", path)
        if not isinstance(att_v, list) or not all(isinstance(a, str) for a in att_v):
            self.fail(f"{path}.attendees", f"must be a list of person ids, got {_fmt(att_v)}")
        return Meeting(
            self.string(d, "id", path),
            self.string(d, "table", path),
            weekdays,
            self.number(d, "start_hour", path, lo=0.0, hi=24.0),
            self.number(d, "duration_h", path, lo=0.0, lo_open=True, hi=24.0),
            list(att_v),
        )

    def waypoint(self, v: Any, path: str) -> Waypoint:
        d = self.obj(v, path)
        return Waypoint(
            self.string(d, "id", path),
            self.string(d, "room", path),
            self.number(d, "x", path),
            self.number(d, "y", path),
        )
