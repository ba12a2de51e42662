"""Geometry, parameters, sweep selection and window parsing."""

from __future__ import annotations

import json
from dataclasses import dataclass, replace

import numpy as np
import pytest

from hcviz.errors import HcvizError
from hcviz.geometry import (
    R_LINK_OPTICAL,
    CameraIntrinsics,
    make_pose,
    matrix_to_quat_xyzw,
    quat_xyzw_to_matrix,
    rot_x,
    rot_y,
    rot_z,
    transform_points,
    xyzw_to_wxyz,
)
from hcviz.params import Params, perception_hash
from hcviz.workflows.sweeps import paper_subset, parse_window, select_sweeps


def test_quaternion_round_trip_random_rotations():
    rng = np.random.default_rng(1)
    for _ in range(50):
        r = rot_z(rng.uniform(-3, 3)) @ rot_y(rng.uniform(-1.5, 1.5)) @ rot_x(rng.uniform(-3, 3))
        q = matrix_to_quat_xyzw(r)
        assert q[3] >= 0
        np.testing.assert_allclose(quat_xyzw_to_matrix(q), r, atol=1e-9)


def test_known_quaternion_and_viser_order():
    q = matrix_to_quat_xyzw(rot_z(np.pi / 2))
    np.testing.assert_allclose(q, [0, 0, np.sqrt(0.5), np.sqrt(0.5)], atol=1e-12)
    np.testing.assert_allclose(xyzw_to_wxyz([1, 2, 3, 4]), [4, 1, 2, 3])


def test_optical_frame_looks_along_link_x():
    # The optical z axis (forward) is the link's x axis; optical x (right) is link -y.
    np.testing.assert_allclose(R_LINK_OPTICAL @ [0, 0, 1], [1, 0, 0])
    np.testing.assert_allclose(R_LINK_OPTICAL @ [1, 0, 0], [0, -1, 0])
    np.testing.assert_allclose(np.linalg.det(R_LINK_OPTICAL), 1.0)


def test_backproject_plane_at_known_depth():
    cam = CameraIntrinsics.xtion(64, 48)
    depth = np.full((48, 64), 2.0, np.float32)
    depth[0, :] = np.nan
    depth[1, :] = 0.0
    pts = cam.backproject(depth)
    assert len(pts) == 46 * 64
    np.testing.assert_allclose(pts[:, 2], 2.0)
    # The principal point maps onto the optical axis.
    centre = cam.ray_directions()[int(cam.cy), int(cam.cx)]
    assert abs(centre[0]) < 0.02 and abs(centre[1]) < 0.02
    # A pose moves them.
    moved = transform_points(make_pose(np.eye(3), [1, 2, 3]), pts)
    np.testing.assert_allclose(moved[:, 2], 5.0)


def test_scaled_intrinsics_keep_field_of_view():
    cam = CameraIntrinsics.xtion()
    half = cam.scaled(0.5)
    assert (half.width, half.height) == (320, 240)
    assert np.isclose(cam.width / cam.fx, half.width / half.fx)


def test_params_round_trip_and_defaults(tmp_path):
    p = Params()
    assert p.reasoning.tau_e == 0.1 and p.reasoning.tau_p == 1.0 and p.reasoning.tau_d == 0.5
    assert p.reasoning.dbscan_eps == 0.6 and p.reasoning.dbscan_min_samples == 2
    assert p.table_rules.max_normal_angle_deg == 17.0 and p.table_rules.min_area == 0.3
    assert (p.table_rules.min_height, p.table_rules.max_height) == (0.6, 1.1)
    assert p.density.sigma2 == 1.0 and p.density.peak_min_distance == 2.0
    changed = replace(p, reasoning=replace(p.reasoning, tau_p=0.4, tau_e_mode="buffer"))
    path = tmp_path / "params.json"
    changed.to_json(path)
    assert Params.from_json(path) == changed


