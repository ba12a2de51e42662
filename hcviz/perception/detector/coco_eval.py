"""A detector on labelled real photos (standard COCO labels), scored with the standard COCO tools.

``hcviz evaluate-detector --images DIR --labels COCO.json`` runs the detector on every image of
the labels file and reports, per hcviz class (``person``, ``chair``):

* ``ap50``: COCO AP at IoU 0.5 (pycocotools ``COCOeval``, 101-point interpolation, all areas,
  at most 100 detections per image; crowd boxes ignored, as COCO does);
* ``precision``, ``recall``, ``tp``, ``fp`` at the operating threshold (``perception.
  detector_score_threshold``, 0.4): from the same COCOeval matching (greedy in score order, so the
  detections above the threshold are matched exactly as they would be alone); a detection matching
  a crowd box counts neither way;
* ``n_gt`` (non-crowd boxes), ``detections`` (all scored, any score ≥ the detector's floor).

The labels' categories are matched to hcviz classes by name (``person``, ``chair``).
"""

from __future__ import annotations

import contextlib
import io
import json
import time
from pathlib import Path
from typing import Any, NotRequired, TypedDict, cast

import numpy as np

from hcviz.errors import HcvizError
from hcviz.perception.detector.base import Detector

CLASSES = ("person", "chair")
EVAL_SCORE_FLOOR = 0.01
"""The detector's own threshold while evaluating (the AP curve needs the low-scored detections)."""
MAX_LABELS_BYTES = 1 << 30


class EvaluationError(HcvizError):
    """The images or labels of a detector evaluation cannot be used."""


def _coco():
    try:
        from pycocotools.coco import COCO
        from pycocotools.cocoeval import COCOeval
    except ImportError:
        raise EvaluationError(
            "evaluate-detector needs pycocotools: pip install 'hcviz[onnx]' (or pip install pycocotools)"
        ) from None
    return COCO, COCOeval


class CocoImage(TypedDict):
    """One image of a COCO labels file (what hcviz reads of it)."""

    id: int
    file_name: str


class CocoAnnotation(TypedDict):
    """One box of a COCO labels file: ``bbox`` is ``[x, y, w, h]`` in pixels."""

    image_id: int
    category_id: int
    bbox: list[float]
    id: NotRequired[int]
    area: NotRequired[float]
    iscrowd: NotRequired[int]


class CocoCategory(TypedDict):
    """One category of a COCO labels file."""

    id: int
    name: str


class CocoLabels(TypedDict):
    """A COCO labels file as :func:`load_labels` checked it."""

    images: list[CocoImage]
    annotations: list[CocoAnnotation]
    categories: list[CocoCategory]


def load_labels(path: Path) -> CocoLabels:
    """The COCO labels file (``images``, ``annotations``, ``categories``); one-line errors."""
    path = Path(path)
    try:
        if path.stat().st_size > MAX_LABELS_BYTES:
            raise EvaluationError(f"{path}: labels file over {MAX_LABELS_BYTES} bytes")
        data = json.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise EvaluationError(f"{path}: cannot read the labels ({exc.strerror or exc})") from None
    except (UnicodeDecodeError, ValueError) as exc:
        raise EvaluationError(
            f"{path}: not COCO labels (not JSON: {str(exc).splitlines()[0][:100]})"
        ) from None
    if not isinstance(data, dict):
        raise EvaluationError(
            f"{path}: not COCO labels (expected an object with images, annotations, categories)"
        )
    for key in ("images", "annotations", "categories"):
        if not isinstance(data.get(key), list):
            raise EvaluationError(f"{path}: not COCO labels (no {key!r} list)")
    for i, im in enumerate(data["images"]):
        if (
            not isinstance(im, dict)
            or not isinstance(im.get("id"), int)
            or not isinstance(im.get("file_name"), str)
        ):
            raise EvaluationError(
                f"{path}: images[{i}]: expected an object with an integer id and a file_name"
            )
    ids = {im["id"] for im in data["images"]}
    for i, a in enumerate(data["annotations"]):
        ok = (
            isinstance(a, dict)
            and a.get("image_id") in ids
            and isinstance(a.get("category_id"), int)
            and isinstance(a.get("bbox"), list)
            and len(a["bbox"]) == 4
            and all(isinstance(v, (int, float)) and np.isfinite(v) for v in a["bbox"])
        )
        if not ok:
            raise EvaluationError(
                f"{path}: annotations[{i}]: expected image_id of a listed image, an integer "
                "category_id and a bbox [x, y, w, h]"
            )
    for i, c in enumerate(data["categories"]):
        if not isinstance(c, dict) or not isinstance(c.get("id"), int) or not isinstance(c.get("name"), str):
            raise EvaluationError(
                f"{path}: categories[{i}]: expected an object with an integer id and a name"
            )
    return cast(CocoLabels, data)  # every field read below was checked above


def read_rgb(path: Path) -> np.ndarray:
    import cv2

    im = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if im is None:
        raise EvaluationError(f"{path}: not an image that OpenCV can read")
    return np.ascontiguousarray(im[:, :, ::-1])


