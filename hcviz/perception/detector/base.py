"""The detector interface: anything with ``classes`` and ``detect(rgb, depth=None)`` plugs in.

A user with COCO weights can wrap another model (e.g. a torchvision Faster R-CNN outside this
environment) in a class with this shape and pass it to :class:`hcviz.perception.sweep.SweepPerception`.
Only the kinds in ``("chair", "person")`` are used by perception; others are ignored.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np


@dataclass(frozen=True)
class Detection:
    """One detected object: ``box`` is (u0, v0, u1, v1) in the input image's pixels."""

    kind: str
    score: float
    box: tuple[float, float, float, float]


@runtime_checkable
class Detector(Protocol):
    """A 2D object detector on RGB images (depth optional; the built-in model ignores it)."""

    classes: tuple[str, ...]

    def detect(self, rgb: np.ndarray, depth: np.ndarray | None = None) -> list[Detection]:
        """Detections in one (H, W, 3) uint8 RGB image."""
        ...


def detect_batch(
    detector: Detector, images: list[np.ndarray], depths: list[np.ndarray | None] | None = None
) -> list[list[Detection]]:
    """Detections of many images: the detector's own ``detect_batch`` when it has one (faster)."""
    fn = getattr(detector, "detect_batch", None)
    if callable(fn):
        return list(fn(images))
    depths = depths or [None] * len(images)
    return [detector.detect(im, d) for im, d in zip(images, depths)]


def iou_matrix(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """IoU of every box in ``a`` (N, 4) with every box in ``b`` (M, 4)."""
    if len(a) == 0 or len(b) == 0:
        return np.zeros((len(a), len(b)))
    x0 = np.maximum(a[:, None, 0], b[None, :, 0])
    y0 = np.maximum(a[:, None, 1], b[None, :, 1])
    x1 = np.minimum(a[:, None, 2], b[None, :, 2])
    y1 = np.minimum(a[:, None, 3], b[None, :, 3])
    inter = np.clip(x1 - x0, 0, None) * np.clip(y1 - y0, 0, None)
    aa = (a[:, 2] - a[:, 0]) * (a[:, 3] - a[:, 1])
    ab = (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])
    typed: np.ndarray = inter / np.maximum(aa[:, None] + ab[None, :] - inter, 1e-9)
    return typed
