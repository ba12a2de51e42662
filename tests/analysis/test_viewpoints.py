"""Where to watch each region from, on synthetic occupancy maps built from wall polygons.

Every visibility claim of :mod:`hcviz.analysis.viewpoints` (Open3D rays against the grid) is
checked independently here: shapely LineStrings from the pose to the region's samples against the
wall polygons the map was rasterised from, the camera's range and field of view applied by hand.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import shapely
from shapely.geometry import LineString, Point, Polygon, box

from hcviz.analysis.viewpoints import compute_viewpoints, region_samples
from hcviz.errors import ParamsError
from hcviz.params import Params, ViewpointParams
from hcviz.recording.types import OccupancyMap

RES = 0.05
SIZE = (12.0, 6.0)
# Two rooms, A (x < 5.95) and B (x > 6.05), a wall between them with a door at y in [4.5, 5.5].
# Every wall edge lies on a cell boundary, so the grid holds exactly the wall polygons.
OUTER = [box(0, 0, 12, 0.1), box(0, 5.9, 12, 6), box(0, 0, 0.1, 6), box(11.9, 0, 12, 6)]
DIVIDER = [box(5.95, 0, 6.05, 4.5), box(5.95, 5.5, 6.05, 6)]
WALLS = OUTER + DIVIDER
DOOR = box(5.95, 4.5, 6.05, 5.5)
REGION_A = box(4.6, 1.0, 5.4, 2.0)  # in room A, just in front of the divider, far from the door
WAYPOINTS = [(2.0, 3.0), (9.0, 1.5)]


def occupancy(walls: list[Polygon], size: tuple[float, float] = SIZE) -> OccupancyMap:
    """The walls rasterised: a cell is occupied (100) when its centre is inside one, free (0) else."""
    rows, cols = int(round(size[1] / RES)), int(round(size[0] / RES))
    gx, gy = np.meshgrid((np.arange(cols) + 0.5) * RES, (np.arange(rows) + 0.5) * RES)
    data = np.zeros((rows, cols), np.int8)
    data[shapely.contains_xy(shapely.union_all(walls), gx, gy)] = 100
    return OccupancyMap(data, RES, (0.0, 0.0))


def in_fov_by_hand(pose: tuple[float, float, float], samples: np.ndarray, p: ViewpointParams) -> np.ndarray:
    """(S,) bool: samples within ±hfov/2 of the pose's yaw."""
    x, y, yaw = pose
    if p.hfov_deg >= 360:
        return np.ones(len(samples), bool)
    off = np.abs((np.arctan2(samples[:, 1] - y, samples[:, 0] - x) - yaw + math.pi) % (2 * math.pi) - math.pi)
    return off <= math.radians(p.hfov_deg) / 2 + 1e-9


def reached_by_hand(
    xy: tuple[float, float], samples: np.ndarray, walls: list[Polygon], p: ViewpointParams
) -> np.ndarray:
    """(S,) bool: samples within range whose segment from ``xy`` crosses no wall polygon."""
    dist = np.hypot(samples[:, 0] - xy[0], samples[:, 1] - xy[1])
    lines = np.array([LineString([xy, tuple(s)]) for s in samples], dtype=object)
    blocked = shapely.intersects(lines, shapely.union_all(walls))
    return (dist <= p.camera_range) & (dist >= p.min_range) & ~blocked


def seen_by_hand(
    pose: tuple[float, float, float], samples: np.ndarray, walls: list[Polygon], p: ViewpointParams
) -> np.ndarray:
    """(S,) bool: what the pose sees — range, field of view and walls by shapely, none of the code
    under test."""
    return reached_by_hand(pose[:2], samples, walls, p) & in_fov_by_hand(pose, samples, p)


def test_a_viewpoint_sees_its_region_unobstructed() -> None:
    p = ViewpointParams()
    res = compute_viewpoints(occupancy(WALLS), [("a", REGION_A)], p, robot_xy=WAYPOINTS)
    (r,) = res.regions
    assert len(r.best) == p.per_region
    assert r.best[0].visible_fraction == pytest.approx(1.0)
    for v in r.best:
        by_hand = seen_by_hand((v.x, v.y, v.yaw), r.samples, WALLS, p)
        # the fraction claimed is the fraction the pose's unobstructed rays reach (one sample of slack
        # for a ray that grazes a wall corner)
        assert abs(by_hand.sum() - v.visible_fraction * len(r.samples)) <= 1
    best = r.best[0]
    assert seen_by_hand((best.x, best.y, best.yaw), r.samples, WALLS, p).all()
    # the samples stand for the region's area: a lattice inside the polygon
    assert shapely.contains_xy(REGION_A, r.samples[:, 0], r.samples[:, 1]).all()
    assert len(r.samples) == pytest.approx(REGION_A.area / p.sample_step**2, rel=0.25)
    # best first, and the alternatives are apart
    fr = [v.visible_fraction for v in r.best]
    assert fr == sorted(fr, reverse=True)
    for i, v in enumerate(r.best):
        for w in r.best[i + 1 :]:
            assert math.hypot(v.x - w.x, v.y - w.y) >= p.min_separation


