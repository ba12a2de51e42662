"""The built-in detector: shipped weights find objects in an unseen world; training smoke test;
target encoding, BN folding, AP computation and weight-file errors."""

from __future__ import annotations

import copy

import cv2
import numpy as np
import pytest
import torch

from hcviz.perception.detector.base import Detection, Detector
from hcviz.perception.detector.infer import (
    DEFAULT_WEIGHTS,
    CenterNetDetector,
    DetectorError,
    fold_batchnorm,
    load_default_detector,
    save_weights,
)
from hcviz.perception.detector.model import (
    CenterNetSmall,
    cell_boxes,
    decode,
    flip_averaged,
    n_parameters,
    non_maximum_suppression,
)
from hcviz.training.data import TEST_SEED, FrameLabels, patrol_eval_frames
from hcviz.training.evaluate import average_precision, iou_matrix
from hcviz.training.train import (
    augment,
    bottom_cut_origin,
    colour_lut,
    detection_loss,
    encode_targets,
    noise_bank,
    recalibrate_detector,
    train_detector,
    train_model,
)

torch.set_num_threads(2)


def test_model_size_and_output_shape():
    m = CenterNetSmall().eval()
    assert 0.6e6 < n_parameters(m) < 1.6e6
    with torch.no_grad():
        hm, reg = m(torch.zeros(1, 3, 240, 320))
    assert hm.shape == (1, 2, 60, 80) and reg.shape == (1, 4, 60, 80)


def _perfect_regression(box_t: torch.Tensor, box_w: torch.Tensor) -> torch.Tensor:
    """Regression outputs that code exactly the target box at every cell that has one."""
    _, _, h, w = box_t.shape
    cy = (torch.arange(h)[:, None] + 0.5) * 4
    cx = (torch.arange(w)[None, :] + 0.5) * 4
    d = torch.stack([cx - box_t[:, 0], cy - box_t[:, 1], box_t[:, 2] - cx, box_t[:, 3] - cy], 1) / 4
    return torch.where(box_w[:, None] > 0, torch.log(d.clamp(min=1e-3)), torch.zeros_like(d))


def test_encode_decode_round_trip():
    lab = FrameLabels(
        np.array([[40, 30, 120, 200], [200, 100, 262, 150], [10, 10, 30, 30]], np.float32),
        np.array([0, 1, 0]),
        np.array([False, False, True]),
        np.zeros(3, np.float32),
        np.zeros(3, np.int64),
        [],
    )
    hm, wt, box_t, box_w = encode_targets([lab])
    assert int(hm.eq(1).sum()) == 2  # the ignored box is not a positive ...
    assert wt[0, 0, 3:7, 3:7].max() == 0  # ... and its area carries no loss
    # each positive's box-loss weights sum to one, over cells inside its box only
    assert float(box_w.sum()) == pytest.approx(2.0, abs=1e-4)
    assert box_w[0, :7, :].sum() == 0 and box_w[0, 50:, :].sum() == 0
    r = _perfect_regression(box_t, box_w)
    logits = torch.logit(hm.clamp(1e-4, 1 - 1e-4))
    dets = sorted(decode(logits, r, 0.5)[0])
    assert [d[0] for d in dets] == [0, 1]
    np.testing.assert_allclose(dets[0][2], (40, 30, 120, 200), atol=0.01)
    np.testing.assert_allclose(dets[1][2], (200, 100, 262, 150), atol=0.01)
    # the loss: GIoU part vanishes for the exact boxes and grows when they are wrong
    _, parts = detection_loss(logits, r, (hm, wt, box_t, box_w))
    _, worse = detection_loss(logits, r + 0.3, (hm, wt, box_t, box_w))
    assert parts["giou"] < 1e-4 < 0.05 < worse["giou"]


def test_crop_keeps_cut_objects_positive_while_enough_is_visible():
    """An object cut by the crop stays a positive while its visible pixels reach the evaluation's bar."""
    img = np.zeros((240, 320, 3), np.uint8)
    lab = FrameLabels(
        np.array([[0, 50, 100, 150], [250, 50, 320, 150]], np.float32),
        np.array([0, 1]),
        np.array([False, False]),
        np.zeros(2, np.float32),
        np.array([40000, 28000]),
        [],
    )
    rng = np.random.default_rng(0)
    for _ in range(50):
        _, out = augment(img, lab, rng, (224, 160))
        for box, ign in zip(out.boxes, out.ignore):
            full_area = 100 * 100  # both boxes: 100 px tall; visible = 4 × area at 640 × 480
            frac = (box[2] - box[0]) * (box[3] - box[1]) / full_area
            if frac > 0.3:
                assert not ign


