"""People and chairs over days: ``scene_at(world, t, seed)``, deterministic in (world, t, seed).

Chairs: every day each chair is put near its home table (jitter up to 0.4 m, yaw changes), always
around the table's edge and never inside a table, a surface or a wall, never in a doorway or on a
waypoint, never overlapping another chair. Now and then (6 % a day) a chair drifts to another used
table nearby for one to three days. Poses do not change on days nobody works (weekends).

People: on their workdays (unless absent, 8 %) they arrive around ``arrive_hour``, walk the
corridor for a few minutes, sit at their desk on their chair (the chair moves to the person:
the sitting person and their chair share a pose, ``chair.occupied_by`` names them), go to their
meetings (sitting on the meeting table's chairs, standing when none is free), take kitchen breaks
(standing at the counter or sitting at a kitchen table), and leave around ``leave_hour``.
Nights and days off: nobody. People never stand inside furniture, walls, doorways or waypoints.
All randomness comes from ``numpy.random.default_rng([seed, day, hash(id), purpose])``.
"""

from __future__ import annotations

import math
import zlib
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import shapely
from shapely.geometry import Point, Polygon, box
from shapely.ops import nearest_points

from hcviz.sim.world import CHAIR_RADIUS, PERSON_RADIUS, ROBOT_RADIUS, Chair, Person, World

DAY = 86400.0
WALK_H = 0.06
"""Minutes spent walking the corridor before and after each activity, in hours (~3.6 min)."""
DRIFT_PROB = 0.06
CHAIR_JITTER = 0.4
CHAIR_MIN_GAP = 2 * CHAIR_RADIUS + 0.01
"""Centre distance between chairs: turned any way they never touch."""
CHAIR_TABLE_MAX = 0.95
"""A chair stays within this distance of its table (around the table's edge)."""
DOOR_CLEAR = 0.3
"""Door zones (kept free of chairs and people): a square of side width + 2 x DOOR_CLEAR."""

Activity = Literal["desk", "meeting", "kitchen", "walking"]


@dataclass(frozen=True)
class ChairState:
    id: str
    x: float
    y: float
    yaw: float
    table: str | None
    occupied_by: str | None


@dataclass(frozen=True)
class PersonState:
    id: str
    x: float
    y: float
    yaw: float
    posture: Literal["standing", "sitting"]
    chair: str | None
    activity: str


@dataclass(frozen=True)
class SceneState:
    t: float
    chairs: tuple[ChairState, ...]
    people: tuple[PersonState, ...]

    def chair(self, chair_id: str) -> ChairState:
        for c in self.chairs:
            if c.id == chair_id:
                return c
        raise KeyError(chair_id)

    def person(self, person_id: str) -> PersonState | None:
        for p in self.people:
            if p.id == person_id:
                return p
        return None


def day_index(t: float) -> int:
    """Days since 1970-01-01 (UTC)."""
    return int(math.floor(t / DAY))


def weekday(t_or_day: float, *, is_day: bool = False) -> int:
    """0 = Monday ... 6 = Sunday (1970-01-01 was a Thursday)."""
    d = int(t_or_day) if is_day else day_index(t_or_day)
    return (d + 3) % 7


def hour_of_day(t: float) -> float:
    return (t - day_index(t) * DAY) / 3600.0


def _key(text: str) -> int:
    return zlib.crc32(text.encode("utf-8"))


def _rng(seed: int, *keys: int) -> np.random.Generator:
    return np.random.default_rng([int(seed) & 0xFFFFFFFFFFFFFFFF, *[int(k) & 0xFFFFFFFF for k in keys]])


# ------------------------------------------------------------------------------------------ context