def evaluate_on_coco(
    detector: Detector,
    images: Path,
    labels: Path,
    *,
    threshold: float = 0.4,
    classes: tuple[str, ...] = CLASSES,
    log=None,
) -> dict[str, object]:
    """AP50 and precision / recall at ``threshold`` per class of ``detector`` on the labelled images."""
    images, labels = Path(images), Path(labels)
    if not images.is_dir():
        raise EvaluationError(f"{images}: --images is not a folder")
    data = load_labels(labels)
    if not data["images"]:
        raise EvaluationError(f"{labels}: the labels list no image")
    missing = [im["file_name"] for im in data["images"] if not (images / im["file_name"]).is_file()]
    if missing:
        raise EvaluationError(
            f"{images}: {len(missing)} of {len(data['images'])} labelled images not found "
            f"(first: {missing[0]})"
        )
    cat_of = {c["name"].lower(): c["id"] for c in data["categories"]}
    COCO, COCOeval = _coco()
    results: list[dict[str, Any]] = []
    t0 = time.perf_counter()
    for k, im in enumerate(data["images"]):
        rgb = read_rgb(images / im["file_name"])
        for d in detector.detect(rgb):
            cid = cat_of.get(d.kind)
            if cid is None or d.kind not in classes:
                continue
            x0, y0, x1, y1 = d.box
            results.append(
                {
                    "image_id": im["id"],
                    "category_id": cid,
                    "score": float(d.score),
                    "bbox": [float(x0), float(y0), float(x1 - x0), float(y1 - y0)],
                }
            )
        if log and (k + 1) % 10 == 0:
            log(f"{k + 1}/{len(data['images'])} images")
    seconds = time.perf_counter() - t0
    gt_annotations: list[CocoAnnotation] = [
        {
            **a,
            "id": a.get("id", i + 1),
            "area": a.get("area", float(a["bbox"][2] * a["bbox"][3])),
            "iscrowd": int(a.get("iscrowd", 0)),
        }
        for i, a in enumerate(data["annotations"])
    ]
    gt_data: CocoLabels = {**data, "annotations": gt_annotations}
    with contextlib.redirect_stdout(io.StringIO()):
        gt = COCO()
        gt.dataset = gt_data
        gt.createIndex()
    out: dict[str, Any] = {}
    for name in classes:
        cid = cat_of.get(name)
        dets = [r for r in results if r["category_id"] == cid] if cid is not None else []
        n_gt = sum(1 for a in gt_annotations if a["category_id"] == cid and not a.get("iscrowd", 0))
        row: dict[str, Any] = {
            "ap50": None,
            "precision": None,
            "recall": None,
            "tp": 0,
            "fp": 0,
            "n_gt": n_gt,
            "detections": len(dets),
            "threshold": float(threshold),
        }
        out[name] = row
        if cid is None:
            row["note"] = f"no category {name!r} in the labels"
            continue
        if not dets:
            row.update(ap50=0.0 if n_gt else None, precision=None, recall=0.0 if n_gt else None)
            continue
        with contextlib.redirect_stdout(io.StringIO()):
            dt = gt.loadRes(dets)
            ev = COCOeval(gt, dt, "bbox")
            ev.params.catIds = [cid]
            ev.params.imgIds = sorted(gt.getImgIds())
            ev.evaluate()
            ev.accumulate()
        t50 = int(np.argmin(np.abs(ev.params.iouThrs - 0.5)))
        prec = ev.eval["precision"][t50, :, 0, 0, -1]  # IoU 0.5, every recall, the class, all areas, 100 dets
        prec = prec[prec > -1]
        row["ap50"] = round(float(np.mean(prec)), 4) if prec.size else None
        a_all = ev.params.areaRng[0]
        tp = fp = 0
        for e in ev.evalImgs:
            if e is None or e["aRng"] != a_all:
                continue
            scores = np.asarray(e["dtScores"])
            if scores.size == 0:
                continue
            matched = np.asarray(e["dtMatches"])[t50] > 0
            ignored = np.asarray(e["dtIgnore"])[t50].astype(bool)
            above = scores >= threshold
            tp += int(np.sum(above & matched & ~ignored))
            fp += int(np.sum(above & ~matched & ~ignored))
        row.update(
            tp=tp,
            fp=fp,
            precision=round(tp / (tp + fp), 4) if tp + fp else None,
            recall=round(tp / n_gt, 4) if n_gt else None,
        )
    out["images"] = len(data["images"])
    out["ms_per_image"] = round(1000 * seconds / len(data["images"]), 1)
    return out


def evaluate_detector_on_images(
    spec: str,
    images: Path,
    labels: Path,
    *,
    threshold: float = 0.4,
    class_map: str | None = None,
    threads: int | None = None,
    log=None,
) -> dict[str, object]:
    """:func:`evaluate_on_coco` of the detector ``spec`` (``builtin`` or ``onnx:PATH``)."""
    from hcviz.perception.detector.plugins import load_detector

    load_labels(labels)  # a bad labels file is reported before the model is loaded
    detector = load_detector(spec, class_map=class_map, score_threshold=EVAL_SCORE_FLOOR, threads=threads)
    result = evaluate_on_coco(detector, images, labels, threshold=threshold, log=log)
    ident = getattr(detector, "identity", None)
    if ident is None:
        from hcviz.perception.detector.plugins import detector_identity_for

        ident = detector_identity_for(spec)
    return {**result, "detector": spec, "identity": ident}
