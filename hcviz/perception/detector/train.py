"""Training the built-in detector on simulated frames (CPU, two threads).

``train_detector`` renders its own training frames (``hcviz.perception.detector.data``: random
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

import cv2
import numpy as np
import torch
import torch.nn.functional as F  # noqa: N812

from hcviz.io_util import atomic_write_text
from hcviz.perception.detector.data import CLASSES, FrameLabels, build_training_set
from hcviz.perception.detector.model import INPUT_H, INPUT_W, STRIDE, CenterNetSmall, n_parameters

OUT_H, OUT_W = INPUT_H // STRIDE, INPUT_W // STRIDE
ALPHA = 0.54
"""Gaussian radius factor of the heatmap targets (TTFNet)."""


# ------------------------------------------------------------------------------------- targets


def encode_targets(labels: list[FrameLabels], n_classes: int = len(CLASSES), max_obj: int = 32,
                   size: tuple[int, int] = (INPUT_W, INPUT_H)):
    """Heatmap, heatmap weight, and per-object regression targets of a batch (boxes in input pixels)."""
    OUT_W, OUT_H = size[0] // STRIDE, size[1] // STRIDE  # noqa: N806
    b = len(labels)
    hm = np.zeros((b, n_classes, OUT_H, OUT_W), np.float32)
    wt = np.ones((b, n_classes, OUT_H, OUT_W), np.float32)
    ind = np.zeros((b, max_obj), np.int64)
    reg = np.zeros((b, max_obj, 4), np.float32)
    msk = np.zeros((b, max_obj), np.float32)
    ys, xs = np.arange(OUT_H, dtype=np.float32)[:, None], np.arange(OUT_W, dtype=np.float32)[None, :]
    for i, lab in enumerate(labels):
        k = 0
        for box, c in zip(lab.boxes[lab.ignore], lab.classes[lab.ignore]):
            x0, y0 = int(np.floor(box[0] / STRIDE)), int(np.floor(box[1] / STRIDE))
            x1, y1 = int(np.ceil(box[2] / STRIDE)), int(np.ceil(box[3] / STRIDE))
            wt[i, c, max(0, y0):max(0, y1), max(0, x0):max(0, x1)] = 0.0
        keep = ~lab.ignore
        for box, c in zip(lab.boxes[keep], lab.classes[keep]):
            u0, v0, u1, v1 = (float(v) / STRIDE for v in box)
            w, h = max(u1 - u0, 0.5), max(v1 - v0, 0.5)
            cx, cy = min(max((u0 + u1) / 2, 0.0), OUT_W - 1e-3), min(max((v0 + v1) / 2, 0.0), OUT_H - 1e-3)
            ix, iy = int(cx), int(cy)
            sx, sy = max(ALPHA * w / 6, 0.6), max(ALPHA * h / 6, 0.6)
            g = np.exp(-((xs - ix) ** 2) / (2 * sx * sx) - ((ys - iy) ** 2) / (2 * sy * sy))
            np.maximum(hm[i, c], g, out=hm[i, c])
            wt[i, c][g > 0.05] = 1.0
            hm[i, c, iy, ix] = 1.0
            if k < max_obj:
                ind[i, k] = iy * OUT_W + ix
                reg[i, k] = (math.log(w), math.log(h), cx - ix, cy - iy)
                msk[i, k] = 1.0
                k += 1
    return (torch.from_numpy(hm), torch.from_numpy(wt), torch.from_numpy(ind), torch.from_numpy(reg),
            torch.from_numpy(msk))


def detection_loss(hm_logits: torch.Tensor, reg_out: torch.Tensor, targets) -> tuple[torch.Tensor, dict]:
    """CenterNet focal loss (with ignore weights) + L1 on log size and offset at the centres."""
    hm_t, wt, ind, reg_t, msk = targets
    p = torch.sigmoid(hm_logits).clamp(1e-4, 1 - 1e-4)
    pos = hm_t.eq(1).float()
    neg = (1 - pos) * wt
    pos_loss = -(torch.log(p) * (1 - p) ** 2 * pos).sum()
    neg_loss = -(torch.log(1 - p) * p ** 2 * (1 - hm_t) ** 4 * neg).sum()
    n_pos = pos.sum().clamp(min=1.0)
    focal = (pos_loss + neg_loss) / n_pos
    b = reg_out.shape[0]
    pred = reg_out.reshape(b, 4, -1).gather(2, ind[:, None, :].expand(b, 4, ind.shape[1])).permute(0, 2, 1)
    m = msk[:, :, None]
    l1 = (F.l1_loss(pred * m, reg_t * m, reduction="none")).sum(dim=(0, 1)) / msk.sum().clamp(min=1.0)
    size, off = l1[:2].sum(), l1[2:].sum()
    loss = focal + size + off
    return loss, {"focal": float(focal.detach()), "size": float(size.detach()), "offset": float(off.detach())}


# ------------------------------------------------------------------------------- augmentation


def augment(img: np.ndarray, lab: FrameLabels, rng: np.random.Generator,
            crop: tuple[int, int] = (INPUT_W, INPUT_H)) -> tuple[np.ndarray, FrameLabels]:
    """Random zoom, crop to ``crop`` (w, h), flip, colour jitter, noise and blur (boxes follow)."""
    boxes = lab.boxes.copy()
    h0, w0 = img.shape[:2]
    w, h = crop
    s = rng.uniform(0.65, 1.0) if rng.random() < 0.5 else 1.0
    cw, ch = w * s, h * s
    x0, y0 = rng.uniform(0, w0 - cw), rng.uniform(0, h0 - ch)
    if s != 1.0 or (w, h) != (w0, h0):
        m = np.array([[1 / s, 0, -x0 / s], [0, 1 / s, -y0 / s]], np.float32)
        img = cv2.warpAffine(img, m, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
        boxes = (boxes - [x0, y0, x0, y0]) / s
    if len(boxes):
        old_area = np.maximum((boxes[:, 2] - boxes[:, 0]) * (boxes[:, 3] - boxes[:, 1]), 1e-6)
        boxes = np.clip(boxes, [0, 0, 0, 0], [w, h, w, h])
        area = (boxes[:, 2] - boxes[:, 0]) * (boxes[:, 3] - boxes[:, 1])
        keep = area > 4.0
        ignore = lab.ignore | (area / old_area < 0.35)  # mostly cropped away: ignore
        lab = FrameLabels(boxes[keep].astype(np.float32), lab.classes[keep], ignore[keep], lab.occluded[keep],
                          lab.visible[keep], [])
    else:
        lab = FrameLabels(boxes, lab.classes, lab.ignore, lab.occluded, lab.visible, [])
    if rng.random() < 0.5:
        img = img[:, ::-1]
        if len(lab.boxes):
            b = lab.boxes.copy()
            b[:, [0, 2]] = w - lab.boxes[:, [2, 0]]
            lab = FrameLabels(b, lab.classes, lab.ignore, lab.occluded, lab.visible, [])
    f = img.astype(np.float32)
    if rng.random() < 0.1:
        f = np.repeat(f.mean(axis=2, keepdims=True), 3, axis=2)
    gain = rng.uniform(0.6, 1.4) * rng.uniform(0.85, 1.15, size=3)
    mean = f.mean()
    f = (f - mean) * rng.uniform(0.7, 1.3) + mean
    f = f * gain
    if rng.random() < 0.5:
        f = 255.0 * (np.clip(f, 0, 255) / 255.0) ** rng.uniform(0.7, 1.4)
    if rng.random() < 0.2:
        f = cv2.GaussianBlur(f, (0, 0), rng.uniform(0.5, 1.2))
    f += rng.normal(0, rng.uniform(0, 6), f.shape).astype(np.float32)
    return np.clip(f, 0, 255).astype(np.uint8), lab


def to_tensor(images: list[np.ndarray]) -> torch.Tensor:
    x = torch.from_numpy(np.ascontiguousarray(np.stack(images))).permute(0, 3, 1, 2).float()
    return x.mul_(1.0 / 127.5).sub_(1.0)


# ------------------------------------------------------------------------------------ training


def train_model(images: np.ndarray, labels: list[FrameLabels], *, steps: int | None, minutes: float,
                seed: int = 0, batch_size: int = 12, lr: float = 3e-3, log=print,
                checkpoint=None, crop: tuple[int, int] = (224, 160),
                init: CenterNetSmall | None = None) -> tuple[CenterNetSmall, dict]:
    """Train a fresh model (or continue ``init``); ``steps=None`` fits the step count to ``minutes``."""
    torch.manual_seed(seed)
    rng = np.random.default_rng([seed, 7, 0 if init is None else 1])
    model = CenterNetSmall() if init is None else init
    opt = torch.optim.AdamW(model.parameters(), lr=lr, weight_decay=1e-4)
    n = len(images)
    if n == 0:
        raise ValueError("no training frames")
    total = steps if steps is not None else 10**9
    warm = 20 if steps is None else min(100, max(1, steps // 10))
    t0 = time.perf_counter()
    hist: list[float] = []
    order = rng.permutation(n)
    pos = 0
    step = 0
    model.train()
    while step < total:
        if steps is None and step in (20, 60, 150, 300, 500, 800, 1200, 1800, 2500):
            # fit the step count to the time left (re-checked: the machine's load changes)
            per = (time.perf_counter() - t0) / step
            total = max(step + 10, int(minutes * 60 / per))
            warm = min(150, max(20, total // 10)) if step == 20 else warm
            log(f"calibrated at step {step}: {per:.2f} s/step -> {total} steps in {minutes:.1f} min")
        if pos + batch_size > n:
            order, pos = rng.permutation(n), 0
        idx = order[pos:pos + batch_size]
        pos += batch_size
        batch = [augment(images[i], labels[i], rng, crop) for i in idx]
        x = to_tensor([b[0] for b in batch])
        tg = encode_targets([b[1] for b in batch], size=crop)
        frac = step / max(1, total)
        cur = lr * min(1.0, (step + 1) / max(1, warm)) * (0.5 * (1 + math.cos(math.pi * min(frac, 1.0))) * 0.97 + 0.03)
        for g in opt.param_groups:
            g["lr"] = cur
        hm, reg = model(x)
        loss, parts = detection_loss(hm, reg, tg)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 10.0)
        opt.step()
        hist.append(float(loss.detach()))
        step += 1
        if step % 50 == 0 or step == total:
            el = time.perf_counter() - t0
            log(f"step {step}/{total if total < 10**9 else '?'} loss {np.mean(hist[-50:]):.3f} "
                f"({parts['focal']:.2f}/{parts['size']:.2f}/{parts['offset']:.2f}) lr {cur:.2e} {el / 60:.1f} min")
        if checkpoint is not None and step % 100 == 0 and step < total:
            checkpoint(model, step)
    model.eval()
    info = {"steps": step, "batch_size": batch_size, "lr": lr, "crop": list(crop), "train_seconds": time.perf_counter() - t0,
            "final_loss": float(np.mean(hist[-50:])) if hist else None}
    return model, info


def train_detector(out_dir: Path = Path("assets/detector"), minutes: float = 45, seed: int = 0, workers: int = 2,
                   steps: int | None = None, *, n_frames: int | None = None, cache_dir: Path | None = None,
                   eval_seeds: tuple[int, ...] | None = None, eval_sweeps: int = 3, lr: float = 3e-3,
                   init_weights: Path | None = None, log=print) -> dict:
    """Render training frames, train, evaluate, and write ``weights.pt`` + ``metrics.json`` into ``out_dir``.

    ``minutes`` is the whole budget: about 25 % renders frames (``workers`` processes), about 60 %
    trains (2 threads), the rest evaluates. ``steps`` fixes the training length (e.g. ``steps=3`` for
    a smoke test; then ``n_frames`` defaults to 8 and evaluation to one sweep of one world).
    ``init_weights`` continues training from a weights file (a second phase, e.g. with a lower
    ``lr``); its training record is kept in the metrics. Returns the metrics dict.
    """
    from hcviz.perception.detector.evaluate import evaluate_detector
    from hcviz.perception.detector.infer import save_weights

    torch.set_num_threads(2)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    smoke = steps is not None and steps < 50
    if n_frames is None:
        n_frames = 8 if smoke else int(max(200, min(5000, minutes * 95)))
    cache = Path(cache_dir) if cache_dir else Path(tempfile.gettempdir()) / "hcviz-detector-cache"
    log(f"rendering {n_frames} training frames into {cache} with {workers} workers")
    images, labels = build_training_set(cache, n_frames, seed=seed, workers=workers, chunk_frames=8 if smoke else 48,
                                        progress=lambda k, n: log(f"  chunk {k}/{n}") if k % 10 == 0 or k == n else None)
    t_data = time.perf_counter() - t_start
    npos = np.array([[(~lab.ignore & (lab.classes == c)).sum() for c in range(len(CLASSES))] for lab in labels]).sum(0)
    log(f"{len(images)} frames, positives {dict(zip(CLASSES, npos.tolist()))}, {t_data / 60:.1f} min")
    remaining = max(1.0, minutes - (time.perf_counter() - t_start) / 60)
    train_min = remaining * (0.85 if not smoke else 1.0)

    def checkpoint(model, step):
        save_weights(model, out_dir / "weights.pt", meta={"step": step, "partial": True})
        log(f"  checkpoint at step {step}")

    init, previous = None, None
    if init_weights is not None:
        from hcviz.perception.detector.infer import load_model

        init = load_model(Path(init_weights))
        previous = torch.load(Path(init_weights), map_location="cpu", weights_only=True).get("meta")
        init.train()
    model, info = train_model(images, labels, steps=steps, minutes=train_min, seed=seed, log=log, lr=lr,
                              checkpoint=None if smoke else checkpoint, init=init)
    del images
    meta = {"seed": seed, "n_frames": len(labels), **info}
    if previous is not None:
        meta["previous_phase"] = previous
    save_weights(model, out_dir / "weights.pt", meta=meta)
    seeds = eval_seeds if eval_seeds is not None else ((500,) if smoke else (500, 501, 502, 503, 504))
    log(f"evaluating on held-out worlds {seeds}")
    ev = evaluate_detector(out_dir / "weights.pt", seeds=seeds, n_sweeps=1 if smoke else eval_sweeps,
                           frame_step=17 if smoke else 1, workers=workers, log=log)
    metrics = {
        "model": "CenterNetSmall", "parameters": n_parameters(model), "input": [INPUT_W, INPUT_H],
        "classes": list(CLASSES), "training": {**meta, "data_seconds": t_data,
                                                "positives": dict(zip(CLASSES, npos.tolist())),
                                                "train_world_seeds": f"random:{1000 + seed * 100000}.."},
        "evaluation": ev, "total_seconds": time.perf_counter() - t_start,
    }
    atomic_write_text(out_dir / "metrics.json", json.dumps(metrics, indent=2))
    return metrics