class WorldGeometry:
    """Geometry of a world, prepared once."""

    def __init__(self, world: World) -> None:
        self.world = world
        self.tables = {t.id: t for t in world.tables}
        self.table_poly = {t.id: Polygon(t.polygon) for t in world.tables}
        furniture = [Polygon(t.polygon) for t in world.tables] + [Polygon(s.polygon) for s in world.surfaces]
        self.furniture = shapely.union_all(furniture) if furniture else Polygon()
        self.room_poly = {r.name: Polygon(r.polygon) for r in world.rooms}
        doors = [
            box(
                d.x - d.width / 2 - DOOR_CLEAR,
                d.y - d.width / 2 - DOOR_CLEAR,
                d.x + d.width / 2 + DOOR_CLEAR,
                d.y + d.width / 2 + DOOR_CLEAR,
            )
            for d in world.doors
        ]
        self.doors = shapely.union_all(doors) if doors else Polygon()
        wps = [Point(w.x, w.y) for w in world.waypoints]
        wall_margin = 0.05 + 0.05  # half a wall + a little
        # Chairs: centre far enough from walls, furniture, doorways and waypoints to turn freely.
        chair_block = shapely.union_all(
            [
                self.furniture.buffer(CHAIR_RADIUS + 0.01),
                self.doors,
                *[p.buffer(CHAIR_RADIUS + ROBOT_RADIUS + 0.05) for p in wps],
            ]
        )
        self.chair_free = {
            n: p.buffer(-(CHAIR_RADIUS + wall_margin)).difference(chair_block)
            for n, p in self.room_poly.items()
        }
        person_block = shapely.union_all(
            [
                self.furniture.buffer(PERSON_RADIUS + 0.05),
                self.doors,
                *[p.buffer(PERSON_RADIUS + ROBOT_RADIUS + 0.05) for p in wps],
            ]
        )
        self.person_free = {
            n: p.buffer(-(PERSON_RADIUS + wall_margin)).difference(person_block)
            for n, p in self.room_poly.items()
        }
        for g in list(self.chair_free.values()) + list(self.person_free.values()):
            shapely.prepare(g)
        self.nominal = {c.id: c for c in world.chairs}
        self.person_chairs = {p.chair for p in world.people if p.chair}
        used = [t for t in world.tables if t.used]
        self.drift_targets: dict[str, list[str]] = {}
        for c in world.chairs:
            home = self.tables.get(c.table)
            if home is None:
                self.drift_targets[c.id] = []
                continue
            # another used table of the same room, within 4 m (chairs are not carried through walls)
            self.drift_targets[c.id] = [
                t.id
                for t in used
                if t.id != home.id
                and t.kind != "counter"
                and t.room == home.room
                and self.table_poly[t.id].distance(self.table_poly[home.id]) < 4.0
            ]
        self.works_weekends = any(d >= 5 for p in world.people for d in p.workdays)
        corridors = [r.name for r in world.rooms if r.kind == "corridor"]
        self.corridors = corridors
        kitchens = [r for r in world.rooms if r.kind == "kitchen"]
        self.kitchen_of: dict[str, str | None] = {}
        for p in world.people:
            desk = self.tables.get(p.desk)
            if not kitchens or desk is None:
                self.kitchen_of[p.id] = None
                continue
            desk_centroid = self.table_poly[desk.id].centroid
            self.kitchen_of[p.id] = min(
                kitchens, key=lambda r: self.room_poly[r.name].centroid.distance(desk_centroid)
            ).name
        self._rings: dict[tuple[str, float], list[tuple[float, float]]] = {}

    def chair_ok(self, x: float, y: float, table: str, others: list[tuple[float, float]], gap: float) -> bool:
        t = self.tables[table]
        if not shapely.contains_xy(self.chair_free[t.room], x, y):
            return False
        if self.table_poly[table].distance(Point(x, y)) > CHAIR_TABLE_MAX:
            return False
        return all((x - ox) ** 2 + (y - oy) ** 2 >= gap * gap for ox, oy in others)

    def ring(self, table: str, dist: float) -> list[tuple[float, float]]:
        """Points every 0.3 m at ``dist`` from a table's edge where a person may stand."""
        key = (table, dist)
        if key not in self._rings:
            t = self.tables[table]
            line = self.table_poly[table].buffer(dist).exterior
            n = max(4, int(line.length / 0.3))
            pts = [line.interpolate(i / n, normalized=True) for i in range(n)]
            free = self.person_free[t.room]
            self._rings[key] = [(p.x, p.y) for p in pts if shapely.contains_xy(free, p.x, p.y)]
        return self._rings[key]


_CTX_CACHE: dict[int, tuple[World, WorldGeometry]] = {}
_DAY_CACHE: dict[tuple[int, int, int], dict[str, tuple[float, float, float, str]]] = {}


def world_geometry(world: World) -> WorldGeometry:
    """The prepared geometry of ``world`` (cached for the last few worlds)."""
    hit = _CTX_CACHE.get(id(world))
    if hit is not None and hit[0] is world:
        return hit[1]
    if len(_CTX_CACHE) > 16:
        _CTX_CACHE.clear()
        _DAY_CACHE.clear()
    ctx = WorldGeometry(world)
    _CTX_CACHE[id(world)] = (world, ctx)
    return ctx


def _yaw_to(x: float, y: float, poly: Polygon) -> float:
    p = nearest_points(poly, Point(x, y))[0]
    return math.atan2(p.y - y, p.x - x)


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


