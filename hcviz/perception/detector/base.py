"""The detector interface: anything with ``classes`` and ``detect(rgb, depth=None)`` plugs in.

A user with COCO weights can wrap another model (e.g. a torchvision Faster R-CNN outside this
environment) in a class with this shape and pass it to :class:`hcviz.perception.pipeline.SweepPerception`.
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


def detect_batch(detector: Detector, images: list[np.ndarray],
                 depths: list[np.ndarray | None] | None = None) -> list[list[Detection]]:
    """Detections of many images: the detector's own ``detect_batch`` when it has one (faster)."""
    fn = getattr(detector, "detect_batch", None)
    if callable(fn):
        return list(fn(images))
    depths = depths or [None] * len(images)
    return [detector.detect(im, d) for im, d in zip(images, depths)]
