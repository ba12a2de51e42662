"""Evaluation of a detector on the robot's own patrol viewpoints in held-out random worlds.

AP50 per class (VOC all-point interpolation) on three subsets of the ground-truth objects
(visible ≥ ``MIN_VISIBLE`` pixels at 640 × 480):

* ``unoccluded``: occluded fraction ≤ 0.15 (other objects and truncation by the image border do
  not count as occlusion: the renderer's occlusion is measured inside the frame);
* ``partly_occluded``: 0.15 < occluded ≤ 0.6;
* ``all``: both;
* ``unoccluded_inside``: unoccluded objects whose box does not touch the image border (an
  extra, easier split for comparison: KITTI-style difficulty counts truncation, ours does not).

Ground truth outside the subset being scored (and every object too small or too occluded) is
*ignored*: a detection matching it is neither a true nor a false positive.
Also the per-sweep recall of visible chairs: a chair visible (≥ MIN_VISIBLE pixels, occluded ≤ 0.6)
in some frame of a sweep counts as found when a lifted chair detection of that sweep
(score ≥ ``detector_score_threshold``) lies within 0.5 m (xy) of its true position.
"""

from __future__ import annotations

import multiprocessing
import os
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from hcviz.params import PerceptionParams
from hcviz.perception.detector.base import iou_matrix
from hcviz.training.data import CLASSES, EVAL_SEEDS, MAX_OCCLUDED, MIN_VISIBLE, patrol_eval_frames

UNOCCLUDED_MAX = 0.15
SUBSETS: dict[str, tuple[float, ...]] = {
    "unoccluded": (-1.0, UNOCCLUDED_MAX),
    "partly_occluded": (UNOCCLUDED_MAX, MAX_OCCLUDED),
    "all": (-1.0, MAX_OCCLUDED),
    "unoccluded_inside": (-1.0, UNOCCLUDED_MAX, True),
}
BORDER_PX = 1.0
"""A box within this many pixels of the image border is cut by it (``unoccluded_inside`` excludes it)."""
RECALL_DISTANCE = 0.5

_DET_CACHE: dict[str, object] = {}


def average_precision(
    frames: list[dict[str, Any]], cls: int, subset: tuple[float, ...], iou_thr: float = 0.5
) -> tuple[float, int]:
    """VOC all-point AP of class ``cls`` over frames {dets: [(cls, score, box)], gt: {...}}; (AP, n_gt).

    ``subset``: (occluded above, occluded at most[, inside the frame only]); the last needs
    ``gt["inside"]`` (boxes not touching the image border).
    """
    scored: list[tuple[float, int, int]] = []  # (score, frame, det index)
    n_gt = 0
    care_of = []
    for fi, fr in enumerate(frames):
        gt = fr["gt"]
        is_c = gt["classes"] == cls
        care = is_c & ~gt["ignore"] & (gt["occluded"] > subset[0]) & (gt["occluded"] <= subset[1])
        if len(subset) > 2 and subset[2]:
            care &= gt["inside"]
        care_of.append(care)
        n_gt += int(care.sum())
        for di, (c, s, _) in enumerate(fr["dets"]):
            if c == cls:
                scored.append((s, fi, di))
    if n_gt == 0:
        return float("nan"), 0
    scored.sort(key=lambda t: -t[0])
    used = [np.zeros(len(fr["gt"]["classes"]), bool) for fr in frames]
    tp, fp = [], []
    for _, fi, di in scored:
        gt = frames[fi]["gt"]
        box = np.asarray(frames[fi]["dets"][di][2], np.float64)[None]
        same = gt["classes"] == cls
        ious = iou_matrix(box, gt["boxes"])[0] if len(gt["boxes"]) else np.zeros(0)
        care = care_of[fi]
        cand = np.flatnonzero(care & ~used[fi] & (ious >= iou_thr))
        if len(cand):
            j = cand[np.argmax(ious[cand])]
            used[fi][j] = True
            tp.append(1)
            fp.append(0)
        elif np.any(same & ~care & (ious >= iou_thr)):
            continue  # matches an ignored object
        else:
            tp.append(0)
            fp.append(1)
    if not tp:
        return 0.0, n_gt
    tpc, fpc = np.cumsum(tp), np.cumsum(fp)
    rec = tpc / n_gt
    prec = tpc / np.maximum(tpc + fpc, 1e-9)
    mrec = np.concatenate([[0.0], rec, [1.0]])
    mpre = np.concatenate([[0.0], prec, [0.0]])
    for i in range(len(mpre) - 2, -1, -1):
        mpre[i] = max(mpre[i], mpre[i + 1])
    idx = np.flatnonzero(mrec[1:] != mrec[:-1])
    return float(np.sum((mrec[idx + 1] - mrec[idx]) * mpre[idx + 1])), n_gt


def _get_detector(weights: str):
    if weights not in _DET_CACHE:
        from hcviz.perception.detector.infer import load_default_detector

        _DET_CACHE[weights] = load_default_detector(Path(weights), score_threshold=0.02)
    return _DET_CACHE[weights]


