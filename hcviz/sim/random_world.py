"""Random office floors: ``random_world(seed)``, different for every seed, the same for a seed.

The generation rules are documented in docs/world-format.md ("Random worlds"). In short: 3–8 rooms
(offices, meeting rooms, kitchens, storage rooms) on both sides of one corridor, each with a door
to it; furniture is placed by rejection sampling so that nothing overlaps, everything is at least
0.2 m from the walls and inside its room, tables are at least 0.5 m apart, doorways stay free and
every room has a waypoint 0.8 m clear of furniture that the robot can reach.
:func:`layout_problems` checks those rules on any world.
"""

from __future__ import annotations

import math
from typing import cast

import numpy as np
import shapely
from scipy import ndimage
from shapely.geometry import Point, Polygon, box

from hcviz.sim.world import (
    CHAIR_RADIUS,
    ROBOT_RADIUS,
    WAYPOINT_CLEARANCE,
    Chair,
    Door,
    Meeting,
    Person,
    Room,
    RoomKind,
    Surface,
    SurfaceKind,
    Table,
    TableKind,
    Waypoint,
    World,
    rect,
    walls_from_rooms,
)
from hcviz.sim.worldformat import world_from_dict, world_to_dict

WALL_GAP = 0.2
"""Furniture keeps this distance from the room outline (0.15 m from the wall's face)."""
TABLE_GAP = 0.5
"""Two tables are at least this far apart (the method must see them as separate tabletops)."""
ITEM_GAP = 0.3
"""Any other two pieces of furniture are at least this far apart."""
CHAIR_OFFSET = 0.45
"""Nominal distance from a chair's centre to its table's edge."""
CHAIR_SPACING = 0.85
CHAIR_WALL = CHAIR_RADIUS + 0.12
DOOR_WIDTH = 1.0
DOOR_DEPTH = 1.4
"""The doorway zone kept free inside a room (m deep, door width + 0.8 wide)."""
ATTEMPTS = 40


def _q(v: float, step: float = 0.05) -> float:
    return round(round(v / step) * step, 3)


