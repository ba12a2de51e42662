"""Lifting detection boxes to the map frame, on synthetic depth with known geometry."""

from __future__ import annotations

import numpy as np
import pytest

from hcviz.geometry import CameraIntrinsics, pan_tilt_camera_pose
from hcviz.params import PerceptionParams
from hcviz.perception.lifting import lift_box, lift_box_explain
from hcviz_testkit.box_scenes import render_depth

PARAMS = PerceptionParams()
INTR = CameraIntrinsics.xtion()
# floor, a wall 4.5 m ahead, and 2.5 m ahead, 0.3 m to the left (y +): a chair-sized block
# (0.45 x 0.45 x 0.9) or a person-sized one (0.3 deep, 0.45 wide, 1.7 tall)
BLOCKS = {"chair": (2.3, 0.05, 0.0, 2.75, 0.5, 0.9), "person": (2.4, 0.05, 0.0, 2.7, 0.5, 1.7)}
BACKGROUND = [(-1.0, -3.0, -0.05, 6.0, 3.0, 0.0), (4.5, -3.0, 0.0, 4.6, 3.0, 2.5)]


def _truth_centre(kind: str = "chair") -> np.ndarray:
    b = BLOCKS[kind]
    return np.array([(b[0] + b[3]) / 2, (b[1] + b[4]) / 2, (b[2] + b[5]) / 2])


def _scene(tilt_deg: float = 15.0, pan_deg: float = 0.0, kind: str = "chair"):
    t = pan_tilt_camera_pose(0.0, 0.0, 1.7, np.radians(pan_deg), np.radians(tilt_deg))
    depth, ids = render_depth([*BACKGROUND, BLOCKS[kind]], INTR, t)
    return t, depth, ids


def _bbox(ids: np.ndarray, k: int, pad: int = 8) -> tuple[float, float, float, float]:
    vv, uu = np.nonzero(ids == k)
    return (uu.min() - pad, vv.min() - pad, uu.max() + pad, vv.max() + pad)  # a loose box, background inside


@pytest.mark.parametrize("kind", ["chair", "person"])
def test_lift_centroid_near_truth_with_background_in_box(kind):
    t, depth, ids = _scene(kind=kind)
    box = _bbox(ids, 2)
    obj = lift_box(box, depth, INTR, t, kind, PARAMS)
    assert obj is not None
    truth = _truth_centre(kind)
    assert np.linalg.norm(obj.centroid[:2] - truth[:2]) < 0.08, (obj.centroid, truth)
    assert 0.1 < obj.centroid[2] < truth[2] * 2
    # footprint convex, CCW, contains the centroid, of plausible size
    from shapely.geometry import Point, Polygon

    poly = Polygon(obj.footprint)
    assert poly.is_valid and poly.contains(Point(obj.centroid[:2]))
    x, y = obj.footprint[:, 0], obj.footprint[:, 1]
    assert (x * np.roll(y, -1) - np.roll(x, -1) * y).sum() > 0
    assert 0.2 < poly.area < 0.8


def test_lift_ignores_depth_beyond_range_and_floor():
    t, depth, ids = _scene()
    box = _bbox(ids, 2, pad=30)  # lots of floor and wall inside
    obj = lift_box(box, depth, INTR, t, "chair", PARAMS)
    assert obj is not None
    assert np.linalg.norm(obj.centroid[:2] - _truth_centre()[:2]) < 0.1
    assert obj.range_m < 3.0


def test_depth_hole_gives_none_with_reason():
    t, depth, ids = _scene()
    box = _bbox(ids, 2)
    holed = depth.copy()
    u0, v0, u1, v1 = (int(c) for c in box)
    holed[v0 : v1 + 1, u0 : u1 + 1] = np.nan
    reasons: list[str] = []
    assert lift_box(box, holed, INTR, t, "chair", PARAMS, reasons) is None
    assert reasons and "depth" in reasons[0]
    # zeros (the 16UC1 "no reading") are holes too
    zeros = np.where(np.isnan(holed), 0.0, holed).astype(np.float32)
    obj, why = lift_box_explain(box, zeros, INTR, t, "chair", PARAMS)
    assert obj is None and "depth" in why


def test_border_box_gives_none_with_reason():
    t, depth, ids = _scene()
    obj, why = lift_box_explain((0.0, 100.0, 80.0, 300.0), depth, INTR, t, "person", PARAMS)
    assert obj is None and "border" in why
    obj, why = lift_box_explain((500.0, 300.0, 640.0, 480.0), depth, INTR, t, "chair", PARAMS)
    assert obj is None and "border" in why
    # the bottom border is fine (chairs near the robot in the downward frames)
    box = _bbox(ids, 2)
    obj, why = lift_box_explain((box[0], box[1], box[2], 479.0), depth, INTR, t, "chair", PARAMS)
    assert obj is not None, why


def test_only_far_depth_gives_none():
    t, depth, ids = _scene(tilt_deg=-10.0)
    far = np.full_like(depth, 7.0)  # everything beyond max_range (5 m)
    obj, why = lift_box_explain((200.0, 150.0, 300.0, 300.0), far, INTR, t, "chair", PARAMS)
    assert obj is None and "depth" in why


def test_degenerate_box():
    t, depth, _ = _scene()
    obj, why = lift_box_explain((300.0, 200.0, 300.5, 200.5), depth, INTR, t, "chair", PARAMS)
    assert obj is None and "degenerate" in why
    obj, why = lift_box_explain((float("nan"), 0.0, 1.0, 1.0), depth, INTR, t, "chair", PARAMS)
    assert obj is None


@pytest.mark.parametrize("tilt", [25.0, 30.0])
def test_table_top_in_front_of_a_chair_is_passed_over(tilt):
    """A chair tucked behind a desk: the nearest dense depth in its box is the desk's top, a flat
    layer; the lifted centre must be the chair's, not the desk's front edge."""
    t = pan_tilt_camera_pose(0.0, 0.0, 1.7, 0.0, np.radians(tilt))
    desk = (1.5, -0.6, 0.70, 2.2, 0.9, 0.74)  # a desk top 0.74 m high, 0.1 m in front of the chair
    depth, ids = render_depth([*BACKGROUND, BLOCKS["chair"], desk], INTR, t)
    chair_v, chair_u = np.nonzero(ids == 2)
    both_v = np.nonzero((ids == 2) | (ids == 3))[0]
    # the chair's columns, from its top down over the desk in front of it
    box = (float(chair_u.min()), float(chair_v.min()), float(chair_u.max()), float(both_v.max()))
    assert np.nanmedian(depth[ids == 3]) < np.nanmedian(depth[ids == 2])  # the desk is nearer
    obj = lift_box(box, depth, INTR, t, "chair", PARAMS)
    assert obj is not None
    truth = _truth_centre("chair")
    assert np.linalg.norm(obj.centroid[:2] - truth[:2]) < 0.12, (obj.centroid, truth)