def test_a_pose_behind_a_wall_is_never_chosen() -> None:
    p = ViewpointParams()
    res = compute_viewpoints(occupancy(WALLS), [("a", REGION_A)], p, robot_xy=WAYPOINTS)
    (r,) = res.regions
    cands = res.candidates
    in_b = cands[:, 0] > 6.05
    assert in_b.sum() > 100 and (~in_b).sum() > 100  # both rooms hold candidates (both are driven)
    # Room B's candidates within range of the region: those that only see the wall (no sample is
    # reachable by a straight line, by hand) score 0; the few that look through the door score less
    # than the best.
    near_b = np.flatnonzero(in_b & (shapely.distance(REGION_A, shapely.points(cands)) <= p.camera_range))
    assert len(near_b) > 50
    only_wall = [k for k in near_b if not reached_by_hand(tuple(cands[k]), r.samples, WALLS, p).any()]
    assert len(only_wall) > 20
    assert np.all(r.candidate_scores[only_wall] == 0)
    assert r.candidate_scores[near_b].max() < r.best[0].visible_fraction
    # and every chosen pose stands in the region's room or sees it through the door
    for v in r.best:
        in_room_a = v.x < 5.95
        through_door = LineString([(v.x, v.y), tuple(r.samples.mean(axis=0))]).intersects(DOOR)
        assert in_room_a or through_door, v
    # the reported scores match the hand-made check at each candidate's own best yaw for a few
    for k in np.flatnonzero(r.candidate_scores > 0)[::97]:
        x, y = cands[k]
        reached = reached_by_hand((x, y), r.samples, WALLS, p)
        best_by_hand = max(
            (reached & in_fov_by_hand((x, y, math.radians(a)), r.samples, p)).sum()
            for a in np.arange(0, 360, p.yaw_step_deg)
        )
        assert abs(best_by_hand - r.candidate_scores[k] * len(r.samples)) <= 1


def test_poses_are_in_reachable_free_space() -> None:
    p = ViewpointParams(robot_radius=0.35)
    occ = occupancy(WALLS)
    res = compute_viewpoints(occ, [("a", REGION_A)], p, robot_xy=WAYPOINTS)
    walls = shapely.union_all(WALLS)
    pts = shapely.points(res.candidates)
    assert len(res.candidates) > 200
    assert np.all(shapely.distance(walls, pts) >= p.robot_radius - 1e-9)
    assert not shapely.contains_xy(walls, res.candidates[:, 0], res.candidates[:, 1]).any()
    # outside the region by the robot's radius too (it does not stand among the chairs)
    assert np.all(shapely.distance(REGION_A, pts) >= p.robot_radius - 1e-9)
    for v in res.regions[0].best:
        assert walls.distance(Point(v.x, v.y)) >= p.robot_radius - 1e-9
    # the grid's spacing: candidates on a lattice of grid_step
    xs = np.unique(np.round(res.candidates[:, 0], 6))
    assert np.allclose(np.diff(xs), p.grid_step)


def test_only_the_driven_part_of_the_map_holds_candidates() -> None:
    # Room C (x in [8, 11.9], y in [3, 5.9]) is sealed: the robot never drove it, so no candidate
    # is in it, and its region is seen from nowhere (only walls face it from outside).
    sealed = [box(7.95, 2.95, 8.05, 5.9), box(7.95, 2.95, 11.9, 3.05)]
    walls = WALLS + sealed
    region_c = box(9.5, 4.0, 10.5, 5.0)
    res = compute_viewpoints(
        occupancy(walls), [("a", REGION_A), ("c", region_c)], ViewpointParams(), robot_xy=WAYPOINTS
    )
    inside_c = (res.candidates[:, 0] > 8.05) & (res.candidates[:, 1] > 3.05)
    assert not inside_c.any()
    a, c = res.regions
    assert a.best and not c.best
    assert c.coverable_fraction == 0
    assert any("region c" in n for n in res.notes)
    # with a waypoint inside room C, its candidates appear and the region gets viewpoints
    res2 = compute_viewpoints(
        occupancy(walls), [("c", region_c)], ViewpointParams(), robot_xy=[*WAYPOINTS, (9.0, 4.0)]
    )
    assert res2.regions[0].best and res2.regions[0].best[0].visible_fraction == pytest.approx(1.0)