class _RoomBuilder:
    """Places the furniture of one rectangular room by rejection sampling."""

    def __init__(
        self,
        rng: np.random.Generator,
        name: str,
        kind: str,
        bounds: tuple[float, float, float, float],
        door: Door,
        door_side: str,
    ) -> None:
        self.rng, self.name, self.kind = rng, name, kind
        self.x0, self.y0, self.x1, self.y1 = bounds
        self.inner = box(self.x0 + WALL_GAP, self.y0 + WALL_GAP, self.x1 - WALL_GAP, self.y1 - WALL_GAP)
        self.chair_area = box(
            self.x0 + CHAIR_WALL, self.y0 + CHAIR_WALL, self.x1 - CHAIR_WALL, self.y1 - CHAIR_WALL
        )
        hw = door.width / 2 + 0.4
        if door_side == "S":
            self.door_zone = box(door.x - hw, self.y0, door.x + hw, self.y0 + DOOR_DEPTH)
        else:
            self.door_zone = box(door.x - hw, self.y1 - DOOR_DEPTH, door.x + hw, self.y1)
        self.tables: list[tuple[Polygon, Table]] = []
        self.surfaces: list[tuple[Polygon, Surface]] = []
        self.chairs: list[tuple[str, float, float, float]] = []  # (table id, x, y, yaw)
        self.keepout: list[Polygon] = []  # reserved waypoint disks
        self.waypoint: tuple[float, float] | None = None

    # --- candidate rectangles
    def _against_wall(self, length: float, depth: float) -> tuple[Polygon, str] | None:
        side = str(self.rng.choice(["N", "S", "E", "W"]))
        x0, y0, x1, y1 = self.x0 + WALL_GAP, self.y0 + WALL_GAP, self.x1 - WALL_GAP, self.y1 - WALL_GAP
        if side in ("N", "S"):
            if x1 - x0 < length:
                return None
            a = _q(self.rng.uniform(x0, x1 - length))
            a = min(max(a, x0), x1 - length)
            ys = (y1 - depth, y1) if side == "N" else (y0, y0 + depth)
            return box(a, ys[0], a + length, ys[1]), side
        if y1 - y0 < length:
            return None
        a = _q(self.rng.uniform(y0, y1 - length))
        a = min(max(a, y0), y1 - length)
        xs = (x1 - depth, x1) if side == "E" else (x0, x0 + depth)
        return box(xs[0], a, xs[1], a + length), side

    def _free(self, length: float, width: float, margin: float) -> Polygon | None:
        along_x = (self.x1 - self.x0) >= (self.y1 - self.y0)
        lx, ly = (length, width) if along_x else (width, length)
        ax0, ax1 = self.x0 + margin + lx / 2, self.x1 - margin - lx / 2
        ay0, ay1 = self.y0 + margin + ly / 2, self.y1 - margin - ly / 2
        if ax1 < ax0 or ay1 < ay0:
            return None
        cx, cy = _q(self.rng.uniform(ax0, ax1)), _q(self.rng.uniform(ay0, ay1))
        return box(cx - lx / 2, cy - ly / 2, cx + lx / 2, cy + ly / 2)

    def _fits(self, poly: Polygon, is_table: bool) -> bool:
        if not self.inner.contains(poly) or poly.intersects(self.door_zone):
            return False
        for other, _ in self.tables:
            if poly.distance(other) < (TABLE_GAP if is_table else ITEM_GAP):
                return False
        for other, _ in self.surfaces:
            if poly.distance(other) < ITEM_GAP:
                return False
        for _, x, y, _ in self.chairs:
            if poly.distance(Point(x, y)) < CHAIR_RADIUS + 0.15:
                return False
        return not any(poly.intersects(k) for k in self.keepout)

    def _chair_fits(self, x: float, y: float) -> bool:
        p = Point(x, y)
        if not self.chair_area.contains(p) or self.door_zone.distance(p) < CHAIR_RADIUS + 0.05:
            return False
        for poly, _ in self.tables + self.surfaces:
            if poly.distance(p) < CHAIR_RADIUS + 0.02:
                return False
        if any(k.distance(p) < 0.15 for k in self.keepout):
            return False
        return all(math.hypot(x - cx, y - cy) >= CHAIR_SPACING for _, cx, cy, _ in self.chairs)

    @staticmethod
    def chair_slots(
        poly: Polygon, sides: list[str], per_side: dict[str, int]
    ) -> list[tuple[float, float, float]]:
        """Chair poses (x, y, yaw facing the table) along the given sides of an axis-aligned table."""
        x0, y0, x1, y1 = poly.bounds
        out = []
        for s in sides:
            k = per_side.get(s, 1)
            for i in range(k):
                f = (i + 0.5) / k
                if s == "S":
                    out.append((x0 + f * (x1 - x0), y0 - CHAIR_OFFSET, math.pi / 2))
                elif s == "N":
                    out.append((x0 + f * (x1 - x0), y1 + CHAIR_OFFSET, -math.pi / 2))
                elif s == "W":
                    out.append((x0 - CHAIR_OFFSET, y0 + f * (y1 - y0), 0.0))
                else:
                    out.append((x1 + CHAIR_OFFSET, y0 + f * (y1 - y0), math.pi))
        return out

    # --- furniture
    def add_table(
        self,
        tid: str,
        kind: TableKind,
        length: float,
        depth: float,
        height: float,
        *,
        wall: bool,
        used: bool = True,
        n_chairs: int = 0,
        min_chairs: int = 0,
        tries: int = 30,
    ) -> bool:
        opposite = {"N": "S", "S": "N", "E": "W", "W": "E"}
        for _ in range(tries):
            if wall:
                cand = self._against_wall(length, depth)
                if cand is None:
                    continue
                poly, side = cand
                front = opposite[side]
                ends = ["E", "W"] if side in ("N", "S") else ["N", "S"]
                order = [front] + list(self.rng.permutation(ends))
                per_side = {front: 1}
            else:
                free = self._free(length, depth, margin=1.0 if n_chairs else 0.6)
                if free is None:
                    continue
                poly = free
                bx0, by0, bx1, by1 = poly.bounds
                long_x = (bx1 - bx0) >= (by1 - by0)
                longs, ends = (["S", "N"], ["W", "E"]) if long_x else (["W", "E"], ["S", "N"])
                span = max(bx1 - bx0, by1 - by0)
                k = max(1, min(3, int(span / CHAIR_SPACING)))
                order = longs + ends
                per_side = {longs[0]: k, longs[1]: k, ends[0]: 1, ends[1]: 1}
            if not self._fits(poly, is_table=True):
                continue
            table = Table(
                tid, self.name, kind, [(x, y) for x, y in rect(*poly.bounds)], round(height, 3), used
            )
            self.tables.append((poly, table))
            slots = self.chair_slots(poly, order, per_side) if n_chairs else []
            if not wall and slots:
                # fill long sides alternately first
                slots = sorted(
                    slots, key=lambda s: (order.index(self._side_of(poly, s)) >= 2, self.rng.random())
                )
            chosen: list[tuple[str, float, float, float]] = []
            for x, y, yaw in slots:
                if len(chosen) >= n_chairs:
                    break
                x, y = round(x, 3), round(y, 3)
                if self._chair_fits(x, y) and all(
                    math.hypot(x - cx, y - cy) >= CHAIR_SPACING for _, cx, cy, _ in chosen
                ):
                    chosen.append((tid, x, y, round(yaw, 6)))
            if len(chosen) < min_chairs:
                self.tables.pop()
                continue
            self.chairs.extend(chosen)
            return True
        return False

    @staticmethod
    def _side_of(poly: Polygon, slot: tuple[float, float, float]) -> str:
        x0, y0, x1, y1 = poly.bounds
        x, y, _ = slot
        if y < y0:
            return "S"
        if y > y1:
            return "N"
        return "W" if x < x0 else "E"

    def add_surface(
        self,
        sid: str,
        kind: SurfaceKind,
        length: float,
        depth: float,
        height: float,
        *,
        wall: bool = True,
        tries: int = 20,
    ) -> bool:
        for _ in range(tries):
            if wall:
                cand = self._against_wall(length, depth)
                poly = cand[0] if cand else None
            else:
                poly = self._free(length, depth, margin=0.8)
            if poly is None or not self._fits(poly, is_table=False):
                continue
            self.surfaces.append(
                (
                    poly,
                    Surface(
                        sid,
                        self.name,
                        kind,
                        [(x, y) for x, y in rect(*poly.bounds)],
                        round(height, 3),
                    ),
                )
            )
            return True
        return False

    def choose_waypoint(self) -> bool:
        """The free point farthest from furniture and walls (≥ 0.8 m from furniture); reserved."""
        xs = np.arange(self.x0 + 0.6, self.x1 - 0.6 + 1e-9, 0.1)
        ys = np.arange(self.y0 + 0.6, self.y1 - 0.6 + 1e-9, 0.1)
        if len(xs) == 0 or len(ys) == 0:
            return False
        gx, gy = np.meshgrid(xs, ys)
        gx, gy = gx.ravel(), gy.ravel()
        wall = np.minimum.reduce([gx - self.x0, self.x1 - gx, gy - self.y0, self.y1 - gy])
        clear = wall - 0.6 + WAYPOINT_CLEARANCE
        polys = [p for p, _ in self.tables] + [p for p, _ in self.surfaces]
        if polys:
            clear = np.minimum(clear, shapely.distance(shapely.union_all(polys), shapely.points(gx, gy)))
        for _, x, y, _ in self.chairs:
            clear = np.minimum(clear, np.hypot(gx - x, gy - y) - 0.15)
        clear = np.where(shapely.intersects_xy(self.door_zone, gx, gy), -1.0, clear)
        ok = clear >= WAYPOINT_CLEARANCE + 0.05
        if not ok.any():
            return False
        cx, cy = (self.x0 + self.x1) / 2, (self.y0 + self.y1) / 2
        score = np.minimum(clear, 1.6) - 0.05 * np.hypot(gx - cx, gy - cy)
        score[~ok] = -np.inf
        i = int(np.argmax(score))
        self.waypoint = (round(float(gx[i]), 2), round(float(gy[i]), 2))
        self.keepout.append(Point(self.waypoint).buffer(WAYPOINT_CLEARANCE + 0.05))
        return True