# ------------------------------------------------------------------------------------------- chairs


def _chair_day(ctx: WorldGeometry, day: int) -> int:
    """The day whose chair layout holds on ``day`` (days nobody works keep the last workday's)."""
    if ctx.works_weekends:
        return day
    wd = weekday(day, is_day=True)
    return day - (wd - 4) if wd >= 5 else day


def _drift_target(ctx: WorldGeometry, seed: int, day: int, chair: Chair) -> str | None:
    targets = ctx.drift_targets.get(chair.id, [])
    if not targets:
        return None
    for start in range(day, day - 4, -1):
        r = _rng(seed, start, _key(chair.id), 1)
        if r.random() < DRIFT_PROB:
            duration = 1 + int(r.integers(0, 3))
            if start + duration > day:
                return targets[int(r.integers(len(targets)))]
    return None


def chair_layout(world: World, day: int, seed: int) -> dict[str, tuple[float, float, float, str]]:
    """Where every chair stands on ``day`` (days since the epoch) when nobody sits on it:
    ``{chair_id: (x, y, yaw, table_id)}``."""
    ctx = world_geometry(world)
    day = _chair_day(ctx, day)
    key = (id(world), int(seed), day)
    hit = _DAY_CACHE.get(key)
    if hit is not None:
        return hit
    nominal_xy = {c.id: (c.x, c.y) for c in world.chairs}
    placed: dict[str, tuple[float, float, float, str]] = {}
    drifting: list[tuple[Chair, str]] = []
    gap = CHAIR_MIN_GAP
    reserve = CHAIR_MIN_GAP + 0.1
    for c in world.chairs:
        target = _drift_target(ctx, seed, day, c)
        if target is not None:
            drifting.append((c, target))
            continue
        r = _rng(seed, day, _key(c.id), 2)
        others = [(p[0], p[1]) for p in placed.values()]
        reserved = [
            xy
            for cid, xy in nominal_xy.items()
            if cid != c.id and (cid not in placed or cid in ctx.person_chairs)
        ]
        pose = (c.x, c.y, c.yaw, c.table)
        for _ in range(25):
            radius = CHAIR_JITTER * math.sqrt(r.random()) * (0.3 if r.random() < 0.25 else 1.0)
            ang = r.uniform(-math.pi, math.pi)
            x, y = c.x + radius * math.cos(ang), c.y + radius * math.sin(ang)
            yaw = c.yaw + (
                r.uniform(-math.pi, math.pi) if r.random() < 0.1 else float(np.clip(r.normal(0, 0.35), -1, 1))
            )
            if (
                c.table in ctx.tables
                and ctx.chair_ok(x, y, c.table, others, gap)
                and all((x - ox) ** 2 + (y - oy) ** 2 >= reserve**2 for ox, oy in reserved)
            ):
                pose = (x, y, _wrap(yaw), c.table)
                break
        placed[c.id] = pose
    for c, target in drifting:
        r = _rng(seed, day, _key(c.id), 3)
        others = [(p[0], p[1]) for p in placed.values()]
        reserved = [
            xy
            for cid, xy in nominal_xy.items()
            if cid != c.id and (cid not in placed or cid in ctx.person_chairs)
        ]
        ring = ctx.table_poly[target].buffer(0.5).exterior
        pose = (c.x, c.y, c.yaw, c.table)
        for _ in range(30):
            p = ring.interpolate(r.random(), normalized=True)
            x, y = p.x, p.y
            if ctx.chair_ok(x, y, target, others + reserved, reserve):
                yaw = _yaw_to(x, y, ctx.table_poly[target]) + float(np.clip(r.normal(0, 0.3), -0.8, 0.8))
                pose = (x, y, _wrap(yaw), target)
                break
        placed[c.id] = pose
    out = {c.id: placed[c.id] for c in world.chairs}
    if len(_DAY_CACHE) > 400:
        _DAY_CACHE.clear()
    _DAY_CACHE[key] = out
    return out


def _seat_pose(ctx: WorldGeometry, seed: int, day: int, c: Chair) -> tuple[float, float, float]:
    """Where a desk owner sits on ``day``: near the chair's nominal pose, facing the desk."""
    r = _rng(seed, day, _key(c.id), 4)
    s = float(r.uniform(-0.1, 0.1))
    x, y = c.x - s * math.sin(c.yaw), c.y + s * math.cos(c.yaw)
    if not shapely.contains_xy(ctx.chair_free[ctx.tables[c.table].room], x, y):
        x, y = c.x, c.y
    return x, y, _wrap(c.yaw + float(np.clip(r.normal(0, 0.15), -0.4, 0.4)))


