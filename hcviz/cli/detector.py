"""`hcviz train-detector` and `hcviz evaluate-detector`: the built-in detector trained, any
detector scored on labelled photos and RGB-D frames."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated, Any, Literal, cast

import tyro

from hcviz.assets import DETECTOR_DIR
from hcviz.cli.common import (
    check_ranges,
    load_params,
)
from hcviz.errors import HcvizError


def train_detector(
    out: Path = DETECTOR_DIR,
    minutes: float = 58.0,
    seed: int = 0,
    workers: int = 2,
    steps: int | None = None,
    batch_size: int | None = None,
    data_version: Literal[4, 5] = 4,
) -> None:
    """Train the built-in chair/person detector on simulated frames of random offices.

    Args:
        out: Folder for weights.pt and metrics.json.
        minutes: Training time budget.
        seed: Seed (deterministic for a seed).
        workers: Rendering processes.
        steps: Stop after this many optimiser steps (smoke tests).
        batch_size: Training crops per optimiser step (the learning rate scales with its square root);
            None: the default of the shipped weights (train.BATCH_SIZE).
        data_version: The training-data generator: 4 (the offices as the simulator renders them;
            the shipped weights' data) or 5 (with distractors, extra chair kinds, procedural
            textures and camera effects; docs/detector.md measures it).
    """
    from hcviz.io_util import dumps_json
    from hcviz.outputs import DETECTOR_FILES, check_folder
    from hcviz.training.train import train_detector as run

    check_ranges(minutes=minutes, seed=seed, workers=workers, steps=steps, batch_size=batch_size)
    check_folder(out, DETECTOR_FILES)
    extra: dict[str, Any] = {} if batch_size is None else {"batch_size": batch_size}
    metrics = run(
        out_dir=out,
        minutes=minutes,
        seed=seed,
        workers=workers,
        steps=steps,
        data_version=data_version,
        **extra,
    )
    print(dumps_json(metrics, indent=2, default=str))


def evaluate_detector(
    images: Path | None = None,
    labels: Path | None = None,
    rgbd: Path | None = None,
    detector: str | None = None,
    params: Path | None = None,
    threshold: float | None = None,
    json_: Annotated[bool, tyro.conf.arg(name="json")] = False,
    threads: int | None = None,
) -> None:
    """Score a detector on labelled photos (standard COCO labels): AP50, and precision and recall at
    the operating threshold, per class (person, chair), with the standard COCO tools (pycocotools;
    crowd boxes ignored). Needs hcviz[onnx] (pycocotools).
    With --rgbd: on real RGB-D frames, the phantom people per frame without people before and
    after the 3D verification, and the chairs kept (hcviz.perception.rgbd_eval).

    Args:
        images: Folder of the images (the labels' file_name are relative to it).
        labels: COCO labels (JSON: images, annotations with bbox [x, y, w, h] and iscrowd, categories
            named person and chair).
        rgbd: A frames file (JSON: frames with color, depth, depth_format, intrinsics, people, chairs;
            see hcviz.perception.rgbd_eval) of RGB-D frames to verify the detections on in 3D.
        detector: `auto` (default: the built-in model for hcviz's simulator recordings, the best pulled COCO model for real data), `builtin`, a pulled model's NAME or `onnx:PATH`.
        params: A parameter file (its perception.detector, detector_classes and detector_score_threshold).
        threshold: Operating threshold for precision and recall (default: perception.detector_score_threshold, 0.4).
        json_: Print one JSON object {"person": {"ap50", "precision", "recall", ...}, "chair": {...}, ...}.
        threads: CPU threads of the detector (default: the runtime's).
    """
    from hcviz.io_util import dumps_json
    from hcviz.perception.detector.coco_eval import evaluate_detector_on_images
    from hcviz.workflows.process import choose_detector_for

    # photos and real RGB-D frames are real data: auto takes the best pulled COCO model
    pv, choice = choose_detector_for(load_params(params, detector), images or rgbd, simulated=False)
    p = pv.perception
    check_ranges(threshold=threshold, threads=threads)
    thr = p.detector_score_threshold if threshold is None else threshold
    if (images is None) != (labels is None) or (images is None and rgbd is None):
        raise HcvizError(
            "evaluate-detector: give --images and --labels (COCO photos), or --rgbd FRAMES.json, or all three"
        )
    rgbd_result = None
    if rgbd is not None:
        from dataclasses import replace

        from hcviz.perception.rgbd_eval import evaluate_rgbd_frames

        rgbd_result = evaluate_rgbd_frames(
            rgbd,
            choice.spec,
            perception=replace(p, detector_score_threshold=thr),
            verification=pv.verification,
        )
    if images is None or labels is None:
        _say_detector(choice)
        _print_rgbd(rgbd_result, json_)
        return
    result = evaluate_detector_on_images(
        choice.spec, images, labels, threshold=thr, class_map=p.detector_classes, threads=threads
    )
    result["detector_choice"] = choice.to_dict()
    _say_detector(choice)  # after the work: a bad input stays the one line on stderr
    if rgbd_result is not None:
        result["rgbd"] = rgbd_result
    if json_:
        print(dumps_json(result, indent=2))
        return
    print(
        f"{result['detector']} ({result['identity']}) on {result['images']} images, "
        f"{result['ms_per_image']} ms per image; precision and recall at score >= {thr}:"
    )
    for cls in ("person", "chair"):
        r = cast("dict[str, Any]", result[cls])
        show = {k: ("-" if r[k] is None else f"{r[k]:.3f}") for k in ("ap50", "precision", "recall")}
        print(
            f"  {cls:7s} AP50 {show['ap50']}  precision {show['precision']}  recall {show['recall']}  "
            f"({r['tp']} TP, {r['fp']} FP, {r['n_gt']} labelled)"
        )
    _print_rgbd(rgbd_result)


def _say_detector(choice: Any) -> None:
    """The detector a command ran (and the notice of the built-in model on real data), on stderr."""
    print(f"hcviz: {choice.line()}", file=sys.stderr)
    if choice.notice:
        print(f"hcviz: note: {choice.notice}", file=sys.stderr)


def _print_rgbd(result: dict[str, Any] | None, json_: bool = False) -> None:
    """The RGB-D part of ``evaluate-detector`` (JSON, or a few lines)."""
    from hcviz.io_util import dumps_json

    if result is None:
        return
    if json_:
        print(dumps_json({"rgbd": result}, indent=2))
        return
    for name, f in result["frames"].items():
        pr, ch = f["person"], f["chair"]
        print(
            f"  {name}: person boxes {pr['boxes']}, lifted {pr['lifted']}, kept {pr['accepted']}"
            f" (true {f['people_true'] if f['people_true'] is not None else '?'}); chair boxes {ch['boxes']},"
            f" lifted {ch['lifted']}, kept {ch['accepted']} (true {f['chairs_true'] if f['chairs_true'] is not None else '?'})"
        )
    p = result["phantom_people_per_empty_frame"]
    if p is not None:
        print(
            f"  phantom people per frame without people ({result['empty_frames']} frames): "
            f"{p['without_verification']:.2f} without 3D verification, {p['with_verification']:.2f} with it"
        )