def _kinds(rng: np.random.Generator, n: int) -> list[RoomKind]:
    kinds = ["office"]
    if n >= 2 and rng.random() < 0.8:
        kinds.append("kitchen")
    if len(kinds) < n and rng.random() < 0.75:
        kinds.append("meeting")
    while len(kinds) < n:
        kinds.append(str(rng.choice(["office", "meeting", "kitchen", "storage"], p=[0.5, 0.12, 0.08, 0.3])))
    return [cast(RoomKind, str(k)) for k in rng.permutation(kinds)]  # each one of the room kinds above


def _furnish(b: _RoomBuilder, counters: dict[str, int]) -> bool:
    """Fill a room by its kind; False when the room's essentials do not fit."""
    rng = b.rng
    n = counters

    def nid(prefix: str) -> str:
        n[prefix] = n.get(prefix, 0) + 1
        return f"{b.name.lower()}_{prefix}{n[prefix]}"

    area = (b.x1 - b.x0) * (b.y1 - b.y0)
    if b.kind == "office":
        target = int(np.clip(area / 7.0 + rng.integers(-1, 2), 1, 6))
        placed = 0
        for _ in range(target):
            two = rng.random() < 0.15
            if b.add_table(
                nid("desk"),
                "desk",
                _q(rng.uniform(1.2, 1.6)),
                _q(rng.uniform(0.6, 0.8)),
                rng.uniform(0.7, 0.76),
                wall=True,
                n_chairs=2 if two else 1,
                min_chairs=1,
            ):
                placed += 1
        if placed == 0:
            return False
        if not b.choose_waypoint():
            return False
        if rng.random() < 0.3:
            b.add_table(
                nid("storage"),
                "storage",
                _q(rng.uniform(1.0, 1.6)),
                _q(rng.uniform(0.5, 0.8)),
                rng.uniform(0.7, 0.95),
                wall=True,
                used=False,
            )
        if rng.random() < 0.5:
            b.add_surface(
                nid("cabinet"),
                "cabinet",
                _q(rng.uniform(0.6, 1.2)),
                _q(rng.uniform(0.4, 0.6)),
                rng.uniform(0.65, 1.05),
            )
        if rng.random() < 0.4:
            b.add_surface(
                nid("shelf"),
                "shelf",
                _q(rng.uniform(0.8, 1.6)),
                _q(rng.uniform(0.3, 0.45)),
                rng.uniform(1.3, 2.0),
            )
        if rng.random() < 0.1:
            b.add_surface(
                nid("safebox"),
                "safebox",
                _q(rng.uniform(0.5, 0.8)),
                _q(rng.uniform(0.5, 0.7)),
                rng.uniform(0.65, 1.0),
            )
    elif b.kind == "meeting":
        long_dim = max(b.x1 - b.x0, b.y1 - b.y0)
        top = min(3.2, long_dim - 2.4)
        if top < 1.2:
            return False
        if not b.add_table(
            nid("table"),
            "meeting",
            _q(rng.uniform(min(1.6, top), top)),
            _q(rng.uniform(0.9, 1.3)),
            rng.uniform(0.72, 0.76),
            wall=False,
            n_chairs=int(rng.integers(3, 7)),
            min_chairs=2,
            tries=40,
        ):
            return False
        if not b.choose_waypoint():
            return False
        if rng.random() < 0.5:
            b.add_surface(
                nid("safebox"),
                "safebox",
                _q(rng.uniform(0.5, 0.8)),
                _q(rng.uniform(0.5, 0.7)),
                rng.uniform(0.65, 1.0),
            )
        if rng.random() < 0.3:
            b.add_surface(
                nid("coffee"),
                "coffee_table",
                _q(rng.uniform(0.6, 1.0)),
                _q(rng.uniform(0.4, 0.6)),
                rng.uniform(0.35, 0.5),
                wall=False,
            )
        if rng.random() < 0.3:
            b.add_surface(
                nid("shelf"),
                "shelf",
                _q(rng.uniform(0.8, 1.6)),
                _q(rng.uniform(0.3, 0.45)),
                rng.uniform(1.3, 2.0),
            )
    elif b.kind == "kitchen":
        wall_len = min(b.x1 - b.x0, b.y1 - b.y0) - 2 * WALL_GAP
        if not b.add_table(
            nid("counter"),
            "counter",
            _q(rng.uniform(min(1.8, wall_len), min(4.0, wall_len))),
            0.6,
            rng.uniform(0.88, 0.95),
            wall=True,
            tries=40,
        ):
            return False
        for _ in range(int(rng.integers(1, 3))):
            side = _q(rng.uniform(0.8, 1.2))
            b.add_table(
                nid("table"),
                "kitchen_table",
                side,
                _q(rng.uniform(0.7, side)),
                rng.uniform(0.72, 0.76),
                wall=False,
                n_chairs=int(rng.integers(2, 5)),
                min_chairs=1,
            )
        if not b.choose_waypoint():
            return False
        if rng.random() < 0.4:
            tall = rng.random() < 0.5
            b.add_surface(
                nid("cabinet"),
                "shelf" if tall else "cabinet",
                _q(rng.uniform(0.6, 1.2)),
                _q(rng.uniform(0.4, 0.6)),
                rng.uniform(1.4, 2.0) if tall else rng.uniform(0.8, 0.95),
            )
    elif b.kind == "storage":
        if not b.choose_waypoint():
            return False
        for _ in range(int(rng.integers(1, 4))):
            b.add_table(
                nid("table"),
                "storage",
                _q(rng.uniform(1.0, 1.8)),
                _q(rng.uniform(0.5, 0.9)),
                rng.uniform(0.7, 0.95),
                wall=True,
                used=False,
            )
        for _ in range(int(rng.integers(1, 3))):
            b.add_surface(
                nid("shelf"),
                "shelf",
                _q(rng.uniform(0.8, 1.6)),
                _q(rng.uniform(0.3, 0.5)),
                rng.uniform(1.3, 2.0),
            )
        if rng.random() < 0.4:
            b.add_surface(
                nid("safebox"),
                "safebox",
                _q(rng.uniform(0.5, 0.8)),
                _q(rng.uniform(0.5, 0.7)),
                rng.uniform(0.65, 1.0),
            )
        if rng.random() < 0.4:
            b.add_surface(
                nid("cabinet"),
                "cabinet",
                _q(rng.uniform(0.6, 1.2)),
                _q(rng.uniform(0.4, 0.6)),
                rng.uniform(0.65, 1.05),
            )
    return True


