"""Training the built-in detector on simulated frames (CPU, two threads).

``train_detector`` renders its own training frames (``hcviz.training.data``: random
worlds with seeds >= 1000 only, domain randomised), caches them, trains the CenterNet-style model,
evaluates it on held-out patrol frames (``evaluate.evaluate_detector``) and writes
``weights.pt`` + ``metrics.json``. Deterministic for (seed, steps, n_frames): with ``steps=None``
the number of steps is fitted to the time budget after 20 calibration steps and recorded in the
metrics, so that ``steps=N`` reproduces a run exactly.
"""

from __future__ import annotations

import json
import math
import tempfile
import time
from pathlib import Path
from typing import Any, cast

import cv2
import numpy as np
import torch

from hcviz.assets import DETECTOR_DIR
from hcviz.io_util import atomic_write_text, dumps_json
from hcviz.params import DETECTOR_FLIP_TTA
from hcviz.perception.detector.model import (
    INPUT_H,
    INPUT_W,
    STRIDE,
    CenterNetSmall,
    cell_boxes,
    decode,
    flip_averaged,
    n_parameters,
)
from hcviz.training.data import (
    CALIBRATION_OFFSET,
    CLASSES,
    DATASET_VERSION,
    MIN_VISIBLE,
    FrameLabels,
    build_training_set,
)

OUT_H, OUT_W = INPUT_H // STRIDE, INPUT_W // STRIDE
ALPHA = 0.54
"""Gaussian radius factor of the heatmap targets (TTFNet)."""


# ------------------------------------------------------------------------------------- targets


REG_RADIUS = 0.5
"""Cells within this fraction of a box's half size around its centre regress the box (TTFNet β)."""
BOX_LOSS_WEIGHT = 5.0


def encode_targets(
    labels: list[FrameLabels], n_classes: int = len(CLASSES), size: tuple[int, int] = (INPUT_W, INPUT_H)
):
    """Targets of a batch (boxes in input pixels): heatmap, heatmap weight, box per cell, box-loss weight.

    Heatmap: an elliptical Gaussian per positive object at its centre cell (TTFNet radius ALPHA),
    weight 0 inside *ignored* boxes. Boxes: the cells of the central ``REG_RADIUS`` part of each
    box regress that box, weighted by the Gaussian so that each object's weights sum to 1 (smaller
    boxes win where two overlap).
    """
    out_w, out_h = size[0] // STRIDE, size[1] // STRIDE
    b = len(labels)
    hm = np.zeros((b, n_classes, out_h, out_w), np.float32)
    wt = np.ones((b, n_classes, out_h, out_w), np.float32)
    box_t = np.zeros((b, 4, out_h, out_w), np.float32)
    box_w = np.zeros((b, out_h, out_w), np.float32)
    ys = np.arange(out_h, dtype=np.float32)[:, None]
    xs = np.arange(out_w, dtype=np.float32)[None, :]
    for i, lab in enumerate(labels):
        for box, c in zip(lab.boxes[lab.ignore], lab.classes[lab.ignore]):
            x0, y0 = int(np.floor(box[0] / STRIDE)), int(np.floor(box[1] / STRIDE))
            x1, y1 = int(np.ceil(box[2] / STRIDE)), int(np.ceil(box[3] / STRIDE))
            wt[i, c, max(0, y0) : max(0, y1), max(0, x0) : max(0, x1)] = 0.0
        keep = np.flatnonzero(~lab.ignore)
        areas = (lab.boxes[keep, 2] - lab.boxes[keep, 0]) * (lab.boxes[keep, 3] - lab.boxes[keep, 1])
        for j in keep[np.argsort(-areas, kind="stable")]:  # large first: smaller boxes overwrite
            box, c = lab.boxes[j], int(lab.classes[j])
            u0, v0, u1, v1 = (float(v) / STRIDE for v in box)
            w, h = max(u1 - u0, 0.5), max(v1 - v0, 0.5)
            cx = min(max((u0 + u1) / 2, 0.0), out_w - 1e-3)
            cy = min(max((v0 + v1) / 2, 0.0), out_h - 1e-3)
            ix, iy = int(cx), int(cy)
            sx, sy = max(ALPHA * w / 6, 0.6), max(ALPHA * h / 6, 0.6)
            g = np.exp(-((xs - ix) ** 2) / (2 * sx * sx) - ((ys - iy) ** 2) / (2 * sy * sy))
            np.maximum(hm[i, c], g, out=hm[i, c])
            wt[i, c][g > 0.05] = 1.0
            hm[i, c, iy, ix] = 1.0
            area = (np.abs(xs + 0.5 - cx) <= max(REG_RADIUS * w / 2, 0.5)) & (
                np.abs(ys + 0.5 - cy) <= max(REG_RADIUS * h / 2, 0.5)
            )
            area[iy, ix] = True
            gw = np.where(area, g, 0.0)
            box_t[i, :, area] = box
            box_w[i][area] = (gw / gw.sum())[area]
    return torch.from_numpy(hm), torch.from_numpy(wt), torch.from_numpy(box_t), torch.from_numpy(box_w)


