"""Chairs and people over days, the patrol schedule, the occupancy map and the ground truth."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from shapely.geometry import LineString, Point, Polygon

from hcviz.sim.dynamics import CHAIR_MIN_GAP, CHAIR_TABLE_MAX, chair_layout, day_index, scene_at, weekday
from hcviz.sim.patrol import PAN_TILT_PATTERNS, occupancy_map, patrol_schedule, start_epoch, sweep_duration
from hcviz.sim.random_world import random_world
from hcviz.sim.replica import replica_world
from hcviz.sim.truth import build_truth, read_truth, write_truth
from hcviz.sim.world import PERSON_RADIUS, chair_footprint

MONDAY = start_epoch("2026-03-02")
H = 3600.0


@pytest.fixture(scope="module")
def replica():
    return replica_world()


@pytest.fixture(scope="module")
def worlds(replica):
    return [replica, random_world(2), random_world(11), random_world(24)]


def _times(days: int = 10) -> list[float]:
    return [
        MONDAY + d * 86400 + h * H + 97.0
        for d in range(days)
        for h in (3, 8.75, 10.1, 11.3, 12.2, 14.3, 16.9)
    ]


def test_start_date_is_a_monday_at_midnight():
    assert weekday(MONDAY) == 0 and MONDAY % 86400 == 0
    assert day_index(MONDAY + 86399) == day_index(MONDAY)


def test_scene_is_deterministic(replica):
    t = MONDAY + 10.1 * H
    assert scene_at(replica, t, 3) == scene_at(replica, t, 3)
    assert scene_at(replica_world(), t, 3) == scene_at(replica, t, 3)
    other = [scene_at(replica, MONDAY + d * 86400 + 10.1 * H, 4) for d in range(3)]
    same = [scene_at(replica, MONDAY + d * 86400 + 10.1 * H, 3) for d in range(3)]
    assert [s.chairs for s in other] != [s.chairs for s in same]


def test_chairs_stay_out_of_tables_and_walls(worlds):
    for w in worlds:
        furniture = [Polygon(t.polygon) for t in w.tables] + [Polygon(s.polygon) for s in w.surfaces]
        walls = [LineString([(x.x0, x.y0), (x.x1, x.y1)]) for x in w.walls]
        floor = [Polygon(r.polygon) for r in w.rooms]
        for t in _times(8):
            st = scene_at(w, t, 1)
            assert [c.id for c in st.chairs] == [c.id for c in w.chairs]
            for c in st.chairs:
                fp = Polygon(chair_footprint(c.x, c.y, c.yaw))
                assert not any(fp.intersects(f) for f in furniture), (w.name, c)
                assert min(fp.distance(x) for x in walls) > 0.05, (w.name, c)
                assert any(f.contains(fp) for f in floor)
                assert Polygon(w.table(c.table).polygon).distance(Point(c.x, c.y)) <= CHAIR_TABLE_MAX + 1e-9
            xy = np.array([[c.x, c.y] for c in st.chairs])
            d = np.hypot(*(xy[:, None, :] - xy[None, :, :]).transpose(2, 0, 1))
            np.fill_diagonal(d, 9.0)
            assert d.min() >= CHAIR_MIN_GAP - 0.11, w.name  # a desk owner's seat may be 0.1 m off its spot


def test_chairs_move_between_days_and_sometimes_drift(replica):
    home = {c.id: c for c in replica.chairs}
    layouts = [chair_layout(replica, day_index(MONDAY) + d, 0) for d in range(40)]
    moved = drift = 0
    for lay in layouts:
        for cid, (x, y, _yaw, table) in lay.items():
            c = home[cid]
            if table == c.table:
                assert math.hypot(x - c.x, y - c.y) <= 0.4 + 1e-9
                moved += math.hypot(x - c.x, y - c.y) > 0.05
            else:
                drift += 1
                assert replica.table(table).used
    n = 40 * len(home)
    assert moved > 0.4 * n
    assert 0.02 * n < drift < 0.25 * n
    # weekends keep Friday's layout
    fri, sat = day_index(MONDAY) + 4, day_index(MONDAY) + 5
    assert chair_layout(replica, sat, 0) == chair_layout(replica, fri, 0)


def test_nights_and_weekends_are_empty(worlds):
    for w in worlds:
        for d in range(14):
            t0 = MONDAY + d * 86400
            assert scene_at(w, t0 + 3 * H, 0).people == ()
            assert scene_at(w, t0 + 22.5 * H, 0).people == ()
            if weekday(t0) >= 5:
                assert scene_at(w, t0 + 11 * H, 0).people == ()


def test_work_hours_have_people(worlds):
    for w in worlds:
        counts = [
            len(scene_at(w, MONDAY + d * 86400 + h * H, 0).people)
            for d in range(5)
            for h in (9.9, 11.2, 14.6)
        ]
        assert np.mean(counts) >= 0.5 * len(w.people), w.name


def test_people_sit_on_chairs_and_stand_in_free_space(worlds):
    activities: set[str] = set()
    for w in worlds:
        furniture = [Polygon(t.polygon) for t in w.tables] + [Polygon(s.polygon) for s in w.surfaces]
        floor = [Polygon(r.polygon).buffer(-0.05) for r in w.rooms]
        for t in _times(5) + [MONDAY + h * H for h in np.arange(8, 18, 0.37)]:
            st = scene_at(w, t, 2)
            chairs = {c.id: c for c in st.chairs}
            occupied = [c.occupied_by for c in st.chairs if c.occupied_by]
            assert len(occupied) == len(set(occupied))
            for p in st.people:
                activities.add(p.activity)
                if p.posture == "sitting":
                    c = chairs[p.chair]
                    assert c.occupied_by == p.id and (c.x, c.y, c.yaw) == (p.x, p.y, p.yaw)
                else:
                    assert p.chair is None
                    body = Point(p.x, p.y).buffer(PERSON_RADIUS)
                    assert not any(body.intersects(f) for f in furniture), (w.name, p)
                    assert any(f.contains(body) for f in floor), (w.name, p)
                    for c in st.chairs:
                        assert not body.intersects(Polygon(chair_footprint(c.x, c.y, c.yaw))), (w.name, p, c)
            for c in st.chairs:
                if c.occupied_by:
                    assert st.person(c.occupied_by).chair == c.id
    assert {"desk", "meeting", "kitchen", "walking"} <= activities


def test_desk_workers_sit_at_their_own_desk(replica):
    st = scene_at(replica, MONDAY + 86400 + 11.2 * H, 0)
    at_desk = [p for p in st.people if p.activity == "desk"]
    assert at_desk
    for p in at_desk:
        person = replica.person(p.id)
        assert p.posture == "sitting" and p.chair == person.chair
        assert st.chair(p.chair).table == person.desk


def test_replica_patrol(replica):
    sweeps = patrol_schedule(replica, 30, 0)
    assert len(sweeps) == 720
    assert [s.sweep_id for s in sweeps] == list(range(720))
    starts = [s.start_t for s in sweeps]
    assert starts == sorted(starts) and starts[0] >= MONDAY and starts[-1] < MONDAY + 30 * 86400
    assert all(b - a > sweep_duration("complete") for a, b in zip(starts, starts[1:]))
    assert len({day_index(t) for t in starts}) == 30
    for wp in replica.waypoints:
        hours = {int((s.start_t - MONDAY) % 86400 // 3600) for s in sweeps if s.waypoint.id == wp.id}
        assert len(hours) >= 12, wp.id
    assert any(weekday(t) >= 5 for t in starts) and any((t % 86400) < 5 * 3600 for t in starts)
    assert patrol_schedule(replica, 30, 0) == sweeps and patrol_schedule(replica, 30, 1) != sweeps
    assert 55 <= sweep_duration("complete") <= 65 and 18 <= sweep_duration("medium") <= 22


def test_patterns_and_random_defaults(replica):
    assert len(PAN_TILT_PATTERNS["complete"]) == 51 and len(PAN_TILT_PATTERNS["medium"]) == 17
    assert PAN_TILT_PATTERNS["complete"][0] == (-160.0, -30.0)
    assert {t for _, t in PAN_TILT_PATTERNS["complete"]} == {-30.0, 0.0, 30.0}
    assert {t for _, t in PAN_TILT_PATTERNS["medium"]} == {-30.0}
    w = random_world(4)
    sweeps = patrol_schedule(w, 2, 0, pattern="medium")
    assert len(sweeps) == 2 * 4 * len(w.waypoints) and len(sweeps[0].frames) == 17
    assert len(patrol_schedule(replica, 1, 0, sweeps_per_day=6)) == 6
    with pytest.raises(ValueError, match="pattern"):
        patrol_schedule(replica, 1, 0, pattern="spiral")
    with pytest.raises(ValueError, match="YYYY-MM-DD"):
        patrol_schedule(replica, 1, 0, start_date="March")


def test_occupancy_map(replica):
    m = occupancy_map(replica)

    def cell(x, y):
        return int(m.data[int((y - m.origin_xy[1]) / m.resolution), int((x - m.origin_xy[0]) / m.resolution)])

    for wp in replica.waypoints:
        assert cell(wp.x, wp.y) == 0
    for w in replica.walls:
        assert cell((w.x0 + w.x1) / 2 + 0.001, (w.y0 + w.y1) / 2 + 0.001) == 100
    for d in replica.doors:
        assert cell(d.x, d.y + 0.01) == 0
    assert cell(3.3, 2.4) == 100  # meeting table
    assert cell(15.0, 2.0) == -1  # outside the floor
    assert m.data.dtype == np.int8


def test_truth(replica, tmp_path):
    sweeps = patrol_schedule(replica, 1, 0)[:5]
    states = [scene_at(replica, s.start_t, 0) for s in sweeps]
    poses = [[s.waypoint.x, s.waypoint.y, 0.0] for s in sweeps]
    vis = [{"chairs": {"chair01": 120}, "people": {}, "tables": {"o1_desk1": 3000}} for _ in sweeps]
    truth = build_truth(replica, sweeps, states, poses, vis, recording="x.mcap", days=1)
    assert truth["world"] == {"name": "replica", "seed": 0} and truth["recording"] == "x.mcap"
    assert len(truth["tables"]) == 15 and sum(not t["used"] for t in truth["tables"]) == 1
    safebox = next(s for s in truth["surfaces"] if s["kind"] == "safebox")
    assert safebox["is_table_height"] and safebox["passes_table_rules"]
    assert len(truth["reference_regions"]) == 14
    assert [s["sweep_id"] for s in truth["sweeps"]] == [0, 1, 2, 3, 4]
    assert truth["sweeps"][2]["robot_true_pose"] == poses[2]
    assert len(truth["chairs_per_sweep"]["3"]) == 17
    assert set(truth["chairs_per_sweep"]["0"][0]) == {"id", "x", "y", "yaw", "table", "occupied_by"}
    assert truth["visibility"]["4"] == vis[4]
    path = tmp_path / "rec.truth.json"
    write_truth(path, truth)
    assert read_truth(path) == json.loads(json.dumps(truth))
    with pytest.raises(ValueError, match="5 sweeps"):
        build_truth(replica, sweeps, states[:2], poses)