def _people(rng: np.random.Generator, tables: list[Table], chairs: list[Chair]) -> list[Person]:
    people: list[Person] = []
    desks = [t for t in tables if t.kind == "desk"]
    for t in desks:
        mine = [c for c in chairs if c.table == t.id]
        if not mine or (rng.random() > 0.85 and people):
            continue
        arrive = _q(rng.uniform(7.75, 9.5), 0.05)
        leave = _q(rng.uniform(16.5, 18.5), 0.05)
        breaks = [
            (_q(rng.uniform(9.75, 10.75)), _q(rng.uniform(0.15, 0.3))),
            (_q(rng.uniform(11.5, 12.75)), _q(rng.uniform(0.4, 0.75))),
        ]
        if rng.random() < 0.6:
            breaks.append((_q(rng.uniform(14.5, 15.75)), _q(rng.uniform(0.15, 0.25))))
        workdays = [0, 1, 2, 3, 4]
        if rng.random() < 0.15:
            workdays.remove(int(rng.integers(0, 5)))
        people.append(
            Person(
                f"p{len(people) + 1:02d}",
                t.id,
                mine[0].id,
                arrive,
                leave,
                breaks,
                workdays,
                round(float(rng.uniform(0.04, 0.12)), 3),
            )
        )
    return people


