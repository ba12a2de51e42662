"""Perception: tabletop candidates, chair / person detection and lifting to the map frame."""

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from hcviz.perception.detector.base import Detection, Detector
    from hcviz.perception.lifting import LiftedObject, lift_box, lift_box_explain
    from hcviz.perception.sweep import NullDetector, SweepPerception, SweepResult
    from hcviz.perception.tabletops import apply_table_rules, extract_tabletop_candidates

_LAZY = {
    "Detection": "hcviz.perception.detector.base",
    "Detector": "hcviz.perception.detector.base",
    "LiftedObject": "hcviz.perception.lifting",
    "lift_box": "hcviz.perception.lifting",
    "lift_box_explain": "hcviz.perception.lifting",
    "NullDetector": "hcviz.perception.sweep",
    "SweepPerception": "hcviz.perception.sweep",
    "SweepResult": "hcviz.perception.sweep",
    "apply_table_rules": "hcviz.perception.tabletops",
    "extract_tabletop_candidates": "hcviz.perception.tabletops",
}
"""The package's names, imported on first use: ``hcviz.perception.detector.*`` (the detector
spec, the choice) does not pull in Open3D and SciPy through the tabletop stage."""


def __getattr__(name: str) -> object:
    """A name of :data:`_LAZY`, imported from its module on first use."""
    import importlib

    if name not in _LAZY:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(_LAZY[name]), name)
    globals()[name] = value
    return value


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
