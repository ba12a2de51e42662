"""SweepPerception end to end on a synthetic sweep with a scripted detector; bad input handled."""

from __future__ import annotations

import re

import numpy as np
import pytest

from hcviz.geometry import CameraIntrinsics
from hcviz.params import PerceptionParams
from hcviz.perception import Detection, Detector, NullDetector, SweepPerception
from hcviz_testkit.box_scenes import office_boxes, render_depth, synthetic_sweep

INTR = CameraIntrinsics.xtion(320, 240)
CHAIR_BOX = 9  # index of the chair-sized block in office_boxes()


class ScriptedDetector:
    """Returns, for each image, the boxes it was told for that image (looked up by identity)."""

    classes = ("chair", "person")

    def __init__(self) -> None:
        self.script: dict[int, list[Detection]] = {}
        self.calls = 0

    def detect(self, rgb: np.ndarray, depth: np.ndarray | None = None) -> list[Detection]:
        self.calls += 1
        return list(self.script.get(id(rgb), []))


@pytest.fixture(scope="module")
def sweep_and_detector():
    sw = synthetic_sweep(intr=INTR, pans_deg=(-140.0, -120.0, -100.0, -80.0, 0.0), tilts_deg=(30.0, 0.0))
    det = ScriptedDetector()
    boxes = office_boxes()
    for f in sw.frames:
        _, ids = render_depth(boxes, INTR, f.T_map_camera)
        vv, uu = np.nonzero(ids == CHAIR_BOX)
        if len(uu) > 200:
            box = (uu.min() - 3.0, vv.min() - 3.0, uu.max() + 3.0, vv.max() + 3.0)
            det.script[id(f.color)] = [Detection("chair", 0.9, box), Detection("chair", 0.1, box)]
    assert len(det.script) >= 2, "the chair block must be seen in several frames"
    return sw, det


def test_protocol():
    assert isinstance(ScriptedDetector(), Detector)
    assert isinstance(NullDetector(), Detector)


def test_all_chair_detections_stored_and_lifted(sweep_and_detector):
    sw, det = sweep_and_detector
    res = SweepPerception(PerceptionParams(), det).process(sw)
    chairs = [o for o in res.observations if o.kind == "chair"]
    # one per frame whose box is inside the image (low-score duplicates are dropped by the threshold);
    # border boxes are dropped with a warning
    dropped = sum(
        int(m.group(1)) for w in res.warnings for m in [re.match(r"(\d+) chair box not lifted", w)] if m
    )
    assert len(chairs) >= 2
    assert len(chairs) + dropped == len(det.script)
    truth = np.array([0.425, -1.675])
    for o in chairs:
        assert np.linalg.norm([o.x - truth[0], o.y - truth[1]]) < 0.15
        assert o.score == pytest.approx(0.9)
        assert o.sweep_id == sw.sweep_id and o.waypoint == sw.waypoint
        assert sw.t <= o.t <= sw.end_ns * 1e-9
        assert o.polygon.shape[1] == 2 and o.area > 0.1
        assert "frame" in o.meta and "box" in o.meta
    tables = [o for o in res.observations if o.kind == "tabletop"]
    assert any(abs(o.z - 0.72) < 0.03 for o in tables)
    assert res.coverage_cells.dtype == np.int32 and len(res.coverage_cells) > 50
    for key in ("tabletops", "detector", "lifting", "total"):
        assert key in res.timings


def test_bad_frames_warn_and_the_rest_is_processed(sweep_and_detector):
    sw, det = sweep_and_detector
    import copy

    bad = copy.copy(sw)
    bad.frames = [copy.copy(f) for f in sw.frames]
    bad.frames[0].depth = np.full_like(sw.frames[0].depth, np.nan)  # all depth missing
    t = bad.frames[1].T_map_camera.copy()
    t[0, 3] = np.nan
    bad.frames[1].T_map_camera = t  # broken pose
    bad.warnings = ["frame 7: no transform map -> camera at 12.3 s; frame dropped"]  # as the reader reports
    # a box on a depth hole and a box at the border in frame 2
    f2 = bad.frames[2]
    f2.depth = f2.depth.copy()
    f2.depth[100:140, 100:140] = np.nan
    det.script[id(f2.color)] = [
        Detection("chair", 0.8, (100.0, 100.0, 139.0, 139.0)),
        Detection("person", 0.8, (0.0, 50.0, 40.0, 200.0)),
    ]
    try:
        res = SweepPerception(PerceptionParams(), det).process(bad)
    finally:
        del det.script[id(f2.color)]
    text = "\n".join(res.warnings)
    assert "all depth missing" in text
    assert "pose is not finite" in text
    assert "no transform" not in text  # the reader's warnings stay in sweep.warnings (not repeated)
    assert "depth" in text and "border" in text
    assert any(o.kind == "tabletop" for o in res.observations)
    assert res.timings["frames"] == len(sw.frames) - 2


def test_no_usable_frames():
    sw = synthetic_sweep(intr=CameraIntrinsics.xtion(160, 120), pans_deg=(0.0,), tilts_deg=(30.0,))
    sw.frames[0].depth[:] = np.nan
    res = SweepPerception(PerceptionParams(), NullDetector()).process(sw)
    assert res.observations == [] and len(res.coverage_cells) == 0
    assert any("no usable frames" in w for w in res.warnings)


def test_failing_detector_is_a_warning():
    class Broken:
        classes = ("chair",)

        def detect(self, rgb, depth=None):
            raise RuntimeError("boom")

    sw = synthetic_sweep(intr=CameraIntrinsics.xtion(160, 120), pans_deg=(0.0,), tilts_deg=(30.0,))
    res = SweepPerception(PerceptionParams(), Broken()).process(sw)
    assert any("detector failed" in w for w in res.warnings)