def test_the_greedy_cover_sees_every_region() -> None:
    p = ViewpointParams()
    regions = [
        ("a", REGION_A),
        ("a2", box(0.6, 4.4, 1.8, 5.4)),
        ("b", box(10.0, 0.6, 11.2, 1.6)),
        ("b2", box(7.0, 4.6, 8.0, 5.4)),
    ]
    res = compute_viewpoints(occupancy(WALLS), regions, p, robot_xy=WAYPOINTS)
    assert 2 <= len(res.cover) <= len(regions) + 2  # one room's regions need more than one view
    for rid, poly in regions:
        samples = region_samples(poly, p.sample_step)
        assert res.covered_fraction[rid] >= p.cover_fraction - 1e-9
        seen = np.zeros(len(samples), bool)
        for pose in res.cover:
            seen |= seen_by_hand((pose.x, pose.y, pose.yaw), samples, WALLS, p)
        # by hand, the cover's poses see the region (within a grazing sample per pose)
        assert seen.sum() >= res.covered_fraction[rid] * len(samples) - len(res.cover)
        assert seen.mean() > 0.8
    # greedy: each pose added fewer (or as many) new samples than the one before
    new = [c.new_samples for c in res.cover]
    assert new == sorted(new, reverse=True) and new[-1] > 0
    # the same inputs, the same poses
    again = compute_viewpoints(occupancy(WALLS), regions, p, robot_xy=WAYPOINTS)
    assert again.to_dict() == res.to_dict()


def test_panorama_and_field_of_view() -> None:
    # A ring around a pose: one 58° view from its centre sees a sixth of it, a panorama all of it.
    ring = Point(3.0, 3.0).buffer(2.0).difference(Point(3.0, 3.0).buffer(1.2))
    scores = {}
    for hfov in (58.0, 360.0):
        res = compute_viewpoints(
            occupancy(WALLS), [("ring", ring)], ViewpointParams(hfov_deg=hfov), robot_xy=WAYPOINTS
        )
        k = int(np.argmin(np.hypot(*(res.candidates - (3.0, 3.0)).T)))
        assert np.hypot(*(res.candidates[k] - (3.0, 3.0))) < 0.2
        scores[hfov] = res.regions[0].candidate_scores[k]
    assert scores[360.0] == pytest.approx(1.0)
    assert scores[58.0] == pytest.approx(58 / 360, abs=0.04)


def test_the_camera_looks_over_the_table_it_watches_but_never_through_a_wall() -> None:
    table = box(2.0, 1.0, 3.0, 2.0)  # a free-standing table in room A, on the map
    around = box(1.6, 0.6, 3.4, 2.4)  # its region: the table and its chairs' floor
    occ = occupancy(WALLS + [table])
    over = compute_viewpoints(
        occ, [("t", around)], ViewpointParams(), robot_xy=WAYPOINTS, see_through=[table]
    )
    best = over.regions[0].best[0]
    assert best.visible_fraction == pytest.approx(1.0)
    # by hand, against the walls alone (the table is seen over): every sample
    assert seen_by_hand((best.x, best.y, best.yaw), over.regions[0].samples, WALLS, ViewpointParams()).all()
    # not seen over: the samples on the table (and some behind it) are hidden
    flat = compute_viewpoints(
        occ, [("t", around)], ViewpointParams(see_over_tables=False), robot_xy=WAYPOINTS, see_through=[table]
    )
    assert flat.regions[0].best[0].visible_fraction <= 1 - table.area / around.area + 0.02
    # a tabletop footprint that reaches into the wall opens no hole in it: room B still sees nothing
    # of region A from behind the wall
    spill = box(4.6, 1.0, 6.3, 2.0)
    res = compute_viewpoints(
        occ, [("a", REGION_A)], ViewpointParams(), robot_xy=WAYPOINTS, see_through=[spill]
    )
    r = res.regions[0]
    cands = res.candidates
    behind = [
        k
        for k in np.flatnonzero((cands[:, 0] > 6.05) & (cands[:, 1] < 4.0))
        if not reached_by_hand(tuple(cands[k]), r.samples, WALLS, ViewpointParams()).any()
    ]
    assert len(behind) > 20 and np.all(r.candidate_scores[behind] == 0)


