"""3D verification of detections: real depth (the TUM frame), simulated frames, synthetic blocks,
and the reasoning-time re-filtering of stored numbers."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from hcviz.geometry import R_LINK_OPTICAL, CameraIntrinsics, make_pose, pan_tilt_camera_pose, rot_y, rot_z
from hcviz.observations import Observation, ObservationBatch
from hcviz.params import Params, ParamsError, PerceptionParams, VerificationParams
from hcviz.perception.lifting import lift_box_explain
from hcviz.perception.relabel import STAT_NAMES, apply_verification, decide, stats_row
from hcviz.perception.verify import floor_pose_from_depth, measure_detection, verify_detection
from hcviz_testkit.box_scenes import render_depth

VP = VerificationParams()
PP = PerceptionParams()
REALDATA = Path(__file__).resolve().parents[3] / "shared" / "realdata" / "rgbd"


def _verify(box, depth, intr, t, kind):
    """Lift as perception does, then verify (the range of the lifted depth mode)."""
    lifted, why = lift_box_explain(box, depth, intr, t, kind, PP)
    assert lifted is not None, why
    return verify_detection(box, depth, intr, t, kind, VP, range_m=lifted.range_m)


# ---------------------------------------------------------------------------------------------
# real depth: the TUM frame (two office chairs, a desk, a partition wall; nobody in it)


@pytest.fixture(scope="module")
def tum():
    if not (REALDATA / "TUM_depth.png").exists():
        pytest.skip(f"the dev set's real RGB-D frames are not here ({REALDATA}; a clone without ../shared)")
    from hcviz.perception.rgbd_eval import load_depth

    depth = load_depth(REALDATA / "TUM_depth.png", "scale:5000")
    intr = CameraIntrinsics(640, 480, 535.4, 539.2, 320.1, 247.6)
    t, floor = floor_pose_from_depth(depth, intr)
    return depth, intr, t, floor


def test_tum_floor_found_where_the_dataset_says(tum):
    _, _, _, floor = tum
    # README: the camera ≈ 1.7 m above the floor, tilted ≈ 29° down
    assert abs(floor["height"] - 1.7) < 0.15
    assert abs(floor["tilt_deg"] - 29.0) < 5.0


def test_tum_person_box_on_the_partition_wall_is_rejected(tum):
    depth, intr, t, _ = tum
    # the flat partition panel behind the desk, above the desk top (a phantom of the built-in model)
    v = _verify((428, 7, 582, 197), depth, intr, t, "person")
    assert not v.accepted, v
    assert v.reason


def test_tum_person_box_on_an_empty_chair_is_rejected_and_the_chairs_are_kept(tum):
    depth, intr, t, _ = tum
    for box in ((386, 98, 597, 362), (35, 153, 246, 420)):  # phantoms on the two empty chairs
        v = _verify(box, depth, intr, t, "person")
        assert not v.accepted, v
    for box in ((27, 265, 238, 480), (383, 187, 538, 426)):  # the two real office chairs
        v = _verify(box, depth, intr, t, "chair")
        assert v.accepted, v
        assert v.stats["bottom"] < 0.3 and 0.6 < v.stats["top"] < 1.3


def test_tum_globe_on_the_cabinet_is_not_a_chair(tum):
    depth, intr, t, _ = tum
    v = _verify((59, 10, 159, 199), depth, intr, t, "chair")
    assert not v.accepted and "floating" in v.reason, v


# ---------------------------------------------------------------------------------------------
# simulated frames (hcviz.sim): a standing and a seated person are kept, a wall patch is not


@pytest.fixture(scope="module")
def sim_scene():
    from hcviz.sim.dynamics import ChairState, PersonState, SceneState
    from hcviz.sim.render import OfficeRenderer
    from hcviz.sim.world import Room, Table, Wall, World, rect

    walls = [Wall(-3, -3, 3, -3), Wall(3, -3, 3, 3), Wall(3, 3, -3, 3), Wall(-3, 3, -3, -3)]
    desk = Table("desk1", "R", "desk", rect(1.0, 1.8, 2.4, 2.6), 0.74)
    world = World("verify-room", [Room("R", "office", rect(-3, -3, 3, 3))], walls, [desk], [])
    intr = CameraIntrinsics.xtion()
    r = OfficeRenderer(world, intr, seed=1, clutter=False)
    r.set_state(
        SceneState(
            1772452800.0,
            (ChairState("c1", 1.7, 1.3, np.pi / 2, "desk1", "p2"),),
            (
                PersonState("p1", -0.6, 1.6, -np.pi / 2, "standing", None, "walking"),
                PersonState("p2", 1.7, 1.3, np.pi / 2, "sitting", "c1", "desk"),
            ),
        )
    )
    T = make_pose(rot_z(np.radians(90.0)) @ rot_y(np.radians(15.0)), [0.3, -1.5, 1.6]) @ make_pose(
        R_LINK_OPTICAL, [0, 0, 0]
    )
    res = r.render(T, rng=np.random.default_rng(0))
    boxes = {b["id"]: b["box"] for b in r.boxes(res)}
    return res.depth, intr, T, boxes


def test_sim_standing_person_is_kept(sim_scene):
    depth, intr, t, boxes = sim_scene
    v = _verify(boxes["p1"], depth, intr, t, "person")
    assert v.accepted, v
    assert v.stats["bottom"] < 0.3 and v.stats["top"] > 1.5


def test_sim_seated_person_is_kept(sim_scene):
    depth, intr, t, boxes = sim_scene
    v = _verify(boxes["p2"], depth, intr, t, "person")
    assert v.accepted, v
    assert v.stats["top"] < 1.5  # seated: the head well below a standing one


def test_sim_person_box_on_the_bare_wall_is_rejected(sim_scene):
    depth, intr, t, boxes = sim_scene
    # the far wall (y = 3) left of the standing person: a flat vertical patch, nothing person-like
    v = _verify((40, 60, 120, 200), depth, intr, t, "person")
    assert not v.accepted, v


# ---------------------------------------------------------------------------------------------
# synthetic blocks with known geometry

INTR = CameraIntrinsics.xtion()
FLOOR = (-1.0, -3.0, -0.05, 8.0, 3.0, 0.0)
WALL = (5.0, -3.0, 0.0, 5.1, 3.0, 2.8)


def _blocks_box(blocks, k, tilt=15.0):
    t = pan_tilt_camera_pose(0.0, 0.0, 1.6, 0.0, np.radians(tilt))
    depth, ids = render_depth([FLOOR, WALL, *blocks], INTR, t)
    vv, uu = np.nonzero(ids == 2 + k)
    return depth, t, (uu.min() - 3.0, vv.min() - 3.0, uu.max() + 3.0, vv.max() + 3.0)


def test_floating_person_box_is_rejected():
    # a body-sized block whose points are all at 1.2–1.9 m with nothing below it
    depth, t, box = _blocks_box([(2.5, -0.25, 1.2, 2.8, 0.25, 1.9)], 0)
    v = _verify(box, depth, INTR, t, "person")
    assert not v.accepted and "floating" in v.reason, v
    assert v.stats["bottom"] > 1.1


def test_picture_on_the_wall_is_rejected():
    picture = (4.97, -0.4, 1.1, 5.0, 0.4, 1.9)  # a thin panel on the wall, 0.8 m wide
    depth, t, box = _blocks_box([picture], 0, tilt=5.0)
    v = _verify(box, depth, INTR, t, "person")
    assert not v.accepted, v
    # a flat box standing on the floor is a flat vertical surface too (a cabinet or door face; a
    # real body is not flat: the simulated standing person above is kept)
    depth, t, box = _blocks_box([(2.4, -0.4, 0.0, 2.7, 0.4, 1.75)], 0)
    v = _verify(box, depth, INTR, t, "person")
    assert not v.accepted and v.reason in ("flat vertical surface", "box top filled (a panel or cabinet)"), v


def test_flat_vertical_rule_and_disabled_verification():
    stats = {k: 0.0 for k in STAT_NAMES} | {
        "n": 500,
        "range": 2.0,
        "bottom": 0.05,
        "top": 1.7,
        "height": 1.65,
        "width": 0.6,
        "plane_rms": 0.004,
        "plane_tilt_deg": 3.0,
    }
    ok, why = decide("person", stats, VP)
    assert not ok and why == "flat vertical surface"
    ok, _ = decide("person", stats | {"plane_rms": 0.08}, VP)
    assert ok
    assert decide("person", stats, dataclasses.replace(VP, enabled=False)) == (True, "")
    assert decide("person", {}, VP) == (True, "")  # no numbers stored: no evidence against it
    assert decide("tabletop", stats, VP) == (True, "")


# ---------------------------------------------------------------------------------------------
# reasoning time: stored numbers re-filtered by a threshold change


def _det(kind: str, x: float, stats: dict) -> Observation:
    return Observation(
        kind=kind,
        sweep_id=1,
        waypoint="w",
        t=0.0,
        x=x,
        y=0.0,
        z=0.9,
        score=0.9,
        polygon=np.array([[x - 0.2, -0.2], [x + 0.2, -0.2], [x + 0.2, 0.2], [x - 0.2, 0.2]]),
        meta={"verify": stats},
    )


def test_threshold_change_refilters_stored_detections_without_perception():
    base = {k: 0.0 for k in STAT_NAMES} | {
        "n": 800,
        "range": 2.0,
        "height": 0.8,
        "width": 0.4,
        "plane_rms": 0.06,
        "plane_tilt_deg": 10.0,
        "top_fill": 0.3,
    }
    obs = [
        _det("person", 0.0, base | {"bottom": 0.05, "top": 1.7}),  # standing
        _det("person", 2.0, base | {"bottom": 0.7, "top": 1.3}),  # seated, chair back hiding the seat
        _det("chair", 4.0, base | {"bottom": 0.1, "top": 0.9}),
    ]
    batch = ObservationBatch.from_observations(obs)
    stats = np.stack([stats_row(o.meta["verify"]) for o in obs])
    vb, codes = apply_verification(batch, stats, VP)
    assert list(vb.kind) == ["person", "person", "chair"] and not codes.any()
    strict = dataclasses.replace(VP, person_max_bottom=0.5)
    vb, codes = apply_verification(batch, stats, strict)
    assert list(vb.kind) == ["person", "person_rejected", "chair"]
    assert codes[1] > 0
    # reasoning and density select kind == "person": only the accepted one counts
    assert int((vb.kind == "person").sum()) == 1


def test_app_slider_refilters_without_perception(tmp_path):
    from hcviz.app.controls import with_param
    from hcviz.app.state import AppState
    from hcviz.memory import SweepRecord
    from hcviz.memory.sqlite import SQLiteStore

    base = {k: 0.0 for k in STAT_NAMES} | {
        "n": 800,
        "range": 2.0,
        "height": 0.8,
        "width": 0.4,
        "plane_rms": 0.06,
        "plane_tilt_deg": 10.0,
        "top_fill": 0.3,
    }
    obs = [
        _det("person", 0.0, base | {"bottom": 0.05, "top": 1.7}),
        _det("person", 2.0, base | {"bottom": 0.7, "top": 1.3}),
    ]
    params = Params()

    class Source:
        recording = None

        def __init__(self) -> None:
            self.path = tmp_path / "s.hcdb"
            store = SQLiteStore(self.path)
            from hcviz.params import perception_hash

            store.write_sweep(
                SweepRecord(
                    sweep_id=1,
                    waypoint="w",
                    start_t=0.0,
                    end_t=1.0,
                    params_hash=perception_hash(params.perception),
                    status="done",
                ),
                obs,
                np.zeros((1, 2), np.int32),
            )
            store.close()
            self.processed = 0

        def sweep_index(self):
            from hcviz.recording.types import SweepInfo

            return [SweepInfo(1, "w", 0, 1_000_000_000)]

        def open_store(self):
            return SQLiteStore(self.path)

        def process(self, *a, **k):  # perception must not run again
            self.processed += 1
            raise AssertionError("perception re-ran")

    src = Source()
    state = AppState(src, params, params_dir=tmp_path)
    state._load_processed()
    a = state.recompute_now()
    assert a.summary["density"]["person_detections"] == 2
    state.params = with_param(state.params, "verification.person_max_bottom", 0.5)
    a = state.recompute_now()
    assert a.summary["density"]["person_detections"] == 1
    assert a.summary["verification"]["person_rejected"] == 1
    assert src.processed == 0


def test_params_section_validates():
    with pytest.raises(ParamsError, match=r"verification\.plane_max_rms: must be >= 0"):
        Params.from_dict({"verification": {"plane_max_rms": -1}})
    with pytest.raises(
        ParamsError, match=r"verification\.person_min_height: must be <= verification\.person_max_height"
    ):
        Params.from_dict({"verification": {"person_min_height": 3.0, "person_max_height": 2.0}})
    assert Params.from_dict({"verification": {"enabled": False}}).verification.enabled is False


def test_notice_only_for_the_builtin_model_off_the_simulator(tmp_path):
    from hcviz.perception.detector.choice import choose_detector
    from hcviz.sim.simulate import simulate

    real = tmp_path / "robot.mcap"
    real.write_bytes(b"not an mcap")
    real.with_suffix(".truth.json").write_text("{}")  # a file's name is not what the recording says
    got = choose_detector("builtin", real)
    assert got.spec == "builtin" and got.notice and "hcviz models pull yolox-nano" in got.notice
    assert choose_detector("onnx:x.onnx", real).notice is None
    auto = choose_detector("auto", real)  # nothing pulled: the built-in model, with the notice
    assert auto.spec == "builtin" and auto.notice
    sim = tmp_path / "office.mcap"
    simulate("replica", 1, sim, pattern="medium", width=64, height=48, max_sweeps=1, progress=False)
    assert choose_detector("builtin", sim).notice is None
    assert (
        choose_detector("auto", sim) == choose_detector("auto", sim)
        and choose_detector("auto", sim).notice is None
    )


def test_measure_without_depth_is_nan():
    depth = np.full((480, 640), np.nan, np.float32)
    s = measure_detection(
        (100, 100, 200, 300), depth, INTR, pan_tilt_camera_pose(0, 0, 1.6, 0, 0.2), "person"
    )
    assert s["n"] == 0 and np.isnan(s["top"])
