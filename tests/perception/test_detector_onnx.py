"""Detector plug-ins through ONNX Runtime: every output layout decoded to the right boxes and
classes (tiny models exported here with torch that output a fixed tensor), the real YOLOX-nano
on real COCO photos, one-line errors for wrong models, the cache key, `evaluate-detector`."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

ort = pytest.importorskip("onnxruntime", reason="ONNX detectors need onnxruntime (pip install 'hcviz[onnx]')")
torch = pytest.importorskip("torch")
pytest.importorskip("onnx", reason="exporting the tiny test models needs the onnx package (dev extra)")

from hcviz.errors import DetectorError  # noqa: E402
from hcviz.perception.detector.base import iou_matrix  # noqa: E402
from hcviz.perception.detector.onnx import (  # noqa: E402
    COCO_CLASSES,
    OnnxDetector,
    decode_raw,
    grid_cells,
    letterbox,
    onnx_identity,
    parse_class_map,
    recognise_layout,
)
from hcviz.perception.detector.plugins import detector_identity_for, load_detector, parse_detector_spec  # noqa: E402
from hcviz_testkit.onnx_models import export_constant_model, letterbox_centre, noise_image  # noqa: E402
from hcviz_testkit.replica import simulate_small_replica  # noqa: E402

REALDATA = Path(__file__).resolve().parents[3] / "shared" / "realdata"
YOLOX = REALDATA / "models" / "yolox_nano" / "yolox_nano.onnx"
COCO_DIR = REALDATA / "coco"
COCO_LABELS = COCO_DIR / "instances_person_chair.json"
needs_yolox = pytest.mark.skipif(
    not YOLOX.is_file() or not COCO_LABELS.is_file(),
    reason=f"the real YOLOX-nano and COCO dev images are not here ({REALDATA})",
)

PERSON, CHAIR, CAR = COCO_CLASSES.index("person"), COCO_CLASSES.index("chair"), COCO_CLASSES.index("car")
S = 320  # input size of the tiny models
G = grid_cells(S, S)  # 2100
IMG_W, IMG_H = 200, 100  # letterbox: r = 1.6, 320 × 160 placed at y = 80 (centred) or 0 (top-left)
# (class, score, box in the image's pixels)
TRUE = [(PERSON, 0.9, (10.0, 20.0, 60.0, 90.0)), (CHAIR, 0.7, (100.0, 30.0, 180.0, 95.0))]


def _check(dets, expected=TRUE, tol=1e-3):
    got = sorted((d.kind, round(d.score, 4), d.box) for d in dets)
    want = sorted((COCO_CLASSES[c], round(s, 4), b) for c, s, b in expected)
    assert [(k, s) for k, s, _ in got] == [(k, s) for k, s, _ in want], got
    for (_, _, gb), (_, _, wb) in zip(got, want):
        np.testing.assert_allclose(gb, wb, atol=tol)


# --------------------------------------------------------------------------------------------
# Each layout, decoded


def test_yolov8_layout(tmp_path):
    out = np.zeros((1, 4 + 80, G), np.float32)
    rows = [
        *TRUE,
        (PERSON, 0.5, (12.0, 21.0, 61.0, 89.0)),  # a duplicate of the person: NMS removes it
        (CAR, 0.95, (120.0, 10.0, 190.0, 40.0)),  # not in the class map: dropped
        (CHAIR, 0.03, (0.0, 0.0, 50.0, 50.0)),
    ]  # under the detector's threshold
    for j, (c, s, b) in enumerate(rows):
        out[0, :4, 100 + j] = letterbox_centre(b)
        out[0, 4 + c, 100 + j] = s
    det = OnnxDetector(export_constant_model(tmp_path / "v8.onnx", out))
    assert det.layout.name == "yolov8" and det.layout.n_classes == 80 and det.layout.input_hw == (S, S)
    assert det.classes == ("person", "chair")
    _check(det.detect(noise_image()))
    assert len(det.detect_batch([noise_image(), noise_image()])) == 2


def test_yolov5_layout(tmp_path):
    out = np.zeros((1, 3 * G, 85), np.float32)
    for j, (c, s, b) in enumerate(TRUE):
        out[0, 5000 + j, :4] = letterbox_centre(b)
        out[0, 5000 + j, 4] = 0.5
        out[0, 5000 + j, 5 + c] = s / 0.5  # score = obj · cls
    det = OnnxDetector(export_constant_model(tmp_path / "v5.onnx", out))
    assert det.layout.name == "yolov5"
    _check(det.detect(noise_image()))


def test_yolox_layout_grid_decoding(tmp_path):
    out = np.zeros((1, G, 85), np.float32)
    r = 1.6  # top-left letterbox: no offset
    for (c, s, b), (stride, gx, gy) in zip(TRUE, [(8, 3, 9), (16, 8, 3)]):
        x0, y0, x1, y1 = (v * r for v in b)
        base = {8: 0, 16: (S // 8) ** 2, 32: (S // 8) ** 2 + (S // 16) ** 2}[stride]
        row = base + gy * (S // stride) + gx
        out[0, row, :4] = [
            (x0 + x1) / 2 / stride - gx,
            (y0 + y1) / 2 / stride - gy,
            np.log((x1 - x0) / stride),
            np.log((y1 - y0) / stride),
        ]
        out[0, row, 4] = 1.0
        out[0, row, 5 + c] = s
    det = OnnxDetector(export_constant_model(tmp_path / "yolox.onnx", out, output_name="output"))
    assert det.layout.name == "yolox" and det.layout.bgr and det.layout.scale == 1.0
    _check(det.detect(noise_image()))


def test_rtdetr_layout_normalised_boxes_no_letterbox(tmp_path):
    out = np.zeros((1, 300, 84), np.float32)
    for j, (c, s, (x0, y0, x1, y1)) in enumerate(TRUE):
        out[0, 7 + j, :4] = [
            (x0 + x1) / 2 / IMG_W,
            (y0 + y1) / 2 / IMG_H,
            (x1 - x0) / IMG_W,
            (y1 - y0) / IMG_H,
        ]
        out[0, 7 + j, 4 + c] = s
    # RT-DETR is NMS-free: a second, overlapping person query stays
    out[0, 50, :4] = out[0, 7, :4]
    out[0, 50, 4 + PERSON] = 0.6
    det = OnnxDetector(export_constant_model(tmp_path / "rtdetr.onnx", out))
    assert det.layout.name == "rtdetr" and det.layout.letterbox == "stretch" and not det.layout.nms
    _check(det.detect(noise_image()), [*TRUE, (PERSON, 0.6, TRUE[0][2])])


def test_rtdetr_logits_get_a_sigmoid():
    layout = recognise_layout((1, 3, S, S), (1, 300, 84))
    out = np.full((300, 84), -20.0, np.float32)
    out[0, :4] = [0.5, 0.5, 0.2, 0.2]
    out[0, 4 + CHAIR] = 2.0
    boxes, scores, cls = decode_raw(out, layout, 0.05)
    assert list(cls) == [CHAIR] and scores[0] == pytest.approx(1 / (1 + np.exp(-2.0)), rel=1e-5)
    np.testing.assert_allclose(boxes[0], [128, 128, 192, 192], atol=1e-3)


def test_ultralytics_end_to_end_layout_by_metadata(tmp_path):
    out = np.zeros((1, 300, 6), np.float32)
    for j, (c, s, b) in enumerate(TRUE):
        cx, cy, w, h = letterbox_centre(b)
        out[0, j] = [cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2, s, c]
    det = OnnxDetector(
        export_constant_model(tmp_path / "yolo26.onnx", out, names=dict(enumerate(COCO_CLASSES)))
    )
    assert det.layout.name == "yolo-e2e"
    _check(det.detect(noise_image()))


def test_class_map_and_metadata_names(tmp_path):
    out = np.zeros((1, 4 + 3, grid_cells(S, S)), np.float32)
    out[0, :4, 0] = letterbox_centre(TRUE[0][2])
    out[0, 4 + 2, 0] = 0.8  # class 2 of the model's own names: "sofa" (an alias of couch)
    path = export_constant_model(tmp_path / "three.onnx", out, names={0: "person", 1: "chair", 2: "sofa"})
    assert OnnxDetector(path).detect(noise_image()) == []
    det = OnnxDetector(path, class_map="person=person,chair=chair,couch=chair")
    (d,) = det.detect(noise_image())
    assert d.kind == "chair" and d.score == pytest.approx(0.8)
    assert parse_class_map(" Dining  Table = table ,diningtable=table") == {"dining table": "table"}
    with pytest.raises(DetectorError, match=r"three\.onnx: class map names 'bed'"):
        OnnxDetector(path, class_map="bed=chair")
    with pytest.raises(DetectorError, match="class map"):
        OnnxDetector(path, class_map="person")


def test_letterbox_matches_the_reference_preprocessing():
    im = noise_image()
    lay = recognise_layout((1, 3, S, S), (1, 84, G))
    x, place = letterbox(im, lay)
    assert x.shape == (1, 3, S, S) and x.dtype == np.float32
    assert (place.sx, place.dx, place.dy) == (1.6, 0.0, 80.0)
    assert np.allclose(x[0, :, :80], 114 / 255) and np.allclose(x[0, :, 240:], 114 / 255)
    lay = recognise_layout((1, 3, S, S), (1, G, 85))
    x, place = letterbox(im, lay)  # YOLOX: BGR 0–255, top left
    assert (place.dx, place.dy) == (0.0, 0.0) and np.all(x[0, :, 160:] == 114)
    assert x[0, 0, 0, 0] == pytest.approx(float(im[0, 0, 2]), abs=40)  # blue channel first


# --------------------------------------------------------------------------------------------
# Wrong models: one line naming the file and what was expected


def test_wrong_models_give_one_line(tmp_path):
    cases = {
        "flat.onnx": (
            export_constant_model(tmp_path / "flat.onnx", np.zeros((1, 7), np.float32)),
            r"output \[1, 7\]: expected",
        ),
        "rank2.onnx": (
            export_constant_model(
                tmp_path / "rank2.onnx", np.zeros((1, 84, G), np.float32), input_shape=(1, 12)
            ),
            r"input 'images' \[1, 12\]: expected one image input \[1, 3, H, W\]",
        ),
        "odd.onnx": (
            export_constant_model(tmp_path / "odd.onnx", np.zeros((1, 2101, 85), np.float32)),
            "expected one output",
        ),
    }
    text = tmp_path / "notes.onnx"
    text.write_text("not a model")
    cases["notes.onnx"] = (text, "not an ONNX model")
    cases["missing.onnx"] = (tmp_path / "missing.onnx", "ONNX model not found")
    for name, (path, pattern) in cases.items():
        with pytest.raises(DetectorError, match=pattern) as info:
            OnnxDetector(path)
        msg = str(info.value)
        assert msg.startswith(str(path)) and "\n" not in msg and name in msg, msg


def test_detector_specs():
    assert parse_detector_spec("builtin") == ("builtin", None)
    assert parse_detector_spec("auto") == ("auto", None)
    assert parse_detector_spec("onnx:/a/b.onnx") == ("onnx", Path("/a/b.onnx"))
    assert parse_detector_spec("yolox-nano") == ("model", "yolox-nano")
    for bad in ("onnx:", "ONNX:x", "", "Yolo X", "../x"):
        with pytest.raises(DetectorError, match="--detector"):
            parse_detector_spec(bad)
    with pytest.raises(DetectorError, match=r"--detector yolo: no such model .*yolox-nano"):
        load_detector("yolo")  # a name, but nothing of that name is pulled
    with pytest.raises(DetectorError, match="nowhere.onnx: ONNX model not found"):
        load_detector("onnx:/nowhere.onnx")


def test_identity_is_the_file_and_settings_not_the_path(tmp_path):
    out = np.zeros((1, 84, G), np.float32)
    a = export_constant_model(tmp_path / "a.onnx", out)
    b = tmp_path / "copy" / "b.onnx"
    b.parent.mkdir()
    b.write_bytes(a.read_bytes())
    c = export_constant_model(tmp_path / "c.onnx", out + 1e-3)
    assert onnx_identity(a) == onnx_identity(b) == OnnxDetector(b).identity
    assert onnx_identity(c) != onnx_identity(a)
    assert onnx_identity(a, "person=person") != onnx_identity(a)
    assert detector_identity_for(f"onnx:{a}") == onnx_identity(a) != detector_identity_for("builtin")


# --------------------------------------------------------------------------------------------
# The real YOLOX-nano on real COCO photos


@needs_yolox
def test_real_yolox_nano_finds_the_people_and_a_chair():
    from hcviz.perception.detector.coco_eval import read_rgb

    labels = json.loads(COCO_LABELS.read_text())
    det = OnnxDetector(YOLOX, threads=2, score_threshold=0.2)
    assert det.layout.name == "yolox" and det.layout.input_hw == (416, 416)
    image_id = 110  # an indoor photo: people at a table, chairs
    gt = [a for a in labels["annotations"] if a["image_id"] == image_id and not a["iscrowd"]]
    dets = det.detect(read_rgb(COCO_DIR / f"{image_id:012d}.jpg"))

    def best_iou(kind: str, cat: int, min_score: float) -> float:
        d = np.array([x.box for x in dets if x.kind == kind and x.score >= min_score]).reshape(-1, 4)
        g = np.array(
            [
                [a["bbox"][0], a["bbox"][1], a["bbox"][0] + a["bbox"][2], a["bbox"][1] + a["bbox"][3]]
                for a in gt
                if a["category_id"] == cat
            ]
        ).reshape(-1, 4)
        m = iou_matrix(d, g)
        return float(m.max()) if m.size else 0.0

    assert best_iou("person", 1, 0.4) >= 0.5
    # at the pipeline's threshold, at least four people of the photo are found (IoU ≥ 0.5)
    d = np.array([x.box for x in dets if x.kind == "person" and x.score >= 0.4])
    g = np.array(
        [
            [a["bbox"][0], a["bbox"][1], a["bbox"][0] + a["bbox"][2], a["bbox"][1] + a["bbox"][3]]
            for a in gt
            if a["category_id"] == 1
        ]
    )
    assert int(np.sum(iou_matrix(g, d).max(axis=1) >= 0.5)) >= 4
    assert best_iou("chair", 62, 0.2) >= 0.5


@needs_yolox
def test_evaluate_detector_command_on_the_dev_images(capsys):
    from hcviz.cli import main

    rc = main(
        [
            "evaluate-detector",
            "--images",
            str(COCO_DIR),
            "--labels",
            str(COCO_LABELS),
            "--detector",
            f"onnx:{YOLOX}",
            "--json",
        ]
    )
    out, err = capsys.readouterr()
    assert rc == 0, err
    result = json.loads(out)
    for cls in ("person", "chair"):
        row = result[cls]
        for key in ("ap50", "precision", "recall"):
            assert 0.0 <= row[key] <= 1.0, (cls, key, row)
        assert row["n_gt"] > 0 and row["threshold"] == 0.4
    assert result["person"]["n_gt"] == 169  # 171 boxes, 2 crowd (ignored)
    assert result["person"]["ap50"] > 0.4  # YOLOX-nano was trained on these train images
    assert result["images"] == 43


def test_evaluate_detector_bad_input_is_one_line(tmp_path, capsys):
    from hcviz.cli import main

    bad = tmp_path / "labels.json"
    bad.write_text("{not json")
    rc = main(["evaluate-detector", "--images", str(tmp_path), "--labels", str(bad), "--json"])
    err = capsys.readouterr().err
    assert rc == 2 and "labels.json: not COCO labels" in err and err.count("\n") == 1, err
    bad.write_text(
        json.dumps(
            {
                "images": [{"id": 1, "file_name": "x.jpg"}],
                "annotations": [],
                "categories": [{"id": 1, "name": "person"}],
            }
        )
    )
    rc = main(["evaluate-detector", "--images", str(tmp_path), "--labels", str(bad)])
    err = capsys.readouterr().err
    assert rc == 2 and "1 of 1 labelled images not found (first: x.jpg)" in err and err.count("\n") == 1, err
    rc = main(["evaluate-detector", "--images", str(tmp_path), "--labels", str(bad), "--detector", "yolo"])
    err = capsys.readouterr().err
    assert rc == 2 and "--detector" in err and err.count("\n") == 1, err


# --------------------------------------------------------------------------------------------
# Parameters and the perception cache key


def test_params_detector_fields_and_the_cache_key(tmp_path):
    import dataclasses

    from hcviz.errors import ParamsError
    from hcviz.params import Params, PerceptionParams, perception_hash

    model = export_constant_model(tmp_path / "m.onnx", np.zeros((1, 84, G), np.float32))
    base = PerceptionParams()
    assert base.detector == "auto" and base.detector_classes == "person=person,chair=chair"
    # auto with no recording to decide from keys (and runs) the built-in model
    assert perception_hash(base) == perception_hash(dataclasses.replace(base, detector="builtin"))
    onnx = dataclasses.replace(base, detector=f"onnx:{model}")
    seats = dataclasses.replace(onnx, detector_classes="person=person,chair=chair,couch=chair")
    hashes = {perception_hash(base), perception_hash(onnx), perception_hash(seats)}
    assert len(hashes) == 3
    # the class map is an ONNX setting: the built-in model's key ignores it
    assert perception_hash(dataclasses.replace(base, detector_classes="person=person")) == perception_hash(
        base
    )
    # a params file names the detector; bad values are one line naming the field
    f = tmp_path / "p.json"
    f.write_text(
        json.dumps({"perception": {"detector": f"onnx:{model}", "detector_classes": "person=person"}})
    )
    assert Params.from_json(f).perception.detector == f"onnx:{model}"
    for bad, what in [
        ({"detector": "Yolo X"}, "perception.detector: must be auto"),
        ({"detector": 1}, "perception.detector: must be a string"),
        ({"detector_classes": "person"}, "perception.detector_classes: expected CLASS=KIND"),
    ]:
        f.write_text(json.dumps({"perception": bad}))
        with pytest.raises(ParamsError, match=what):
            Params.from_json(f)
    missing = dataclasses.replace(base, detector=f"onnx:{tmp_path / 'gone.onnx'}")
    with pytest.raises(DetectorError, match="gone.onnx: ONNX model not found"):
        perception_hash(missing)


@needs_yolox
def test_process_with_the_onnx_detector_through_the_cli(tmp_path, capsys):
    from hcviz.cli import main
    from hcviz.params import PerceptionParams, perception_hash
    from hcviz.workflows.process import store_for

    rec = tmp_path / "tiny.mcap"
    simulate_small_replica(rec, sweeps=2)
    onnx = f"onnx:{YOLOX}"

    def process(*extra: str) -> dict:
        out = tmp_path / f"out{len(list(tmp_path.glob('out*')))}"
        rc = main(["process", str(rec), "--out", str(out), *extra])
        assert rc == 0, capsys.readouterr().err
        return json.loads((out / "summary.json").read_text())

    first = process("--detector", onnx)
    assert first["processed"] == 2 and first["params"]["perception"]["detector"] == onnx
    key_onnx = perception_hash(PerceptionParams(detector=onnx))
    key_builtin = perception_hash(PerceptionParams())
    assert key_onnx != key_builtin
    with store_for(rec, readonly=True) as store:
        assert store.done_sweep_ids(key_onnx) == {s["sweep_id"] for s in store_sweeps(store)}
    assert process("--detector", onnx)["cached"] == 2  # same detector: cached
    assert process()["processed"] == 2  # builtin: another key, perception runs again
    with store_for(rec, readonly=True) as store:
        assert len(store.done_sweep_ids(key_builtin)) == 2
    # a params file names the detector too
    pfile = tmp_path / "p.json"
    pfile.write_text(json.dumps({"perception": {"detector": onnx}}))
    capsys.readouterr()
    rc = main(["evaluate", str(rec), "--params", str(pfile), "--json"])
    out = capsys.readouterr().out
    assert rc == 0 and "perception" in json.loads(out)
    rc = main(["process", str(rec), "--out", str(tmp_path / "bad"), "--detector", "onnx:nowhere.onnx"])
    err = capsys.readouterr().err
    assert rc == 2 and "nowhere.onnx: ONNX model not found" in err and err.count("\n") == 1


def store_sweeps(store) -> list[dict]:
    return [{"sweep_id": s.sweep_id} for s in store.sweeps()]