# ------------------------------------------------------------------------------------------- people


@dataclass(frozen=True)
class _Segment:
    t0: float
    t1: float
    activity: str
    where: str | None = None
    """Meeting table id, kitchen room name."""
    key: int = 0


def day_plan(world: World, person: Person, day: int, seed: int) -> list[_Segment]:
    """A person's activities on ``day`` (hours of the day); empty on days off."""
    ctx = world_geometry(world)
    if weekday(day, is_day=True) not in person.workdays:
        return []
    pk = _key(person.id)
    r = _rng(seed, day, pk, 5)
    if r.random() < person.absence_rate:
        return []
    arrive = person.arrive_hour + float(np.clip(r.normal(0, 0.2), -0.5, 0.5))
    leave = person.leave_hour + float(np.clip(r.normal(0, 0.25), -0.6, 0.6))
    leave = max(leave, arrive + 1.0)
    away: list[_Segment] = []
    wd = weekday(day, is_day=True)
    for m in world.meetings:
        if person.id not in m.attendees or wd not in m.weekdays:
            continue
        rm = _rng(seed, day, _key(m.id), 6)
        if rm.random() > 0.9:
            continue
        s = m.start_hour + float(rm.uniform(-0.03, 0.08))
        seg = _Segment(s, s + m.duration_h, "meeting", m.table, _key(m.id))
        if seg.t0 > arrive + WALK_H and seg.t1 < leave - WALK_H:
            away.append(seg)
    kitchen = ctx.kitchen_of.get(person.id)
    for i, (h, dur) in enumerate(person.breaks):
        if r.random() < 0.1:
            continue
        s = h + float(np.clip(r.normal(0, 0.15), -0.4, 0.4))
        seg = _Segment(s, s + dur, "kitchen" if kitchen else "walking", kitchen, 100 + i)
        if seg.t0 <= arrive + WALK_H or seg.t1 >= leave - WALK_H:
            continue
        if any(seg.t0 < a.t1 + WALK_H and a.t0 < seg.t1 + WALK_H for a in away):
            continue
        away.append(seg)
    away.sort(key=lambda s: s.t0)
    plan = [_Segment(arrive, arrive + WALK_H, "walking", None, 1)]
    cursor = arrive + WALK_H
    for i, a in enumerate(away):
        plan.append(_Segment(cursor, a.t0 - WALK_H, "desk", None, 2))
        plan.append(_Segment(a.t0 - WALK_H, a.t0, "walking", None, 10 + 2 * i))
        plan.append(a)
        plan.append(_Segment(a.t1, a.t1 + WALK_H, "walking", None, 11 + 2 * i))
        cursor = a.t1 + WALK_H
    plan.append(_Segment(cursor, leave - WALK_H, "desk", None, 2))
    plan.append(_Segment(leave - WALK_H, leave, "walking", None, 3))
    return [s for s in plan if s.t1 > s.t0]


def _activity(world: World, person: Person, t: float, seed: int) -> _Segment | None:
    h = hour_of_day(t)
    for s in day_plan(world, person, day_index(t), seed):
        if s.t0 <= h < s.t1:
            return s
    return None


class _Placer:
    """Keeps the people and chairs placed so far and finds free standing spots."""

    def __init__(self, ctx: WorldGeometry, chairs: dict[str, list[Any]]) -> None:
        self.ctx = ctx
        self.chairs = chairs
        self.people: list[tuple[float, float]] = []

    def free(self, room: str, x: float, y: float) -> bool:
        if not shapely.contains_xy(self.ctx.person_free[room], x, y):
            return False
        g_c = PERSON_RADIUS + CHAIR_RADIUS + 0.05
        if any((x - c[0]) ** 2 + (y - c[1]) ** 2 < g_c * g_c for c in self.chairs.values()):
            return False
        g_p = 2 * PERSON_RADIUS + 0.1
        return all((x - px) ** 2 + (y - py) ** 2 >= g_p * g_p for px, py in self.people)

    def at_table(self, table: str, r: np.random.Generator) -> tuple[float, float, float] | None:
        ring = self.ctx.ring(table, 0.55)
        if ring:
            start = int(r.integers(len(ring)))
            for i in range(len(ring)):
                x, y = ring[(start + i) % len(ring)]
                if self.free(self.ctx.tables[table].room, x, y):
                    return x, y, _yaw_to(x, y, self.ctx.table_poly[table])
        return None

    def in_room(self, room: str, r: np.random.Generator) -> tuple[float, float, float] | None:
        free = self.ctx.person_free[room]
        if free.is_empty:
            return None
        x0, y0, x1, y1 = free.bounds
        along_x = (x1 - x0) >= (y1 - y0)
        for _ in range(40):
            x, y = float(r.uniform(x0, x1)), float(r.uniform(y0, y1))
            if self.free(room, x, y):
                base = 0.0 if along_x else math.pi / 2
                return x, y, _wrap(base + (math.pi if r.random() < 0.5 else 0.0) + float(r.normal(0, 0.2)))
        return None


