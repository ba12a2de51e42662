"""World model, world files, the replica office and random offices."""

from __future__ import annotations

import copy
import json

import pytest
from shapely.geometry import Point, Polygon

from hcviz.errors import WorldFileError
from hcviz.sim.random_world import layout_problems, random_world
from hcviz.sim.replica import replica_world
from hcviz.sim.truth import reference_regions
from hcviz.sim.world import chair_footprint
from hcviz.sim.worldfile import load_world, save_world, world_from_dict, world_to_dict


@pytest.fixture(scope="module")
def replica():
    return replica_world()


@pytest.fixture(scope="module")
def randoms():
    return {s: random_world(s) for s in range(31)}


# ------------------------------------------------------------------------------------------ replica


def test_replica_counts(replica):
    assert {r.name for r in replica.rooms} == {"Office1", "Office2", "Meeting", "Kitchen", "Corridor"}
    assert len(replica.tables) == 15
    unused = [t for t in replica.tables if not t.used]
    assert len(unused) == 1 and unused[0].room == "Office2" and unused[0].kind == "storage"
    kinds = [t.kind for t in replica.tables]
    assert kinds.count("desk") == 10 and kinds.count("meeting") == 1 and kinds.count("counter") == 1
    assert kinds.count("kitchen_table") == 2
    safes = [s for s in replica.surfaces if s.kind == "safebox"]
    assert len(safes) == 1 and safes[0].room == "Meeting"
    assert 0.75 <= safes[0].height <= 0.9 and Polygon(safes[0].polygon).area >= 0.3
    # the safebox is the only non-table surface that passes the paper's table rules
    passing = [s for s in replica.surfaces if 0.6 <= s.height <= 1.1 and Polygon(s.polygon).area >= 0.3]
    assert passing == safes
    assert len(replica.chairs) == 17
    used = {t.id for t in replica.used_tables()}
    assert all(c.table in used for c in replica.chairs)
    assert 8 <= len(replica.people) <= 10
    assert 5 <= len(replica.waypoints) <= 6
    assert {w.room for w in replica.waypoints} == {r.name for r in replica.rooms}
    assert replica.patrol_sweeps_per_day == 24


def test_replica_tables_are_plausible(replica):
    for t in replica.tables:
        poly = Polygon(t.polygon)
        assert 0.7 <= t.height <= 1.05, t.id
        assert poly.area >= 0.4, t.id
        assert poly.convex_hull.area == pytest.approx(poly.area)
    for i, a in enumerate(replica.tables):
        for b in replica.tables[i + 1 :]:
            assert Polygon(a.polygon).distance(Polygon(b.polygon)) >= 0.3, (a.id, b.id)
    assert layout_problems(replica) == []


def test_replica_reference_regions_cover_tables_and_chairs(replica):
    regions = reference_regions(replica)
    assert len(regions) == 14
    assert {r["table"] for r in regions} == {t.id for t in replica.used_tables()}
    assert "o2_storage" not in {r["table"] for r in regions}
    for r in regions:
        poly = Polygon(r["polygon"])
        assert poly.is_valid and poly.convex_hull.area == pytest.approx(poly.area, rel=1e-3)
        table = replica.table(r["table"])
        assert poly.contains(Polygon(table.polygon))
        for c in replica.chairs_of(table.id):
            assert poly.contains(Polygon(chair_footprint(c.x, c.y, c.yaw)))
        assert r["id"] and r["label"]


# ------------------------------------------------------------------------------------------- files


def test_round_trip_dict_and_file(replica, tmp_path):
    assert world_from_dict(world_to_dict(replica)) == replica
    w5 = random_world(5)
    assert world_from_dict(json.loads(json.dumps(world_to_dict(w5)))) == w5
    path = tmp_path / "office.json"
    save_world(replica, path)
    assert load_world(str(path)) == replica
    assert not list(tmp_path.glob(".*tmp"))