def test_bottom_cut_crops_cut_an_object_at_the_crop_bottom():
    """With bottom_cut, the crop's bottom edge passes through a positive object, as a level robot
    view cuts chairs at the image border; uniform crops do so far less often."""
    lab = FrameLabels(
        np.array([[100, 120, 160, 200], [10, 10, 30, 40]], np.float32),
        np.array([0, 1]),
        np.array([False, True]),
        np.zeros(2, np.float32),
        np.array([20000, 2400]),
        [],
    )
    rng = np.random.default_rng(3)
    for _ in range(200):
        x0, y0 = bottom_cut_origin(lab, rng, (320, 240), (224, 160))
        assert 0 <= x0 <= 96 and 0 <= y0 <= 80
        assert 120 < y0 + 160 <= 120 + 0.9 * 80 + 1e-3  # through the positive, never the ignored box
        assert x0 <= 130 <= x0 + 224  # the object's centre column is inside the crop
    empty = FrameLabels(lab.boxes, lab.classes, np.array([True, True]), lab.occluded, lab.visible, [])
    assert bottom_cut_origin(empty, rng, (320, 240), (224, 160)) is None

    img = np.zeros((240, 320, 3), np.uint8)

    def cut_at_bottom(p: float) -> float:
        r = np.random.default_rng(0)
        outs = [augment(img, lab, r, (224, 160), bottom_cut=p)[1] for _ in range(300)]
        return float(
            np.mean(
                [
                    any(b[3] >= 159.5 and b[1] > 0.5 and not ig for b, ig in zip(o.boxes, o.ignore))
                    for o in outs
                ]
            )
        )

    assert cut_at_bottom(1.0) > 0.9 and cut_at_bottom(0.0) < 0.7


def test_colour_lut_matches_the_float_jitter():
    img = np.random.default_rng(3).integers(0, 256, (40, 50, 3), dtype=np.uint8)
    assert np.array_equal(
        colour_lut(100.0, 1.0, np.ones(3), None)[0], np.repeat(np.arange(256)[:, None], 3, 1)
    )
    mean, contrast, gain, gamma = float(img.mean()), 1.2, np.array([0.8, 1.0, 1.3]), 0.8
    ref = np.clip(((img.astype(np.float64) - mean) * contrast + mean) * gain, 0, 255)
    ref = 255.0 * (ref / 255.0) ** gamma
    out = cv2.LUT(img, colour_lut(mean, contrast, gain, gamma))
    assert np.abs(out.astype(np.float64) - ref).max() <= 0.51
    # a brighter gain saturates at 255 instead of wrapping round
    assert colour_lut(128.0, 1.0, np.full(3, 2.0), None)[0, 255].tolist() == [255, 255, 255]


def test_augment_noise_comes_from_the_bank_and_is_reproducible():
    img = np.full((240, 320, 3), 128, np.uint8)
    lab = FrameLabels(
        np.zeros((0, 4), np.float32),
        np.zeros(0, np.int64),
        np.zeros(0, bool),
        np.zeros(0, np.float32),
        np.zeros(0, np.int64),
        [],
    )
    bank = noise_bank(np.random.default_rng(0))
    assert bank.dtype == np.float32 and abs(float(bank.std()) - 1.0) < 0.01
    a, _ = augment(img, lab, np.random.default_rng(5), (224, 160), bank)
    b, _ = augment(img, lab, np.random.default_rng(5), (224, 160), bank)
    assert a.shape == (160, 224, 3) and a.dtype == np.uint8 and np.array_equal(a, b)
    stds = [float(augment(img, lab, np.random.default_rng(k), (224, 160), bank)[0].std()) for k in range(12)]
    assert max(stds) > 1.0  # some images carry visible pixel noise
    # a crop larger than the bank draws its own noise
    big, _ = augment(np.full((400, 500, 3), 128, np.uint8), lab, np.random.default_rng(1), (400, 300), bank)
    assert big.shape == (300, 400, 3)


def _one_chair_each(n: int) -> list[FrameLabels]:
    """Labels of ``n`` frames with one unoccluded chair each (for short training runs)."""
    return [
        FrameLabels(
            np.array([[10, 10, 60, 90]], np.float32),
            np.array([0]),
            np.array([False]),
            np.zeros(1, np.float32),
            np.array([4000]),
            [],
        )
    ] * n