def _meetings(
    rng: np.random.Generator, tables: list[Table], chairs: list[Chair], people: list[Person]
) -> list[Meeting]:
    out: list[Meeting] = []
    if len(people) < 2:
        return out
    ids = [p.id for p in people]
    for t in tables:
        if t.kind != "meeting":
            continue
        seats = max(2, len([c for c in chairs if c.table == t.id]))
        for k in range(int(rng.integers(1, 4))):
            days = sorted(int(d) for d in rng.choice(5, size=int(rng.integers(1, 6)), replace=False))
            start = float(rng.choice([9.5, 10.0, 10.5, 11.0, 13.0, 13.5, 14.0, 14.5, 15.0]))
            size = int(rng.integers(2, min(seats, len(ids)) + 1))
            att = sorted(str(a) for a in rng.choice(ids, size=size, replace=False))
            out.append(
                Meeting(f"{t.id}_m{k + 1}", t.id, days, start, float(rng.choice([0.5, 1.0, 1.5])), att)
            )
    return out


def _generate(rng: np.random.Generator, seed: int) -> World | None:
    n = int(rng.integers(2, 8))  # rooms besides the corridor: 3..8 rooms in all
    kinds = _kinds(rng, n)
    cw = _q(rng.uniform(1.8, 2.6), 0.1)
    n_north = n // 2 + (int(rng.random() < 0.5) if n % 2 else 0)
    sizes = {
        "office": (4.0, 8.0, 4.0, 6.5),
        "meeting": (4.5, 7.5, 4.0, 6.5),
        "kitchen": (4.0, 7.0, 4.0, 6.0),
        "storage": (3.0, 5.0, 3.5, 5.5),
    }
    rows: list[list[tuple[RoomKind, float, float]]] = [[], []]
    for i, k in enumerate(kinds):
        wlo, whi, dlo, dhi = sizes[k]
        rows[0 if i < n_north else 1].append(
            (k, _q(rng.uniform(wlo, whi), 0.1), _q(rng.uniform(dlo, dhi), 0.1))
        )
    south_off = _q(rng.uniform(0.0, 1.5), 0.1)
    ends = [sum(w for _, w, _ in rows[0]), south_off + sum(w for _, w, _ in rows[1])]
    length = _q(max(ends) + rng.uniform(0.0, 1.5), 0.1)
    max_d = max([d for _, _, d in rows[1]], default=0.0)
    oy = max_d  # shift so the floor starts at y = 0
    rooms: list[Room] = [Room("Corridor", "corridor", rect(0.0, oy, length, oy + cw))]
    doors: list[Door] = []
    builders: list[_RoomBuilder] = []
    counts: dict[str, int] = {}
    for r, row in enumerate(rows):
        x = 0.0 if r == 0 else south_off
        for kind, w, d in row:
            counts[kind] = counts.get(kind, 0) + 1
            name = f"{kind.capitalize()}{counts[kind]}"
            if r == 0:
                bounds = (x, oy + cw, x + w, oy + cw + d)
                door = Door(_q(rng.uniform(x + 0.9, x + w - 0.9)), oy + cw, DOOR_WIDTH)
                side = "S"
            else:
                bounds = (x, oy - d, x + w, oy)
                door = Door(_q(rng.uniform(x + 0.9, x + w - 0.9)), oy, DOOR_WIDTH)
                side = "N"
            bx0, by0, bx1, by1 = (round(v, 3) for v in bounds)
            bounds = (bx0, by0, bx1, by1)
            rooms.append(Room(name, kind, rect(*bounds)))
            doors.append(door)
            builders.append(_RoomBuilder(rng, name, kind, bounds, door, side))
            x = round(x + w, 3)
    counters: dict[str, int] = {}
    for b in builders:
        if not _furnish(b, counters):
            return None
    tables = [t for b in builders for _, t in b.tables]
    surfaces = [s for b in builders for _, s in b.surfaces]
    chairs = [
        Chair(f"chair{i + 1:02d}", tid, x, y, yaw)
        for i, (tid, x, y, yaw) in enumerate(c for b in builders for c in b.chairs)
    ]
    people = _people(rng, tables, chairs)
    meetings = _meetings(rng, tables, chairs, people)
    waypoints = [
        Waypoint(f"WayPoint{i + 1}", b.name, *b.waypoint)
        for i, b in enumerate(builders)
        if b.waypoint is not None
    ]
    n_corridor = max(1, int(round(length / 9.0)))
    for j in range(n_corridor):
        waypoints.append(
            Waypoint(
                f"WayPoint{len(waypoints) + 1}",
                "Corridor",
                _q((j + 0.5) * length / n_corridor),
                round(oy + cw / 2, 3),
            )
        )
    world = World(
        name=f"random:{seed}",
        rooms=rooms,
        walls=walls_from_rooms(rooms, doors),
        tables=tables,
        surfaces=surfaces,
        chairs=chairs,
        people=people,
        waypoints=waypoints,
        seed=int(seed),
        doors=doors,
        meetings=meetings,
        patrol_sweeps_per_day=None,
    )
    return world_from_dict(world_to_dict(world), source=f"random:{seed}")