def test_load_world_specs(replica):
    assert load_world("replica") == replica
    assert load_world("random:7") == random_world(7)
    with pytest.raises(WorldFileError, match="random:x.*integer"):
        load_world("random:x")
    with pytest.raises(WorldFileError, match="nope.json: no such world file"):
        load_world("nope.json")


def test_walls_are_derived_when_omitted(replica):
    d = world_to_dict(replica)
    del d["walls"]
    w = world_from_dict(d)
    assert w.walls == replica.walls


def _broken(replica, edit):
    d = copy.deepcopy(world_to_dict(replica))
    edit(d)
    return d


@pytest.mark.parametrize(
    ("edit", "pattern"),
    [
        (
            lambda d: d["tables"][3].__setitem__("height", "abc"),
            r"office\.json: tables\[3\]\.height: must be a number > 0.*'abc'",
        ),
        (lambda d: d["tables"][2].__setitem__("height", -0.5), r"tables\[2\]\.height: must be a number > 0"),
        (
            lambda d: d["tables"][0].__setitem__(
                "polygon", [[0.5, 12.2], [1.7, 12.2], [1.0, 12.4], [1.7, 12.7], [0.5, 12.7]]
            ),
            r"tables\[0\]\.polygon: must be convex",
        ),
        (
            lambda d: d["tables"][0].__setitem__("polygon", [[0.5, 12.2], [1.7, 12.2]]),
            r"tables\[0\]\.polygon: must have at least 3 points",
        ),
        (
            lambda d: d["tables"][0].__setitem__("polygon", [[0.5, 12.2], [1.0, 12.2], [1.5, 12.2]]),
            r"tables\[0\]\.polygon: has zero area",
        ),
        (
            lambda d: d["surfaces"][0].__setitem__(
                "polygon", [[6.1, 0.2], [6.8, 0.8], [6.8, 0.2], [6.1, 0.8]]
            ),
            r"surfaces\[0\]\.polygon: crosses itself",
        ),
        (
            lambda d: d["chairs"][4].__setitem__("table", "no_such_table"),
            r"chairs\[4\]\.table: unknown table 'no_such_table'",
        ),
        (lambda d: d["tables"][1].pop("id"), r"tables\[1\]\.id: missing required field"),
        (lambda d: d.pop("rooms"), r"rooms: missing required field"),
        (
            lambda d: d["people"][0].__setitem__("desk", "nowhere"),
            r"people\[0\]\.desk: unknown table 'nowhere'",
        ),
        (
            lambda d: d["waypoints"][2].__setitem__("room", "Attic"),
            r"waypoints\[2\]\.room: unknown room 'Attic'",
        ),
        (
            lambda d: d["waypoints"][0].__setitem__("x", 50.0),
            r"waypoints\[0\]: .* is not inside its room 'Office1'",
        ),
        (
            lambda d: d["chairs"][1].__setitem__("id", d["chairs"][0]["id"]),
            r"chairs\[1\]\.id: duplicate id 'chair01'",
        ),
        (lambda d: d["rooms"][0].__setitem__("kind", "ballroom"), r"rooms\[0\]\.kind: must be one of office"),
        (
            lambda d: d["tables"][0].__setitem__("room", "Office2"),
            r"tables\[0\]\.polygon: is not inside its room 'Office2'",
        ),
        (
            lambda d: d["meetings"][0]["attendees"].append("ghost"),
            r"meetings\[0\]\.attendees\[4\]: unknown person 'ghost'",
        ),
        (
            lambda d: d["people"][0].__setitem__("leave_hour", 7.0),
            r"people\[0\]\.leave_hour: must be later than arrive_hour",
        ),
        (lambda d: d["tables"][5].__setitem__("used", "yes"), r"tables\[5\]\.used: must be true or false"),
    ],
)
def test_validation_names_the_field(replica, tmp_path, edit, pattern):
    path = tmp_path / "office.json"
    path.write_text(json.dumps(_broken(replica, edit)))
    with pytest.raises(WorldFileError, match=pattern) as err:
        load_world(str(path))
    msg = str(err.value)
    assert "\n" not in msg and msg.startswith(str(path))