def giou(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Generalised IoU of matching boxes (N, 4) u0 v0 u1 v1."""
    iw = (torch.minimum(a[:, 2], b[:, 2]) - torch.maximum(a[:, 0], b[:, 0])).clamp(min=0)
    ih = (torch.minimum(a[:, 3], b[:, 3]) - torch.maximum(a[:, 1], b[:, 1])).clamp(min=0)
    inter = iw * ih
    union = (a[:, 2] - a[:, 0]) * (a[:, 3] - a[:, 1]) + (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1]) - inter
    hull = (torch.maximum(a[:, 2], b[:, 2]) - torch.minimum(a[:, 0], b[:, 0])) * (
        torch.maximum(a[:, 3], b[:, 3]) - torch.minimum(a[:, 1], b[:, 1])
    )
    iou = inter / union.clamp(min=1e-6)
    return iou - (hull - union) / hull.clamp(min=1e-6)


def detection_loss(
    hm_logits: torch.Tensor, reg_out: torch.Tensor, targets
) -> tuple[torch.Tensor, dict[str, float]]:
    """CenterNet focal loss (with ignore weights) + BOX_LOSS_WEIGHT × GIoU loss over the box areas."""
    hm_t, wt, box_t, box_w = targets
    p = torch.sigmoid(hm_logits).clamp(1e-4, 1 - 1e-4)
    pos = hm_t.eq(1).float()
    neg = (1 - pos) * wt
    pos_loss = -(torch.log(p) * (1 - p) ** 2 * pos).sum()
    neg_loss = -(torch.log(1 - p) * p**2 * (1 - hm_t) ** 4 * neg).sum()
    n_pos = pos.sum().clamp(min=1.0)
    focal = (pos_loss + neg_loss) / n_pos
    m = box_w > 0
    if m.any():
        pred = cell_boxes(reg_out).permute(0, 2, 3, 1)[m]
        tgt = box_t.permute(0, 2, 3, 1)[m]
        box = ((1 - giou(pred, tgt)) * box_w[m]).sum() / n_pos
    else:
        box = reg_out.sum() * 0.0
    loss = focal + BOX_LOSS_WEIGHT * box
    return loss, {"focal": float(focal.detach()), "giou": float(box.detach())}


# ------------------------------------------------------------------------------- augmentation


BOTTOM_CUT = 0.5
"""Share of training crops placed so that their bottom edge cuts an object (``train_detector``)."""
BATCH_SIZE = 24
"""Training crops per optimiser step of ``train_detector`` (1.06-1.28x the crops per second of 12 here)."""
TRAIN_SHARE = 0.92
"""Share of the budget left after rendering that trains; the rest calibrates and evaluates."""


NOISE_BANK_SHAPE = (2, 256, 336, 3)
"""Standard-normal pixel noise drawn once per training run; each image adds a random window of it."""


def noise_bank(rng: np.random.Generator) -> np.ndarray:
    """The run's pixel-noise bank (float32, unit variance), drawn from the training generator."""
    return rng.standard_normal(NOISE_BANK_SHAPE, dtype=np.float32)


def colour_lut(mean: float, contrast: float, gain: np.ndarray, gamma: float | None) -> np.ndarray:
    """(1, 256, 3) uint8 table: contrast about ``mean``, per-channel ``gain``, then an optional gamma."""
    v = np.arange(256, dtype=np.float32)[:, None]
    f = np.clip(((v - mean) * contrast + mean) * gain[None, :].astype(np.float32), 0, 255)
    if gamma is not None:
        f = 255.0 * (f / 255.0) ** gamma
    return np.clip(np.rint(f), 0, 255).astype(np.uint8)[None]


def bottom_cut_origin(
    lab: FrameLabels, rng: np.random.Generator, frame: tuple[int, int], window: tuple[float, float]
) -> tuple[float, float] | None:
    """Top-left corner of a ``window`` (w, h) crop of a ``frame`` (w, h) image whose bottom edge cuts
    a random positive object at 35–90 % of its height (its centre column inside the crop), as
    the robot's level views cut chairs and people at the image's bottom border; None when the frame
    has no positive object."""
    pos = np.flatnonzero(~lab.ignore)
    if len(pos) == 0:
        return None
    u0, v0, u1, v1 = (float(v) for v in lab.boxes[pos[int(rng.integers(len(pos)))]])
    (w0, h0), (cw, ch) = frame, window
    bottom = v0 + rng.uniform(0.35, 0.9) * (v1 - v0)
    centre = (u0 + u1) / 2
    x0 = rng.uniform(centre - cw * 0.9, centre - cw * 0.1)
    return float(np.clip(x0, 0, w0 - cw)), float(np.clip(bottom - ch, 0, h0 - ch))


def augment(
    img: np.ndarray,
    lab: FrameLabels,
    rng: np.random.Generator,
    crop: tuple[int, int] = (INPUT_W, INPUT_H),
    noise: np.ndarray | None = None,
    bottom_cut: float = 0.0,
) -> tuple[np.ndarray, FrameLabels]:
    """Random zoom, crop to ``crop`` (w, h), flip, colour jitter, noise and blur (boxes follow).

    ``bottom_cut``: the probability that the crop is placed so that its bottom edge cuts an object
    (:func:`bottom_cut_origin`) instead of uniformly. The colour jitter (grey, contrast,
    per-channel gain, gamma) is one lookup table per channel and the pixel noise a window of
    ``noise`` (:func:`noise_bank`; drawn here when None), so an image costs well under a
    millisecond beyond the warp.
    """
    boxes = lab.boxes.copy()
    h0, w0 = img.shape[:2]
    w, h = crop
    s = rng.uniform(0.65, 1.0) if rng.random() < 0.5 else 1.0
    cw, ch = w * s, h * s
    origin = None
    if bottom_cut > 0 and rng.random() < bottom_cut:
        origin = bottom_cut_origin(lab, rng, (w0, h0), (cw, ch))
    x0, y0 = origin if origin is not None else (rng.uniform(0, w0 - cw), rng.uniform(0, h0 - ch))
    if s != 1.0 or (w, h) != (w0, h0):
        m = np.array([[1 / s, 0, -x0 / s], [0, 1 / s, -y0 / s]], np.float32)
        img = cv2.warpAffine(img, m, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
        boxes = (boxes - [x0, y0, x0, y0]) / s
    if len(boxes):
        old_area = np.maximum((boxes[:, 2] - boxes[:, 0]) * (boxes[:, 3] - boxes[:, 1]), 1e-6)
        boxes = np.clip(boxes, [0, 0, 0, 0], [w, h, w, h])
        area = (boxes[:, 2] - boxes[:, 0]) * (boxes[:, 3] - boxes[:, 1])
        keep = area > 4.0
        # what is left of an object after the crop stays a positive while its visible pixels (at this
        # zoom) still reach the evaluation's bar, as for objects cut by the camera's own image border
        left = lab.visible * (area / old_area) * (INPUT_W / 640.0) ** 2 / (s * s)
        ignore = lab.ignore | (left < MIN_VISIBLE * (INPUT_W / 640.0) ** 2)
        lab = FrameLabels(
            boxes[keep].astype(np.float32),
            lab.classes[keep],
            ignore[keep],
            lab.occluded[keep],
            lab.visible[keep],
            [],
        )
    else:
        lab = FrameLabels(boxes, lab.classes, lab.ignore, lab.occluded, lab.visible, [])
    if rng.random() < 0.5:
        img = img[:, ::-1]
        if len(lab.boxes):
            b = lab.boxes.copy()
            b[:, [0, 2]] = w - lab.boxes[:, [2, 0]]
            lab = FrameLabels(b, lab.classes, lab.ignore, lab.occluded, lab.visible, [])
    img = np.ascontiguousarray(img)
    if rng.random() < 0.1:
        img = cv2.cvtColor(cv2.cvtColor(img, cv2.COLOR_RGB2GRAY), cv2.COLOR_GRAY2RGB)
    gain = rng.uniform(0.6, 1.4) * rng.uniform(0.85, 1.15, size=3)
    contrast = rng.uniform(0.7, 1.3)
    gamma = rng.uniform(0.7, 1.4) if rng.random() < 0.5 else None
    img = cv2.LUT(img, colour_lut(float(img.mean()), contrast, gain, gamma))
    if rng.random() < 0.2:
        img = cv2.GaussianBlur(img, (0, 0), rng.uniform(0.5, 1.2))
    sigma = rng.uniform(0, 6)
    if noise is None or noise.shape[1] < h or noise.shape[2] < w:
        win = rng.standard_normal((h, w, 3), dtype=np.float32)
    else:
        k = int(rng.integers(0, noise.shape[0]))
        ny, nx = int(rng.integers(0, noise.shape[1] - h + 1)), int(rng.integers(0, noise.shape[2] - w + 1))
        win = noise[k, ny : ny + h, nx : nx + w]
    out = cv2.scaleAdd(win, sigma, img.astype(np.float32))
    return np.clip(out, 0, 255).astype(np.uint8), lab


def to_tensor(images: list[np.ndarray]) -> torch.Tensor:
    x = torch.from_numpy(np.ascontiguousarray(np.stack(images))).permute(0, 3, 1, 2).float()
    return x.mul_(1.0 / 127.5).sub_(1.0)


# ------------------------------------------------------------------------------------ training


def bf16_available() -> bool:
    """Whether this CPU runs bfloat16 convolutions natively (AVX512-BF16 / AMX), where they are fast."""
    try:
        return bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())
    except (AttributeError, RuntimeError):
        return False


def train_model(
    images: np.ndarray,
    labels: list[FrameLabels],
    *,
    steps: int | None,
    minutes: float,
    seed: int = 0,
    batch_size: int = 12,
    lr: float = 3e-3,
    log=print,
    checkpoint=None,
    crop: tuple[int, int] = (224, 160),
    init: CenterNetSmall | None = None,
    precision: str = "auto",
    ema_decay: float | None = None,
    bottom_cut: float = 0.0,
) -> tuple[CenterNetSmall, dict[str, Any]]:
    """Train a fresh model (or continue ``init``); ``steps=None`` fits the step count to ``minutes``.

    ``precision``: ``"bf16"`` runs the forward pass under bfloat16 autocast (weights, optimiser and
    loss stay float32; 1.8× faster per step on this AMX machine), ``"fp32"`` plain float32, ``"auto"``
    bf16 where the CPU supports it. The model trains channels-last with a fused AdamW. (Augmenting
    the next batch in a background thread was measured slower on two cores: it competes with
    torch's own threads.) ``ema_decay``: return the exponential moving average of the weights and
    batch-norm statistics (``torch.optim.swa_utils``) instead of the last weights.
    """
    from torch.optim.swa_utils import AveragedModel, get_ema_multi_avg_fn

    if precision == "auto":
        precision = "bf16" if bf16_available() else "fp32"
    if precision not in ("bf16", "fp32"):
        raise ValueError(f"precision must be 'bf16', 'fp32' or 'auto', got {precision!r}")
    torch.manual_seed(seed)
    rng = np.random.default_rng([seed, 7, 0 if init is None else 1])
    model = CenterNetSmall() if init is None else init
    # Module.to takes memory_format at runtime; torch's overloads of it leave it out
    model = model.to(memory_format=torch.channels_last)  # type: ignore[call-overload]
    opt = torch.optim.AdamW(model.parameters(), lr=lr, weight_decay=1e-4, fused=True)
    n = len(images)
    if n == 0:
        raise ValueError("no training frames")
    noise = noise_bank(rng)
    ema = (
        AveragedModel(model, multi_avg_fn=get_ema_multi_avg_fn(ema_decay), use_buffers=True)
        if ema_decay is not None
        else None
    )
    total = steps if steps is not None else 10**9
    warm = 20 if steps is None else min(100, max(1, steps // 10))
    perm: np.ndarray = rng.permutation(n)  # the epoch's order of the frames
    pos = 0  # the next frame's place in it

    def make_batch():
        nonlocal perm, pos
        if pos + batch_size > n:
            perm, pos = rng.permutation(n), 0
        idx = perm[pos : pos + batch_size]
        pos += batch_size
        batch = [augment(images[i], labels[i], rng, crop, noise, bottom_cut) for i in idx]
        x = to_tensor([b[0] for b in batch]).contiguous(memory_format=torch.channels_last)
        return x, encode_targets([b[1] for b in batch], size=crop)

    t0 = time.perf_counter()
    hist: list[float] = []
    step = 0
    model.train()
    while step < total:
        if steps is None and step in (20, 60, 150, 300, 500, 800, 1200, 1800, 2500):
            # fit the step count to the time left (re-checked: the machine's load changes)
            per = (time.perf_counter() - t0) / step
            total = max(step + 10, int(minutes * 60 / per))
            warm = min(150, max(20, total // 10)) if step == 20 else warm
            log(f"calibrated at step {step}: {per:.3f} s/step -> {total} steps in {minutes:.1f} min")
        x, tg = make_batch()
        frac = step / max(1, total)
        cur = (
            lr
            * min(1.0, (step + 1) / max(1, warm))
            * (0.5 * (1 + math.cos(math.pi * min(frac, 1.0))) * 0.97 + 0.03)
        )
        for g in opt.param_groups:
            g["lr"] = cur
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=precision == "bf16"):
            hm, reg = model(x)
        loss, parts = detection_loss(hm.float(), reg.float(), tg)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 10.0)
        opt.step()
        if ema is not None:
            ema.update_parameters(model)
        hist.append(float(loss.detach()))
        step += 1
        if step % 50 == 0 or step == total:
            el = time.perf_counter() - t0
            log(
                f"step {step}/{total if total < 10**9 else '?'} loss {np.mean(hist[-50:]):.3f} "
                f"(focal {parts['focal']:.2f}, giou {parts['giou']:.2f}) lr {cur:.2e} {el / 60:.1f} min"
            )
        if checkpoint is not None and step % 100 == 0 and step < total:
            checkpoint(model, step)
    if ema is not None:
        model = cast(CenterNetSmall, ema.module)  # the averaged copy of the model
    model = model.to(memory_format=torch.contiguous_format)  # type: ignore[call-overload]  # as above
    model.eval()
    info = {
        "steps": step,
        "batch_size": batch_size,
        "lr": lr,
        "crop": list(crop),
        "precision": precision,
        **({"ema_decay": ema_decay} if ema_decay is not None else {}),
        **({"bottom_cut": bottom_cut} if bottom_cut else {}),
        "train_seconds": time.perf_counter() - t0,
        "final_loss": float(np.mean(hist[-50:])) if hist else None,
    }
    return model, info


def best_f1_thresholds(
    model: CenterNetSmall, images: np.ndarray, labels: list[FrameLabels], flip: bool = DETECTOR_FLIP_TTA
) -> dict[str, float]:
    """Per class, the raw score threshold of the best F1 (IoU ≥ 0.5, ignored objects neither way),
    with the same decoding (``flip``: test-time flip averaging) as the shipped detector."""
    from hcviz.perception.detector.base import iou_matrix

    model.eval()
    scored: dict[int, list[tuple[float, bool]]] = {c: [] for c in range(len(CLASSES))}
    n_gt = dict.fromkeys(range(len(CLASSES)), 0)
    with torch.inference_mode():
        for k in range(0, len(images), 32):
            x = to_tensor(list(images[k : k + 32]))
            hm, reg = flip_averaged(model, x) if flip else model(x)
            for dets, lab in zip(decode(hm, reg, 0.02), labels[k : k + 32]):
                for c in range(len(CLASSES)):
                    care = (lab.classes == c) & ~lab.ignore
                    n_gt[c] += int(care.sum())
                    used = np.zeros(len(lab.boxes), bool)
                    for _, s, box in sorted((d for d in dets if d[0] == c), key=lambda d: -d[1]):
                        ious = iou_matrix(np.asarray([box], np.float64), lab.boxes.astype(np.float64))[0]
                        cand = np.flatnonzero(care & ~used & (ious >= 0.5))
                        if len(cand):
                            used[cand[np.argmax(ious[cand])]] = True
                            scored[c].append((s, True))
                        elif not np.any((lab.classes == c) & ~care & (ious >= 0.5)):
                            scored[c].append((s, False))
    out: dict[str, float] = {}
    for c, name in enumerate(CLASSES):
        if not scored[c] or n_gt[c] == 0:
            continue
        s_tp = sorted(scored[c], key=lambda t: -t[0])
        tp = np.cumsum([t[1] for t in s_tp])
        f1 = 2 * tp / (np.arange(1, len(s_tp) + 1) + n_gt[c])
        out[name] = float(s_tp[int(np.argmax(f1))][0])
    return out


def score_powers(thresholds: dict[str, float], target: float) -> dict[str, float]:
    """Per class the power p with threshold ** p == target (scores are mapped s → s ** p, AP unchanged)."""
    return {
        k: float(np.clip(math.log(target) / math.log(min(max(t, 0.03), 0.97)), 0.25, 4.0))
        for k, t in thresholds.items()
    }


def calibrate_scores(
    model: CenterNetSmall,
    cache: Path,
    seed: int = 0,
    workers: int = 2,
    smoke: bool = False,
    log=print,
    data_version: int = DATASET_VERSION,
) -> tuple[dict[str, Any], dict[str, float]]:
    """Score calibration of a trained model: (record for the metrics, power per class).

    The best-F1 threshold per class on 384 frames of other training-range worlds (never trained
    on; 8 for a smoke run), with the shipped decoding, mapped to the pipeline's
    ``detector_score_threshold`` by a power per class.
    """
    from hcviz.params import PerceptionParams

    n_cal = 8 if smoke else 384
    cal_images, cal_labels = build_training_set(
        cache,
        n_cal,
        seed=seed,
        workers=workers,
        chunk_frames=8 if smoke else 48,
        world_offset=CALIBRATION_OFFSET,
        version=data_version,
    )
    thresholds = best_f1_thresholds(model, cal_images, cal_labels)
    target = PerceptionParams().detector_score_threshold
    powers = score_powers(thresholds, target)
    log(f"score calibration: best-F1 thresholds {thresholds} -> powers {powers}")
    return {
        "frames": len(cal_images),
        "world_seeds": f"random:{1000 + seed * 100000 + CALIBRATION_OFFSET}..",
        "best_f1_threshold": thresholds,
        "mapped_to": target,
        "power": powers,
        "flip": DETECTOR_FLIP_TTA,
    }, powers


def recalibrate_detector(
    out_dir: Path = DETECTOR_DIR,
    workers: int = 2,
    cache_dir: Path | None = None,
    smoke: bool = False,
    log=print,
) -> dict[str, Any]:
    """Re-run the score calibration and the evaluation of trained weights in ``out_dir`` (after a
    change to the decoding: the network is untouched), rewriting ``weights.pt`` and ``metrics.json``
    exactly as ``train_detector`` writes them after training (``smoke``: as after a smoke run).
    Returns the metrics dict."""
    from hcviz.perception.detector.infer import load_model, save_weights
    from hcviz.training.evaluate import evaluate_detector

    torch.set_num_threads(2)
    out_dir = Path(out_dir)
    metrics: dict[str, Any] = json.loads((out_dir / "metrics.json").read_text())
    meta = torch.load(out_dir / "weights.pt", map_location="cpu", weights_only=True).get("meta") or {}
    model = load_model(out_dir / "weights.pt").eval()
    cache = Path(cache_dir) if cache_dir else Path(tempfile.gettempdir()) / "hcviz-detector-cache"
    calibration, powers = calibrate_scores(model, cache, int(meta.get("seed", 0)), workers, smoke, log)
    meta["score_calibration"] = calibration
    save_weights(model, out_dir / "weights.pt", meta=meta, score_power=powers)
    metrics["training"]["score_calibration"] = calibration
    smoke_kw: dict[str, Any] = {"seeds": (500,), "n_sweeps": 1, "frame_step": 17} if smoke else {}
    metrics["evaluation"] = evaluate_detector(out_dir / "weights.pt", workers=workers, log=log, **smoke_kw)
    atomic_write_text(out_dir / "metrics.json", dumps_json(metrics, indent=2))
    return metrics


def train_detector(
    out_dir: Path = DETECTOR_DIR,
    minutes: float = 58,
    seed: int = 0,
    workers: int = 2,
    steps: int | None = None,
    *,
    n_frames: int | None = None,
    cache_dir: Path | None = None,
    eval_seeds: tuple[int, ...] | None = None,
    eval_sweeps: int = 3,
    lr: float | None = None,
    init_weights: Path | None = None,
    precision: str = "auto",
    ema_decay: float | None = None,
    bottom_cut: float = BOTTOM_CUT,
    batch_size: int = BATCH_SIZE,
    data_version: int = DATASET_VERSION,
    log=print,
) -> dict[str, Any]:
    """Render training frames, train, evaluate, and write ``weights.pt`` + ``metrics.json`` into ``out_dir``.

    ``minutes`` is the whole budget: rendering (``workers`` processes, about 140 frames per budget
    minute, at most 8000), then ``TRAIN_SHARE`` (92 %) of what is left trains (2 threads); the rest calibrates
    the scores (best-F1 threshold per class on frames of other training-range worlds, mapped to
    the pipeline's ``detector_score_threshold``) and evaluates. ``steps`` fixes the training length (e.g. ``steps=3`` for
    a smoke test; then ``n_frames`` defaults to 8 and evaluation to one sweep of one world).
    ``init_weights`` continues training from a weights file (a second phase, e.g. with a lower
    ``lr``); its training record is kept in the metrics. ``precision`` as in :func:`train_model`
    (bf16 autocast where the CPU supports it; the trained weights are float32 either way).
    ``bottom_cut``: the share of bottom-cut crops (:func:`augment`; 0 gives the uniform crops of
    the weights before 2026-12-16). ``batch_size``: crops per step; ``lr`` defaults to
    3e-3 scaled by the square root of ``batch_size / 12``. ``data_version``: the training-data
    generator (``hcviz.training.data.DATASET_VERSIONS``; default the shipped weights'). Returns
    the metrics dict.
    """
    from hcviz.perception.detector.infer import save_weights
    from hcviz.training.evaluate import evaluate_detector

    torch.set_num_threads(2)
    if lr is None:
        lr = 3e-3 * math.sqrt(batch_size / 12)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    smoke = steps is not None and steps < 50
    if n_frames is None:
        n_frames = 8 if smoke else int(max(200, min(8000, minutes * 140)))
    cache = Path(cache_dir) if cache_dir else Path(tempfile.gettempdir()) / "hcviz-detector-cache"
    log(f"rendering {n_frames} training frames into {cache} with {workers} workers")
    images, labels = build_training_set(
        cache,
        n_frames,
        seed=seed,
        workers=workers,
        chunk_frames=8 if smoke else 48,
        progress=lambda k, n: log(f"  chunk {k}/{n}") if k % 10 == 0 or k == n else None,
        version=data_version,
    )
    t_data = time.perf_counter() - t_start
    npos = np.array(
        [[(~lab.ignore & (lab.classes == c)).sum() for c in range(len(CLASSES))] for lab in labels]
    ).sum(0)
    log(f"{len(images)} frames, positives {dict(zip(CLASSES, npos.tolist()))}, {t_data / 60:.1f} min")
    remaining = max(1.0, minutes - (time.perf_counter() - t_start) / 60)
    train_min = remaining * (TRAIN_SHARE if not smoke else 1.0)

    def checkpoint(model, step):
        save_weights(model, out_dir / "weights.pt", meta={"step": step, "partial": True})
        log(f"  checkpoint at step {step}")

    init, previous = None, None
    if init_weights is not None:
        from hcviz.perception.detector.infer import load_model

        init = load_model(Path(init_weights))
        previous = torch.load(Path(init_weights), map_location="cpu", weights_only=True).get("meta")
        init.train()
    model, info = train_model(
        images,
        labels,
        steps=steps,
        minutes=train_min,
        seed=seed,
        log=log,
        lr=lr,
        checkpoint=None if smoke else checkpoint,
        init=init,
        precision=precision,
        ema_decay=ema_decay,
        bottom_cut=bottom_cut,
        batch_size=batch_size,
    )
    del images

    calibration, powers = calibrate_scores(model, cache, seed, workers, smoke, log, data_version)
    meta = {
        "seed": seed,
        "n_frames": len(labels),
        "data_version": data_version,
        **info,
        "score_calibration": calibration,
    }
    if previous is not None:
        meta["previous_phase"] = previous
    save_weights(model, out_dir / "weights.pt", meta=meta, score_power=powers)
    seeds = eval_seeds if eval_seeds is not None else ((500,) if smoke else (500, 501, 502, 503, 504))
    log(f"evaluating on held-out worlds {seeds}")
    ev = evaluate_detector(
        out_dir / "weights.pt",
        seeds=seeds,
        n_sweeps=1 if smoke else eval_sweeps,
        frame_step=17 if smoke else 1,
        workers=workers,
        log=log,
    )
    metrics = {
        "model": "CenterNetSmall",
        "parameters": n_parameters(model),
        "input": [INPUT_W, INPUT_H],
        "classes": list(CLASSES),
        "training": {
            **meta,
            "data_seconds": t_data,
            "positives": dict(zip(CLASSES, npos.tolist())),
            "train_world_seeds": f"random:{1000 + seed * 100000}..",
        },
        "evaluation": ev,
        "total_seconds": time.perf_counter() - t_start,
    }
    atomic_write_text(out_dir / "metrics.json", dumps_json(metrics, indent=2))
    return metrics
