"""Loading a detector a spec names: ``builtin`` (the shipped model), a pulled model's ``NAME`` or
``onnx:PATH`` (a COCO model through ONNX Runtime, :mod:`hcviz.perception.detector.onnx`), as
``--detector`` and ``perception.detector`` give it. ``auto`` is resolved per recording by
:func:`hcviz.perception.detector.choice.choose_detector`; with no recording to decide from
(a library call) it is the built-in model.

:func:`detector_identity_for` is the detector's part of the perception cache key, computed
without loading the model, so that switching detectors re-runs perception.
"""

from __future__ import annotations

from typing import Any

from hcviz.params import detector_identity
from hcviz.perception.detector.base import Detector
from hcviz.perception.detector.spec import (
    AUTO,
    BUILTIN,
    ONNX_PREFIX,
    SPEC_HELP,
    onnx_spec_identity,
    onnx_spec_path,
    parse_detector_spec,
    spec_problem,
)

__all__ = [
    "AUTO",
    "BUILTIN",
    "ONNX_PREFIX",
    "SPEC_HELP",
    "detector_identity_for",
    "load_detector",
    "load_detector_for",
    "parse_detector_spec",
    "spec_problem",
]


def extra_classes_for(params: object) -> str:
    """The optional class map of a COCO model run with ``params``: the office objects
    (:data:`~hcviz.perception.detector.onnx.OFFICE_CLASS_MAP`) when ``office_objects`` is on."""
    if not getattr(params, "office_objects", False):
        return ""
    from hcviz.perception.detector.onnx import OFFICE_CLASS_MAP

    return OFFICE_CLASS_MAP


def detector_identity_for(spec: str = BUILTIN, class_map: str | None = None, extra_classes: str = "") -> str:
    """The detector's identity in the perception cache key: the built-in weights' digest, or
    ``onnx-<file sha256[:16]>-<settings>`` (a missing ONNX file or an unpulled model:
    DetectorError naming it)."""
    kind, _path = parse_detector_spec(spec)
    if kind in (BUILTIN, AUTO):
        return detector_identity()
    return onnx_spec_identity(spec, class_map, extra_classes)


def load_detector(
    spec: str = BUILTIN,
    *,
    class_map: str | None = None,
    score_threshold: float | None = None,
    batch_size: int = 17,
    threads: int | None = None,
    extra_classes: str = "",
) -> Detector:
    """The detector a spec names, ready for :class:`~hcviz.perception.sweep.SweepPerception`.

    ``class_map`` (ONNX only): model class → hcviz kind, see
    :func:`hcviz.perception.detector.onnx.parse_class_map`; ``score_threshold``: the detector's
    own floor (default 0.05; the pipeline keeps ``perception.detector_score_threshold`` and above).
    """
    kind, _value = parse_detector_spec(spec)
    kw: dict[str, Any] = {} if score_threshold is None else {"score_threshold": float(score_threshold)}
    if kind in (BUILTIN, AUTO):
        from hcviz.perception.detector.infer import load_default_detector

        return load_default_detector(batch_size=batch_size, threads=threads, **kw)
    from hcviz.perception.detector.onnx import DEFAULT_CLASS_MAP, OnnxDetector

    return OnnxDetector(
        onnx_spec_path(spec),
        class_map=class_map or DEFAULT_CLASS_MAP,
        threads=threads,
        extra_classes=extra_classes,
        **kw,
    )


def load_detector_for(
    params: object, *, score_threshold: float | None = None, threads: int | None = None
) -> Detector:
    """The detector of a :class:`~hcviz.params.PerceptionParams` (its ``detector`` and
    ``detector_classes``, when it has them; the built-in model otherwise)."""
    return load_detector(
        getattr(params, "detector", BUILTIN),
        class_map=getattr(params, "detector_classes", None),
        batch_size=getattr(params, "detector_batch", 17),
        extra_classes=extra_classes_for(params),
        score_threshold=score_threshold,
        threads=threads,
    )
