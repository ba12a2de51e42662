"""A compact CenterNet-style detector (torch only, no torchvision).

Input: RGB 320 × 240 (a 640 × 480 frame is resized first), normalised to [-1, 1].
Backbone: a small residual CNN down to stride 32; a feature-pyramid decoder back up to stride 4
(80 × 60). Heads at stride 4: one heatmap per class (sigmoid; object centres are Gaussian peaks) and, at
every cell, the box as log distances from the cell centre to its four sides (left, top, right,
bottom, in output cells; TTFNet-style, trained with GIoU over the centre area of each box).
About 1.2 M parameters, ~0.6 GMAC per 320 × 240 image.
"""

from __future__ import annotations

import math
from typing import cast

import numpy as np
import torch
import torch.nn.functional as F  # noqa: N812 - the usual name
from torch import nn

from hcviz.params import DETECTOR_NMS_IOU as NMS_IOU
from hcviz.perception.detector.base import iou_matrix

Box = tuple[float, float, float, float]
"""(u0, v0, u1, v1) in pixels."""
Det = tuple[int, float, Box]
"""(class index, score, box) of one decoded detection."""

INPUT_W, INPUT_H = 320, 240
STRIDE = 4
CLASSES: tuple[str, ...] = ("chair", "person")
BOX_CODING = "ltrb-log"
"""How the 4 regression channels code a box (stored in the weights; older codings are refused)."""
MAX_LOG_SIDE = 6.0


def cell_boxes(reg: torch.Tensor) -> torch.Tensor:
    """Boxes (…, 4: u0, v0, u1, v1 in input pixels) coded by ``reg`` (B, 4, H, W) at every cell → (B, 4, H, W)."""
    _, _, h, w = reg.shape
    cy = (torch.arange(h, dtype=reg.dtype, device=reg.device)[:, None] + 0.5) * STRIDE
    cx = (torch.arange(w, dtype=reg.dtype, device=reg.device)[None, :] + 0.5) * STRIDE
    d = torch.exp(reg.clamp(-4.0, MAX_LOG_SIDE)) * STRIDE
    return torch.stack([cx - d[:, 0], cy - d[:, 1], cx + d[:, 2], cy + d[:, 3]], dim=1)


def _cbr(cin: int, cout: int, stride: int = 1, k: int = 3) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(cin, cout, k, stride, k // 2, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True)
    )


class _Res(nn.Module):
    """Basic residual block (two 3 × 3 convolutions)."""

    def __init__(self, c: int) -> None:
        super().__init__()
        self.c1 = _cbr(c, c)
        self.c2 = nn.Sequential(nn.Conv2d(c, c, 3, 1, 1, bias=False), nn.BatchNorm2d(c))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.relu(x + self.c2(self.c1(x)), inplace=True)