def random_world(seed: int) -> World:
    """A procedurally generated office floor, deterministic in ``seed`` (numpy Generator(seed))."""
    rng = np.random.default_rng(int(seed))
    last: list[str] = []
    for _ in range(ATTEMPTS):
        world = _generate(rng, seed)
        if world is None:
            continue
        last = layout_problems(world)
        if not last:
            return world
    raise RuntimeError(f"random:{seed}: no valid layout in {ATTEMPTS} attempts ({'; '.join(last[:3])})")


def layout_problems(world: World) -> list[str]:
    """What breaks the layout rules (empty when the world is sound): overlaps, furniture outside its
    room or against a wall, tables too close, chairs in furniture/walls/doorways, waypoints too close to
    furniture or not reachable by the robot through the doors."""
    from hcviz.sim.dynamics import CHAIR_MIN_GAP, CHAIR_TABLE_MAX, world_geometry
    from hcviz.sim.patrol import occupancy_map

    problems: list[str] = []
    rooms = {r.name: Polygon(r.polygon) for r in world.rooms}
    items = [(t.id, Polygon(t.polygon), t.room, True) for t in world.tables] + [
        (s.id, Polygon(s.polygon), s.room, False) for s in world.surfaces
    ]
    for iid, poly, room, _ in items:
        if not rooms[room].buffer(-0.15).contains(poly):
            problems.append(f"{iid}: not inside {room} at 0.1 m from its walls")
    for i in range(len(items)):
        for j in range(i + 1, len(items)):
            a, b = items[i], items[j]
            d = a[1].distance(b[1])
            if d <= 1e-9:
                problems.append(f"{a[0]} and {b[0]} overlap")
            elif a[3] and b[3] and d < 0.3:
                problems.append(f"tables {a[0]} and {b[0]} are {d:.2f} m apart (< 0.3)")
    ctx = world_geometry(world)
    for c in world.chairs:
        t = ctx.tables[c.table]
        if not shapely.contains_xy(ctx.chair_free[t.room], c.x, c.y):
            problems.append(f"{c.id}: nominal pose in furniture, a wall, a doorway or at a waypoint")
        if ctx.table_poly[c.table].distance(Point(c.x, c.y)) > CHAIR_TABLE_MAX:
            problems.append(f"{c.id}: farther than {CHAIR_TABLE_MAX} m from its table")
    for i, ca in enumerate(world.chairs):
        for cb in world.chairs[i + 1 :]:
            if math.hypot(ca.x - cb.x, ca.y - cb.y) < CHAIR_MIN_GAP:
                problems.append(f"chairs {ca.id} and {cb.id} overlap")
    furniture = shapely.union_all([p for _, p, _, _ in items]) if items else Polygon()
    for w in world.waypoints:
        if not furniture.is_empty and furniture.distance(Point(w.x, w.y)) < WAYPOINT_CLEARANCE - 1e-6:
            problems.append(f"{w.id}: closer than {WAYPOINT_CLEARANCE} m to furniture")
    for r in world.rooms:
        if r.kind != "corridor" and not any(w.room == r.name for w in world.waypoints):
            problems.append(f"{r.name}: no waypoint")
    for door in world.doors:
        if door.width < 0.9:
            problems.append(f"door at ({door.x}, {door.y}) is narrower than 0.9 m")
    # reachability: free cells eroded by the robot's radius, one connected piece holds every waypoint
    if world.waypoints:
        m = occupancy_map(world, 0.05)
        blocked = m.data != 0
        rad = int(math.ceil((ROBOT_RADIUS - 0.05) / m.resolution))
        yy, xx = np.mgrid[-rad : rad + 1, -rad : rad + 1]
        grown = ndimage.binary_dilation(blocked, structure=(xx * xx + yy * yy) <= rad * rad)
        labels, _ = ndimage.label(~grown)
        ids = set()
        for w in world.waypoints:
            col = int((w.x - m.origin_xy[0]) / m.resolution)
            r_ = int((w.y - m.origin_xy[1]) / m.resolution)
            lab = int(labels[r_, col])
            if lab == 0:
                problems.append(f"{w.id}: the robot does not fit there")
            ids.add(lab)
        if len(ids - {0}) > 1:
            problems.append("the waypoints are not all reachable from one another")
    return problems
