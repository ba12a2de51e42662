"""Choosing a detector: ``builtin`` (the shipped model) or ``onnx:PATH`` (a COCO model through ONNX
Runtime, :mod:`hcviz.perception.detector.onnx`), as ``--detector`` and ``perception.detector`` give it.

:func:`detector_identity_for` is the detector's part of the perception cache key, computed
without loading the model, so that switching detectors re-runs perception.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from hcviz.errors import DetectorError

BUILTIN = "builtin"
ONNX_PREFIX = "onnx:"
SPEC_HELP = "builtin (the shipped model) or onnx:PATH (a YOLOX / Ultralytics YOLO / RT-DETR ONNX export)"


def spec_problem(spec: Any) -> str | None:
    """Why ``spec`` is not a detector spec (None when it is one)."""
    if not isinstance(spec, str):
        return f"must be {SPEC_HELP}"
    if spec == BUILTIN:
        return None
    if spec.startswith(ONNX_PREFIX):
        return None if spec[len(ONNX_PREFIX):].strip() else "onnx: needs a path, e.g. onnx:models/yolox_nano.onnx"
    return f"must be {SPEC_HELP} (got {spec[:60]!r})"


def parse_detector_spec(spec: str) -> tuple[str, Path | None]:
    """``("builtin", None)`` or ``("onnx", PATH)``; DetectorError (one line) otherwise."""
    problem = spec_problem(spec)
    if problem:
        raise DetectorError(f"--detector: {problem}")
    if spec == BUILTIN:
        return BUILTIN, None
    return "onnx", Path(spec[len(ONNX_PREFIX):].strip()).expanduser()


def detector_identity_for(spec: str = BUILTIN, class_map: str | None = None) -> str:
    """The detector's identity in the perception cache key: the built-in weights' digest, or
    ``onnx-<file sha256[:16]>-<settings>`` (a missing ONNX file: DetectorError naming it)."""
    kind, path = parse_detector_spec(spec)
    if kind == BUILTIN:
        from hcviz.params import detector_identity

        return detector_identity()
    from hcviz.perception.detector.onnx import DEFAULT_CLASS_MAP, onnx_identity

    try:
        return onnx_identity(path, class_map or DEFAULT_CLASS_MAP)
    except ValueError as exc:
        raise DetectorError(f"perception.detector_classes: {exc}") from None


def load_detector(spec: str = BUILTIN, *, class_map: str | None = None, score_threshold: float | None = None,
                  batch_size: int = 17, threads: int | None = None):
    """The detector a spec names, ready for :class:`~hcviz.perception.pipeline.SweepPerception`.

    ``class_map`` (ONNX only): model class → hcviz kind, see
    :func:`hcviz.perception.detector.onnx.parse_class_map`; ``score_threshold``: the detector's
    own floor (default 0.05; the pipeline keeps ``perception.detector_score_threshold`` and above).
    """
    kind, path = parse_detector_spec(spec)
    kw: dict[str, Any] = {} if score_threshold is None else {"score_threshold": float(score_threshold)}
    if kind == BUILTIN:
        from hcviz.perception.detector.infer import load_default_detector

        return load_default_detector(batch_size=batch_size, threads=threads, **kw)
    from hcviz.perception.detector.onnx import DEFAULT_CLASS_MAP, OnnxDetector

    return OnnxDetector(path, class_map=class_map or DEFAULT_CLASS_MAP, threads=threads, **kw)


def load_detector_for(params: Any, **kwargs: Any):
    """The detector of a :class:`~hcviz.params.PerceptionParams` (its ``detector`` and
    ``detector_classes``, when it has them; the built-in model otherwise)."""
    return load_detector(getattr(params, "detector", BUILTIN), class_map=getattr(params, "detector_classes", None),
                         batch_size=getattr(params, "detector_batch", 17), **kwargs)