class CenterNetSmall(nn.Module):
    """Heatmaps (n_classes) and box sides (4: log distances l, t, r, b in output cells) at stride 4."""

    classes: tuple[str, ...]
    """Class names, set by :func:`hcviz.perception.detector.infer.load_model`."""
    score_power: dict[str, float]
    """Per-class score calibration exponents, set with ``classes``."""

    def __init__(
        self,
        n_classes: int = len(CLASSES),
        widths: tuple[int, ...] = (24, 32, 64, 112, 160),
        head: int = 48,
        in_channels: int = 3,
    ) -> None:
        super().__init__()
        w0, w1, w2, w3, w4 = widths
        self.n_classes = n_classes
        self.config = {
            "n_classes": n_classes,
            "widths": tuple(widths),
            "head": head,
            "in_channels": in_channels,
        }
        self.box_coding = BOX_CODING
        self.stem = _cbr(in_channels, w0, 2)  # /2
        self.s1 = nn.Sequential(_cbr(w0, w1, 2), _Res(w1))  # /4
        self.s2 = nn.Sequential(_cbr(w1, w2, 2), _Res(w2))  # /8
        self.s3 = nn.Sequential(_cbr(w2, w3, 2), _Res(w3))  # /16
        self.s4 = nn.Sequential(_cbr(w3, w4, 2), _Res(w4))  # /32
        self.l4 = _cbr(w4, head, k=1)
        self.l3 = _cbr(w3, head, k=1)
        self.l2 = _cbr(w2, head, k=1)
        self.l1 = _cbr(w1, head, k=1)
        self.m3, self.m2, self.m1 = _cbr(head, head), _cbr(head, head), _cbr(head, head)
        self.hm = nn.Sequential(_cbr(head, head), nn.Conv2d(head, n_classes, 1))
        self.reg = nn.Sequential(_cbr(head, head), nn.Conv2d(head, 4, 1))
        # the last layer of each head is a Conv2d with a bias
        nn.init.constant_(cast(torch.Tensor, self.hm[-1].bias), -math.log((1 - 0.01) / 0.01))
        nn.init.constant_(cast(torch.Tensor, self.reg[-1].bias), math.log(2.0))

    @staticmethod
    def _up(x: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
        return F.interpolate(x, size=like.shape[-2:], mode="nearest")

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(heatmap logits (B, C, H/4, W/4), box sides (B, 4, H/4, W/4): log l, t, r, b in cells)."""
        c1 = self.s1(self.stem(x))
        c2 = self.s2(c1)
        c3 = self.s3(c2)
        c4 = self.s4(c3)
        p = self.l4(c4)
        p = self.m3(self.l3(c3) + self._up(p, c3))
        p = self.m2(self.l2(c2) + self._up(p, c2))
        p = self.m1(self.l1(c1) + self._up(p, c1))
        return self.hm(p), self.reg(p)


def n_parameters(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())


def preprocess(images: list[np.ndarray]) -> torch.Tensor:
    """(B, 3, 240, 320) float tensor in [-1, 1] of RGB uint8 images of any size (resized, area)."""
    import cv2

    out = np.empty((len(images), INPUT_H, INPUT_W, 3), np.uint8)
    for i, im in enumerate(images):
        im = np.asarray(im)
        if im.ndim != 3 or im.shape[2] != 3:
            raise ValueError(f"detector input must be (H, W, 3) RGB, got shape {im.shape}")
        out[i] = (
            im
            if im.shape[:2] == (INPUT_H, INPUT_W)
            else cv2.resize(im, (INPUT_W, INPUT_H), interpolation=cv2.INTER_AREA)
        )
    t = torch.from_numpy(out).permute(0, 3, 1, 2).float()
    return t.mul_(1.0 / 127.5).sub_(1.0)


def flip_averaged(model: nn.Module, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Outputs of ``model`` averaged over ``x`` and its mirror image (test-time flip augmentation).

    Heatmap probabilities are averaged (returned as logits); the mirror image's box sides are
    flipped back (left ↔ right) and averaged in log space. One batch of twice the size.
    """
    hm, reg = model(torch.cat([x, x.flip(-1)]))
    n = len(x)
    prob = (torch.sigmoid(hm[:n]) + torch.sigmoid(hm[n:].flip(-1))) / 2
    reg_m = reg[n:].flip(-1)[:, [2, 1, 0, 3]]
    return torch.logit(prob, eps=1e-6), (reg[:n] + reg_m) / 2


def decode(
    hm_logits: torch.Tensor,
    reg: torch.Tensor,
    score_threshold: float,
    top_k: int = 50,
    scale_xy: tuple[float, float] = (1.0, 1.0),
    nms_iou: float | None = NMS_IOU,
) -> list[list[Det]]:
    """Peaks of the heatmaps → per image a list of (class index, score, (u0, v0, u1, v1)), after NMS.

    Boxes are in model-input pixels times ``scale_xy`` (to map back to the original image).
    """
    hm = torch.sigmoid(hm_logits.contiguous())  # dense NCHW: see CenterNetDetector.detect_batch
    peak = F.max_pool2d(hm, 3, 1, 1)
    hm = hm * (peak == hm)
    b, c, h, w = hm.shape
    scores, idx = hm.reshape(b, -1).topk(min(top_k, c * h * w))
    out: list[list[Det]] = []
    sx, sy = scale_xy
    boxes = cell_boxes(reg.contiguous()).reshape(b, 4, h * w)
    for i in range(b):
        keep = scores[i] >= score_threshold
        dets: list[Det] = []
        for s, k in zip(scores[i][keep].tolist(), idx[i][keep].tolist()):
            cls, pix = divmod(k, h * w)
            u0, v0, u1, v1 = boxes[i, :, pix].tolist()
            dets.append(
                (
                    cls,
                    float(s),
                    (
                        max(0.0, u0) * sx,
                        max(0.0, v0) * sy,
                        min(float(INPUT_W), u1) * sx,
                        min(float(INPUT_H), v1) * sy,
                    ),
                )
            )
        out.append(non_maximum_suppression(dets, nms_iou) if nms_iou is not None else dets)
    return out


def non_maximum_suppression(dets: list[Det], iou: float) -> list[Det]:
    """Greedy per-class NMS of (class, score, box) detections sorted by falling score."""
    if len(dets) < 2:
        return dets
    boxes = np.asarray([d[2] for d in dets], np.float64)
    cls = np.asarray([d[0] for d in dets])
    over = iou_matrix(boxes, boxes) > iou
    order = sorted(range(len(dets)), key=lambda i: -dets[i][1])
    kept: list[int] = []
    for i in order:
        if not any(cls[j] == cls[i] and over[i, j] for j in kept):
            kept.append(i)
    return [dets[i] for i in kept]