def test_process_writes_viewpoints_into_regions_geojson(tmp_path, capsys) -> None:
    """`hcviz process` on a real recording (its map, its waypoints) and its real store: every
    region's properties carry ``viewpoints`` in the contract's shape, and ``hcviz viewpoints
    --json`` reports the same poses and a cover of every region."""
    from hcviz.cli import main
    from hcviz.recording.open import open_recording
    from hcviz_testkit.app_fixtures import synthetic_recording_with_store

    rec = synthetic_recording_with_store(tmp_path / "rec.mcap", 10, seed=0)
    assert main(["process", str(rec), "--out", str(tmp_path / "out")]) == 0
    fc = json.loads((tmp_path / "out" / "regions.geojson").read_text())
    occ = open_recording(rec).read_map()
    free = occ.data == 0
    assert len(fc["features"]) >= 2
    seen_any = 0
    for feat in fc["features"]:
        vps = feat["properties"]["viewpoints"]
        assert isinstance(vps, list) and len(vps) <= ViewpointParams().per_region
        for vp in vps:
            assert len(vp) == 4 and all(isinstance(v, float) for v in vp)
            x, y, yaw, frac = vp
            col, row = (
                int((x - occ.origin_xy[0]) / occ.resolution),
                int((y - occ.origin_xy[1]) / occ.resolution),
            )
            assert free[row, col] and -math.pi <= yaw <= math.pi and 0 < frac <= 1
        seen_any += bool(vps)
        assert [v[3] for v in vps] == sorted((v[3] for v in vps), reverse=True)
    assert seen_any == len(fc["features"])  # an open office: every region is seen from somewhere
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["viewpoints"]["cover"]
    capsys.readouterr()
    assert main(["viewpoints", str(rec), "--json", "--out", str(tmp_path / "vp.json")]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report == json.loads((tmp_path / "vp.json").read_text())
    by_id = {str(f["properties"]["id"]): f["properties"]["viewpoints"] for f in fc["features"]}
    assert {r["id"]: r["viewpoints"] for r in report["regions"]} == by_id
    assert all(v > 0 for v in report["covered_fraction"].values()) and report["cover"]
    # `hcviz export --format geojson` writes regions.geojson as `process` does, viewpoints included
    assert main(["export", str(rec), "--format", "geojson", "--out", str(tmp_path / "x.geojson")]) == 0
    exported = json.loads((tmp_path / "x.geojson").read_text())
    assert [f["properties"] for f in exported["features"]] == [f["properties"] for f in fc["features"]]
    # off: no viewpoints in the GeoJSON; and a bad value is one line naming the field
    (tmp_path / "off.json").write_text(json.dumps({"viewpoints": {"enabled": False}}))
    assert (
        main(["process", str(rec), "--out", str(tmp_path / "off"), "--params", str(tmp_path / "off.json")])
        == 0
    )
    off = json.loads((tmp_path / "off" / "regions.geojson").read_text())
    assert all("viewpoints" not in f["properties"] for f in off["features"])
    (tmp_path / "bad.json").write_text(json.dumps({"viewpoints": {"hfov_deg": 0}}))
    capsys.readouterr()
    assert main(["viewpoints", str(rec), "--params", str(tmp_path / "bad.json")]) == 2
    assert "viewpoints.hfov_deg: must be > 0" in capsys.readouterr().err


def test_viewpoint_parameters_are_validated() -> None:
    with pytest.raises(ParamsError, match=r"viewpoints.grid_step: must be >= 0.05"):
        Params.from_dict({"viewpoints": {"grid_step": 0.01}})
    with pytest.raises(ParamsError, match=r"viewpoints.min_range: must be <= viewpoints.camera_range"):
        Params.from_dict({"viewpoints": {"min_range": 6.0, "camera_range": 5.0}})
    with pytest.raises(ParamsError, match=r"viewpoints.per_region: must be an integer"):
        Params.from_dict({"viewpoints": {"per_region": 2.5}})
    assert Params.from_dict({"viewpoints": {"hfov_deg": 360}}).viewpoints.hfov_deg == 360.0
