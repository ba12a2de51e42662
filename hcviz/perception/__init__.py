"""Perception: tabletop candidates, chair / person detection and lifting to the map frame."""

from hcviz.perception.detector.base import Detection, Detector
from hcviz.perception.lifting import LiftedObject, lift_box, lift_box_explain
from hcviz.perception.sweep import NullDetector, SweepPerception, SweepResult
from hcviz.perception.tabletops import apply_table_rules, extract_tabletop_candidates


def load_default_detector(*args, **kwargs):
    """The shipped detector (hcviz/assets/detector/weights.pt); imports torch on first use."""
    from hcviz.perception.detector.infer import load_default_detector as _load

    return _load(*args, **kwargs)


__all__ = [
    "Detection",
    "Detector",
    "LiftedObject",
    "NullDetector",
    "SweepPerception",
    "SweepResult",
    "apply_table_rules",
    "extract_tabletop_candidates",
    "lift_box",
    "lift_box_explain",
    "load_default_detector",
]