def test_bad_json_file(tmp_path):
    path = tmp_path / "bad.json"
    path.write_text('{"rooms": [')
    with pytest.raises(WorldFileError, match=r"bad\.json: not valid JSON: line 1"):
        load_world(str(path))
    path.write_text("[1, 2]")
    with pytest.raises(WorldFileError, match=r"bad\.json: <top level>: must be an object"):
        load_world(str(path))


def test_clockwise_polygons_are_normalised(replica):
    d = world_to_dict(replica)
    d["tables"][0]["polygon"] = d["tables"][0]["polygon"][::-1]
    assert world_from_dict(d).tables[0] == replica.tables[0]


# ---------------------------------------------------------------------------------------- random


def test_random_worlds_are_deterministic_and_differ(randoms):
    assert random_world(3) == randoms[3]
    dicts = [json.dumps(world_to_dict(w)) for w in randoms.values()]
    assert len(set(dicts)) == len(dicts)
    assert len({len(w.rooms) for w in randoms.values()}) >= 4


def test_random_worlds_are_valid(randoms):
    kinds_seen: set[str] = set()
    surfaces_seen: set[str] = set()
    false_tabletops = unused = 0
    for seed, w in randoms.items():
        assert layout_problems(w) == [], seed
        assert 3 <= len(w.rooms) <= 8, seed
        assert [r.kind for r in w.rooms].count("corridor") == 1
        assert {wp.room for wp in w.waypoints} == {r.name for r in w.rooms}
        assert all(d.width >= 0.9 for d in w.doors) and len(w.doors) == len(w.rooms) - 1
        assert w.people and all(w.table(p.desk).kind == "desk" for p in w.people)
        assert all(w.chair(p.chair).table == p.desk for p in w.people)
        used = {t.id for t in w.used_tables()}
        assert all(c.table in used for c in w.chairs)
        counts: dict[str, int] = {}
        for c in w.chairs:
            counts[c.table] = counts.get(c.table, 0) + 1
        assert max(counts.values()) <= 6
        for t in w.tables:
            room = w.room(t.room)
            assert Polygon(room.polygon).buffer(-0.1).contains(Polygon(t.polygon))
            if t.kind == "storage":
                assert not t.used and room.kind in ("storage", "office")
        for s in w.surfaces:
            if s.kind == "coffee_table":
                assert s.height < 0.6
            if s.kind == "shelf":
                assert s.height > 1.1
            if s.kind in ("cabinet", "safebox") and Polygon(s.polygon).area >= 0.3:
                false_tabletops += 0.6 <= s.height <= 1.1
        for m in w.meetings:
            assert w.table(m.table).kind == "meeting" and len(m.attendees) >= 2
        kinds_seen |= {r.kind for r in w.rooms}
        surfaces_seen |= {s.kind for s in w.surfaces}
        unused += sum(not t.used for t in w.tables)
        wp_points = [Point(p.x, p.y) for p in w.waypoints]
        assert all(any(Polygon(r.polygon).contains(p) for r in w.rooms) for p in wp_points)
    assert kinds_seen == {"office", "meeting", "kitchen", "storage", "corridor"}
    assert surfaces_seen == {"safebox", "cabinet", "coffee_table", "shelf"}
    assert false_tabletops > 0 and unused > 0


def test_layout_problems_detects_overlap(replica):
    d = world_to_dict(replica)
    d["tables"][1]["polygon"] = [[1.5, 12.1], [2.9, 12.1], [2.9, 12.8], [1.5, 12.8]]
    problems = layout_problems(world_from_dict(d))
    assert any("o1_desk1 and o1_desk2 overlap" in p for p in problems)
    d = world_to_dict(replica)
    d["waypoints"][0]["x"], d["waypoints"][0]["y"] = 1.1, 11.5
    assert any("WayPoint1" in p for p in layout_problems(world_from_dict(d)))
