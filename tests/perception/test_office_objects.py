"""Office objects a COCO model sees (tv, laptop, cup, …) are lifted to 3D, checked (on or above the
floor, not a flat wall), stored as their own kind and written to each region's GeoJSON properties."""

from __future__ import annotations

import numpy as np
import pytest

from hcviz.geometry import CameraIntrinsics
from hcviz.params import PerceptionParams
from hcviz.perception.detector.base import Detection
from hcviz.perception.sweep import SweepPerception
from hcviz_testkit.box_scenes import synthetic_sweep

MONITOR = (1.70, -0.25, 0.72, 1.78, 0.25, 1.10)
SCENE = [
    (-1.0, -3.0, -0.05, 4.0, 3.0, 0.0),  # floor
    (3.0, -3.0, 0.0, 3.1, 3.0, 2.6),  # the wall ahead
    (1.4, -0.6, 0.68, 2.1, 0.6, 0.72),  # a desk
    MONITOR,
]
INTR = CameraIntrinsics.xtion(320, 240)


def _pixel_box(box, t_map_camera) -> tuple[float, float, float, float]:
    corners = np.array(
        [[x, y, z] for x in (box[0], box[3]) for y in (box[1], box[4]) for z in (box[2], box[5])]
    )
    cam = (corners - t_map_camera[:3, 3]) @ t_map_camera[:3, :3]
    u = INTR.fx * cam[:, 0] / cam[:, 2] + INTR.cx
    v = INTR.fy * cam[:, 1] / cam[:, 2] + INTR.cy
    return float(u.min()), float(v.min()), float(u.max()), float(v.max())


class _Seen:
    """Stands in for a COCO model (the real one is tested with the shared YOLOX-nano): a "tv" box
    on the monitor, another on bare wall, a "cup" box on the floor beneath the desk's far side."""

    classes = ("person", "chair", "tv", "cup")

    def __init__(self, boxes: list[Detection]) -> None:
        self.boxes = boxes

    def detect(self, rgb, depth=None):
        return list(self.boxes)


@pytest.fixture
def sweep():
    return synthetic_sweep(
        SCENE, position=(0.0, 0.0), height=1.2, pans_deg=(0.0,), tilts_deg=(-10.0,), intr=INTR
    )


def test_a_monitor_is_kept_and_a_wall_is_not(sweep):
    t = sweep.frames[0].T_map_camera
    monitor = _pixel_box(MONITOR, t)
    wall = _pixel_box((3.0, 0.5, 1.3, 3.0, 1.0, 1.8), t)
    det = _Seen([Detection("tv", 0.9, monitor), Detection("tv", 0.8, wall)])
    result = SweepPerception(PerceptionParams(depth_stride=2), det).process(sweep)
    tvs = [o for o in result.observations if o.kind == "tv"]
    assert len(tvs) == 1, [(o.kind, o.x, o.y, o.z) for o in result.observations]
    tv = tvs[0]
    assert 1.6 < tv.x < 1.9 and abs(tv.y) < 0.3 and 0.7 < tv.z < 1.15
    assert any("tv not kept: a flat wall" in w for w in result.warnings), result.warnings


def test_objects_are_written_to_the_region_they_fall_in(sweep):
    from shapely.geometry import box as shp_box

    from hcviz.analysis.objects import objects_by_region, office_objects
    from hcviz.observations import ObservationBatch

    t = sweep.frames[0].T_map_camera
    det = _Seen([Detection("tv", 0.9, _pixel_box(MONITOR, t))])
    obs = SweepPerception(PerceptionParams(), det).process(sweep).observations
    twice = [*obs, *[o for o in obs if o.kind == "tv"]]  # seen again in a second sweep: one object
    objects = office_objects(ObservationBatch.from_observations(twice))
    assert [(o.kind, o.observations) for o in objects] == [("tv", 2)]

    class R:
        def __init__(self, rid, poly):
            self.id, self.polygon = rid, poly

    by = objects_by_region(objects, [R("r0", shp_box(1.3, -0.7, 2.2, 0.7)), R("r1", shp_box(-1, -1, 0, 0))])
    assert [o.kind for o in by["r0"]] == ["tv"] and by["r1"] == [] and by[""] == []


def test_the_onnx_class_map_keeps_office_classes_the_model_has(tmp_path):
    from hcviz.perception.detector.onnx import COCO_CLASSES, OFFICE_CLASS_MAP, OnnxDetector, grid_cells
    from hcviz_testkit.onnx_models import export_constant_model, letterbox_centre, noise_image

    s = 320
    g = grid_cells(s, s)
    out = np.zeros((1, 84, g), np.float32)
    for i, (cls, box) in enumerate([("person", (10, 20, 60, 90)), ("tv", (100, 30, 180, 95))]):
        out[0, :4, i] = letterbox_centre(box)
        out[0, 4 + COCO_CLASSES.index(cls), i] = 0.9
    model = export_constant_model(tmp_path / "m.onnx", out)
    plain = OnnxDetector(model)
    office = OnnxDetector(model, extra_classes=OFFICE_CLASS_MAP)
    assert [d.kind for d in plain.detect(noise_image())] == ["person"]
    assert sorted(d.kind for d in office.detect(noise_image())) == ["person", "tv"]
    assert plain.identity != office.identity  # the office objects are part of the cache key
