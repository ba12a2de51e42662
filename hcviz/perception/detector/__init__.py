"""The built-in chair / person detector (CenterNet-style, torch only) and its interface."""

from hcviz.perception.detector.base import Detection, Detector, detect_batch

__all__ = ["Detection", "Detector", "detect_batch"]