def test_train_model_rejects_an_unknown_precision():
    img = np.zeros((2, 240, 320, 3), np.uint8)
    lab = _one_chair_each(2)
    with pytest.raises(ValueError, match="precision"):
        train_model(img, lab, steps=1, minutes=1, precision="fp16", log=lambda *_: None)
    for precision in ("fp32", "bf16"):
        m, info = train_model(img, lab, steps=2, minutes=1, precision=precision, log=lambda *_: None)
        assert info["precision"] == precision and info["steps"] == 2
        assert all(p.dtype == torch.float32 and p.is_contiguous() for p in m.parameters())


def test_flip_averaging_is_mirror_symmetric():
    """Mirroring the input mirrors the flip-averaged heatmaps and boxes exactly (left and right swap)."""
    torch.manual_seed(0)
    m = CenterNetSmall().eval()
    x = torch.randn(2, 3, 96, 128)
    with torch.inference_mode():
        hm, reg = flip_averaged(m, x)
        hm_m, reg_m = flip_averaged(m, x.flip(-1))
        plain_hm, _ = m(x)
    assert torch.allclose(hm_m, hm.flip(-1), atol=1e-4)
    boxes, boxes_m = cell_boxes(reg), cell_boxes(reg_m)
    width = 128.0
    mirrored = torch.stack([width - boxes[:, 2], boxes[:, 1], width - boxes[:, 0], boxes[:, 3]], 1).flip(-1)
    assert torch.allclose(boxes_m, mirrored, atol=1e-3)
    assert not torch.allclose(hm, plain_hm, atol=1e-3)  # it is not the plain output


def test_ema_of_the_weights():
    img = np.random.default_rng(0).integers(0, 256, (4, 240, 320, 3), dtype=np.uint8)
    lab = _one_chair_each(4)
    kw = {"steps": 4, "minutes": 1, "batch_size": 2, "precision": "fp32", "log": lambda *_: None}
    last, _ = train_model(img, lab, **kw)
    same, info = train_model(img, lab, ema_decay=0.0, **kw)  # an average that forgets at once
    slow, _ = train_model(img, lab, ema_decay=0.9, **kw)
    assert info["ema_decay"] == 0.0
    for a, b in zip(last.state_dict().values(), same.state_dict().values()):
        assert torch.allclose(a.float(), b.float(), atol=1e-6)
    assert any(
        not torch.allclose(a.float(), c.float(), atol=1e-4)
        for a, c in zip(last.state_dict().values(), slow.state_dict().values())
    )


def test_non_maximum_suppression_per_class():
    dets = [
        (0, 0.5, (0, 0, 10, 10)),
        (0, 0.9, (1, 0, 11, 10)),
        (1, 0.8, (0, 0, 10, 10)),
        (0, 0.7, (30, 30, 40, 40)),
    ]
    kept = non_maximum_suppression(dets, 0.5)
    # the weaker duplicate chair goes; the person on the same box and the far chair stay
    assert sorted(kept) == sorted(
        [(0, 0.9, (1, 0, 11, 10)), (1, 0.8, (0, 0, 10, 10)), (0, 0.7, (30, 30, 40, 40))]
    )
    assert len(non_maximum_suppression(dets, 0.95)) == 4


def test_fold_batchnorm_is_exact():
    m = CenterNetSmall().eval()
    g = torch.Generator().manual_seed(0)
    for mod in m.modules():
        if isinstance(mod, torch.nn.BatchNorm2d):
            mod.running_mean.normal_(generator=g)
            mod.running_var.uniform_(0.5, 2.0, generator=g)
            mod.weight.data.normal_(generator=g)
    x = torch.randn(1, 3, 240, 320, generator=g)
    with torch.no_grad():
        a = m(x)
        b = fold_batchnorm(copy.deepcopy(m))(x)
    for p, q in zip(a, b):
        assert torch.allclose(p, q, atol=1e-3, rtol=1e-4)