def test_params_file_errors_name_the_problem(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"reasoning": {"tau_q": 1}}))
    with pytest.raises(ValueError, match=r"bad.json.*tau_q"):
        Params.from_json(bad)
    bad.write_text("{not json")
    with pytest.raises(ValueError, match="not a parameter file"):
        Params.from_json(bad)


def test_perception_hash_changes_only_with_perception_params():
    p = Params()
    q = replace(p, reasoning=replace(p.reasoning, tau_p=0.2))
    r = replace(p, perception=replace(p.perception, voxel_size=0.05))
    assert perception_hash(p.perception) == perception_hash(q.perception)
    assert perception_hash(p.perception) != perception_hash(r.perception)


@dataclass
class FakeInfo:
    """A sweep-index row (the reader's SweepInfo has these fields)."""

    sweep_id: int
    waypoint: str
    start_ns: int
    end_ns: int


def _index(days=30, per_day=24, waypoints=("a", "b", "c", "d", "e", "f")):
    rows = []
    for k in range(days * per_day):
        t = int((k * 3600 + 600 * (k // per_day % 7)) * 1e9)
        rows.append(FakeInfo(k, waypoints[k % len(waypoints)], t, t + int(60e9)))
    return rows


def test_paper_subset_spreads_over_waypoints_and_hours():
    index = _index()
    ids = paper_subset(index, 16)
    assert len(ids) == 16 and len(set(ids)) == 16
    chosen = [index[i] for i in ids]
    wps = {s.waypoint for s in chosen}
    assert wps == {"a", "b", "c", "d", "e", "f"}
    for wp in wps:
        hours = [int((s.start_ns * 1e-9 % 86400) // 3600) for s in chosen if s.waypoint == wp]
        assert len(set(hours)) == len(hours), f"{wp} visited twice at the same hour: {hours}"
    days = {int(s.start_ns * 1e-9 // 86400) for s in chosen}
    assert len(days) >= 4
    assert paper_subset(index, 16) == ids  # deterministic


def test_paper_subset_small_recordings():
    index = _index(days=1, per_day=5)
    assert paper_subset(index, 16) == [0, 1, 2, 3, 4]
    assert paper_subset(index, 0) == []
    assert paper_subset([], 16) == []


def test_window_parsing_seconds_and_iso():
    start = 1_000_000.0
    assert parse_window("0,3600", start) == (start, start + 3600)
    t0, t1 = parse_window("1970-01-12T13:46:40Z,1970-01-12T14:46:40", start)
    assert (t0, t1) == (1_000_000.0, 1_003_600.0)
    with pytest.raises(HcvizError, match="T0,T1"):
        parse_window("12", start)
    with pytest.raises(HcvizError, match="neither"):
        parse_window("yesterday,today", start)
    with pytest.raises(HcvizError, match="before start"):
        parse_window("100,50", start)


def test_select_sweeps_window_and_count():
    index = _index(days=2)
    assert len(select_sweeps(index)) == 48
    first_day = select_sweeps(index, window="0,86399")
    assert first_day == list(range(24))
    assert len(select_sweeps(index, sweeps=16)) == 16
    with pytest.raises(HcvizError, match="either"):
        select_sweeps(index, window="0,1", sweeps=3)


def test_perception_hash_follows_the_detector_weights(tmp_path, monkeypatch):
    import hcviz.params as params_module

    weights = tmp_path / "weights.pt"
    assert params_module.detector_identity(weights) == "none"
    weights.write_bytes(b"one")
    first = params_module.detector_identity(weights)
    weights.write_bytes(b"two!")
    assert params_module.detector_identity(weights) != first
    monkeypatch.setattr(params_module, "detector_identity", lambda: "a")
    hash_a = perception_hash(Params().perception)
    monkeypatch.setattr(params_module, "detector_identity", lambda: "b")
    assert perception_hash(Params().perception) != hash_a