def evaluate_sweep(
    detector, world_seed: int, rank: int, n_sweeps: int, frame_step: int, params: PerceptionParams
) -> dict[str, Any]:
    """Detections, ground truth and chair recall of one evaluation sweep."""
    from hcviz.perception.lifting import lift_box

    frames, visible, truth = [], set(), {}
    lifted: list[np.ndarray] = []
    chair_cls = CLASSES.index("chair")
    for ef in patrol_eval_frames(world_seed, rank, n_sweeps, frame_step):
        dets = (
            detector.detect_batch([ef.color])[0]
            if hasattr(detector, "detect_batch")
            else detector.detect(ef.color)
        )
        lab = ef.labels
        h, w = ef.color.shape[:2]
        b = lab.boxes
        inside = (
            (b[:, 0] > BORDER_PX)
            & (b[:, 1] > BORDER_PX)
            & (b[:, 2] < w - BORDER_PX)
            & (b[:, 3] < h - BORDER_PX)
        )
        frames.append(
            {
                "dets": [
                    (detector.classes.index(d.kind), d.score, d.box)
                    for d in dets
                    if d.kind in detector.classes
                ],
                "gt": {
                    "boxes": lab.boxes.astype(np.float64),
                    "classes": lab.classes,
                    "ignore": lab.ignore,
                    "occluded": lab.occluded,
                    "inside": inside,
                },
            }
        )
        for cid, k, ign in zip(lab.ids, lab.classes, lab.ignore):
            if k == chair_cls and not ign and cid in ef.chair_positions:
                visible.add(cid)
                truth[cid] = ef.chair_positions[cid]
        intr = _intr()
        for d in dets:
            if d.kind == "chair" and d.score >= params.detector_score_threshold:
                obj = lift_box(d.box, ef.depth, intr, ef.T_map_camera, "chair", params)
                if obj is not None:
                    lifted.append(obj.centroid[:2])
    lp = np.asarray(lifted).reshape(-1, 2)
    found = 0
    for cid in visible:
        if len(lp) and np.min(np.linalg.norm(lp - np.asarray(truth[cid]), axis=1)) <= RECALL_DISTANCE:
            found += 1
    return {"frames": frames, "visible_chairs": len(visible), "found_chairs": found, "lifted_chairs": len(lp)}


def _intr():
    from hcviz.geometry import CameraIntrinsics

    return CameraIntrinsics.xtion()


def _task(args) -> dict[str, Any]:
    weights, seed, rank, n_sweeps, frame_step, params = args
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    import torch

    torch.set_num_threads(1)
    return evaluate_sweep(_get_detector(weights), seed, rank, n_sweeps, frame_step, params)


def evaluate_detector(
    detector_or_weights,
    seeds: tuple[int, ...] = EVAL_SEEDS,
    n_sweeps: int = 3,
    frame_step: int = 1,
    workers: int = 2,
    params: PerceptionParams | None = None,
    log=None,
) -> dict[str, Any]:
    """AP50 per class and subset, and per-sweep chair recall, on held-out patrol frames.

    ``detector_or_weights``: a weights path (evaluated in ``workers`` processes) or a Detector
    object (evaluated in this process).
    """
    params = params or PerceptionParams()
    tasks = [(s, r) for s in seeds for r in range(n_sweeps)]
    results: list[dict[str, Any]] = []
    if isinstance(detector_or_weights, (str, Path)):
        args = [(str(detector_or_weights), s, r, n_sweeps, frame_step, params) for s, r in tasks]
        if workers > 1:
            with ProcessPoolExecutor(
                max_workers=workers, mp_context=multiprocessing.get_context("spawn")
            ) as pool:
                results = list(pool.map(_task, args))
        else:
            results = [_task(a) for a in args]
    else:
        results = [evaluate_sweep(detector_or_weights, s, r, n_sweeps, frame_step, params) for s, r in tasks]
    frames = [f for r in results for f in r["frames"]]
    out: dict[str, Any] = {
        "world_seeds": list(seeds),
        "sweeps": sum(1 for r in results if r["frames"]),
        "frames": len(frames),
        "min_visible_pixels": MIN_VISIBLE,
        "unoccluded_max": UNOCCLUDED_MAX,
        "max_occluded": MAX_OCCLUDED,
        "ap50": {},
        "n_gt": {},
    }
    for ci, c in enumerate(CLASSES):
        out["ap50"][c], out["n_gt"][c] = {}, {}
        for name, sub in SUBSETS.items():
            ap, n = average_precision(frames, ci, sub)
            out["ap50"][c][name] = None if np.isnan(ap) else round(ap, 4)
            out["n_gt"][c][name] = n
    vis = sum(r["visible_chairs"] for r in results)
    found = sum(r["found_chairs"] for r in results)
    per = [r["found_chairs"] / r["visible_chairs"] for r in results if r["visible_chairs"]]
    out["chair_recall_0.5m"] = {
        "visible": vis,
        "found": found,
        "recall": round(found / vis, 4) if vis else None,
        "mean_per_sweep": round(float(np.mean(per)), 4) if per else None,
        "lifted_detections": sum(r["lifted_chairs"] for r in results),
    }
    if log:
        log(f"AP50 {out['ap50']}  chair recall {out['chair_recall_0.5m']}")
    return out