def scene_at(world: World, t: float, seed: int) -> SceneState:
    """Chairs and people at time ``t`` (seconds since the epoch, UTC); deterministic in (world, t, seed)."""
    ctx = world_geometry(world)
    day = day_index(t)
    layout = chair_layout(world, day, seed)
    chairs: dict[str, list[Any]] = {
        cid: [x, y, yaw, table, None] for cid, (x, y, yaw, table) in layout.items()
    }
    acts: list[tuple[Person, _Segment]] = []
    for p in sorted(world.people, key=lambda p: p.id):
        seg = _activity(world, p, t, seed)
        if seg is not None:
            acts.append((p, seg))
    out: dict[str, PersonState] = {}
    # 1. desk sitters take their own chair (it moves to their seat at their desk)
    for p, seg in acts:
        if seg.activity == "desk" and p.chair and p.chair in chairs and chairs[p.chair][4] is None:
            home = ctx.nominal[p.chair]
            if home.table != p.desk:
                continue
            x, y, yaw = _seat_pose(ctx, seed, day, home)
            chairs[p.chair] = [x, y, yaw, p.desk, p.id]
            out[p.id] = PersonState(p.id, x, y, yaw, "sitting", p.chair, "desk")
    placer = _Placer(ctx, chairs)
    for p, seg in acts:
        if p.id in out:
            continue
        r = _rng(seed, day, _key(p.id), 7, seg.key)
        pose: tuple[float, float, float] | None = None
        chair_id: str | None = None
        where_table: str | None = None
        if seg.activity == "meeting" and seg.where in ctx.tables:
            where_table = seg.where
        elif seg.activity == "kitchen" and seg.where:
            room = seg.where
            sit_tables = [
                t.id for t in world.tables if t.room == room and t.kind == "kitchen_table" and t.used
            ]
            if sit_tables and r.random() < 0.4:
                free_chairs = [cid for cid, c in chairs.items() if c[3] in sit_tables and c[4] is None]
                if free_chairs:
                    chair_id = free_chairs[int(r.integers(len(free_chairs)))]
            if chair_id is None:
                counters = [
                    t.id for t in world.tables if t.room == room and t.kind == "counter"
                ] or sit_tables
                for tid in counters:
                    pose = placer.at_table(tid, r)
                    if pose:
                        break
                if pose is None:
                    pose = placer.in_room(room, r)
        if where_table is not None:
            free_chairs = [cid for cid, c in chairs.items() if c[3] == where_table and c[4] is None]
            if free_chairs:
                chair_id = free_chairs[0]
            else:
                pose = placer.at_table(where_table, r)
        if chair_id is not None:
            c = chairs[chair_id]
            yaw = _yaw_to(c[0], c[1], ctx.table_poly[c[3]])
            chairs[chair_id] = [c[0], c[1], yaw, c[3], p.id]
            out[p.id] = PersonState(p.id, c[0], c[1], yaw, "sitting", chair_id, seg.activity)
            continue
        activity = seg.activity
        if pose is None and seg.activity == "desk" and p.desk in ctx.tables:
            pose = placer.at_table(p.desk, r)
        if pose is None:
            activity = "walking"
            rooms = list(ctx.corridors)
            if not rooms and p.desk in ctx.tables:
                rooms = [ctx.tables[p.desk].room]
            for room in rooms:
                pose = placer.in_room(room, r)
                if pose:
                    break
        if pose is None:
            continue  # nowhere free to stand: this person is out of sight for now
        placer.people.append((pose[0], pose[1]))
        out[p.id] = PersonState(p.id, pose[0], pose[1], _wrap(pose[2]), "standing", None, activity)
    chair_states = tuple(
        ChairState(cid, float(c[0]), float(c[1]), float(c[2]), c[3], c[4]) for cid, c in chairs.items()
    )
    people = tuple(out[p.id] for p in world.people if p.id in out)
    return SceneState(float(t), chair_states, people)