def test_average_precision_toy():
    gt = {
        "boxes": np.array([[0, 0, 10, 10], [20, 20, 40, 40], [50, 50, 60, 60.0]]),
        "classes": np.array([0, 0, 0]),
        "ignore": np.array([False, False, True]),
        "occluded": np.array([0.0, 0.0, 0.0]),
    }
    perfect = [{"dets": [(0, 0.9, (0, 0, 10, 10)), (0, 0.8, (20, 20, 40, 40))], "gt": gt}]
    assert average_precision(perfect, 0, (-1, 0.6))[0] == pytest.approx(1.0)
    # a detection of the ignored object is not a false positive
    ign = [
        {
            "dets": [(0, 0.95, (50, 50, 60, 60)), (0, 0.9, (0, 0, 10, 10)), (0, 0.8, (20, 20, 40, 40))],
            "gt": gt,
        }
    ]
    assert average_precision(ign, 0, (-1, 0.6))[0] == pytest.approx(1.0)
    # a high-scoring false positive halves the precision at the first recall step
    fp = [
        {
            "dets": [(0, 0.95, (100, 100, 120, 120)), (0, 0.9, (0, 0, 10, 10)), (0, 0.8, (20, 20, 40, 40))],
            "gt": gt,
        }
    ]
    ap, n = average_precision(fp, 0, (-1, 0.6))
    assert n == 2 and ap == pytest.approx(2 / 3)
    assert iou_matrix(np.array([[0, 0, 10, 10.0]]), np.array([[5, 0, 15, 10.0]]))[0, 0] == pytest.approx(
        1 / 3
    )


def test_weights_errors(tmp_path):
    with pytest.raises(DetectorError, match="not found"):
        load_default_detector(tmp_path / "missing.pt")
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a torch file")
    with pytest.raises(DetectorError, match="bad.pt"):
        load_default_detector(bad)
    good = tmp_path / "good.pt"
    save_weights(CenterNetSmall(), good)
    det = load_default_detector(good)
    assert isinstance(det, Detector) and det.classes == ("chair", "person")
    assert good.stat().st_size < 4e6  # float16: a few MB
    out = det.detect(np.zeros((480, 640, 3), np.uint8))
    assert isinstance(out, list) and all(isinstance(d, Detection) for d in out)


def test_shipped_detector_finds_objects_in_an_unseen_world():
    """Seed 777 is never used for training (>= 1000) nor evaluation (500-504)."""
    det = load_default_detector(DEFAULT_WEIGHTS)
    frames = list(patrol_eval_frames(TEST_SEED, 0, n_sweeps=1, frame_step=3))
    found = total = 0
    for ef in frames:
        lab = ef.labels
        big = (~lab.ignore) & (lab.occluded <= 0.15) & (lab.visible >= 3000)
        if not big.any():
            continue
        dets = det.detect(ef.color)
        for box, cls in zip(lab.boxes[big], lab.classes[big]):
            kind = det.classes[cls]
            cand = np.array([d.box for d in dets if d.kind == kind and d.score >= 0.3]).reshape(-1, 4)
            total += 1
            found += int(len(cand) > 0 and iou_matrix(box[None].astype(float), cand).max() >= 0.5)
    assert total >= 3, "the test sweep must show a few large unoccluded objects"
    # large (>= 3000 px), unoccluded objects: the shipped model finds 9 of 9 in this sweep; its AP50
    # over all unoccluded objects of held-out worlds is lower (docs/detector.md)
    assert found / total >= 0.75, f"found {found} of {total} large unoccluded objects"


def test_train_detector_smoke(tmp_path):
    m = train_detector(
        out_dir=tmp_path / "det",
        steps=3,
        workers=1,
        n_frames=4,
        cache_dir=tmp_path / "cache",
        batch_size=3,
        log=lambda *_: None,
    )
    assert (tmp_path / "det" / "weights.pt").is_file() and (tmp_path / "det" / "metrics.json").is_file()
    assert m["training"]["steps"] == 3 and m["training"]["n_frames"] == 4
    assert m["training"]["batch_size"] == 3 and m["training"]["lr"] == pytest.approx(3e-3 * 0.5)
    assert set(m["evaluation"]["ap50"]) == {"chair", "person"}
    det = load_default_detector(tmp_path / "det" / "weights.pt")
    assert isinstance(det, CenterNetDetector)


def test_recalibration_reproduces_the_training_calibration(tmp_path):
    import json

    out = tmp_path / "det"
    m = train_detector(
        out_dir=out, steps=3, workers=1, n_frames=4, cache_dir=tmp_path / "cache", log=lambda *_: None
    )
    broken = {**m, "evaluation": {}}
    (out / "metrics.json").write_text(json.dumps(broken))
    again = recalibrate_detector(
        out, workers=1, cache_dir=tmp_path / "cache", smoke=True, log=lambda *_: None
    )
    assert again["training"]["score_calibration"]["power"] == m["training"]["score_calibration"]["power"]
    assert again["evaluation"]["ap50"] == m["evaluation"]["ap50"]
    assert json.loads((out / "metrics.json").read_text())["evaluation"]["frames"] == m["evaluation"]["frames"]
    assert (
        load_default_detector(out / "weights.pt").score_power == m["training"]["score_calibration"]["power"]
    )
