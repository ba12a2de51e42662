"""Choosing a detector: ``builtin`` (the shipped model) or ``onnx:PATH`` (a COCO model through ONNX
Runtime, :mod:`hcviz.perception.detector.onnx`), as ``--detector`` and ``perception.detector`` give it.

:func:`detector_identity_for` is the detector's part of the perception cache key, computed
without loading the model, so that switching detectors re-runs perception.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, cast

from hcviz.params import detector_identity
from hcviz.perception.detector.spec import (
    BUILTIN,
    ONNX_PREFIX,
    SPEC_HELP,
    onnx_spec_identity,
    parse_detector_spec,
    spec_problem,
)

__all__ = [
    "BUILTIN",
    "ONNX_PREFIX",
    "SPEC_HELP",
    "detector_identity_for",
    "load_detector",
    "load_detector_for",
    "parse_detector_spec",
    "spec_problem",
]


def detector_identity_for(spec: str = BUILTIN, class_map: str | None = None) -> str:
    """The detector's identity in the perception cache key: the built-in weights' digest, or
    ``onnx-<file sha256[:16]>-<settings>`` (a missing ONNX file: DetectorError naming it)."""
    kind, _path = parse_detector_spec(spec)
    if kind == BUILTIN:
        return detector_identity()
    return onnx_spec_identity(spec, class_map)


def load_detector(
    spec: str = BUILTIN,
    *,
    class_map: str | None = None,
    score_threshold: float | None = None,
    batch_size: int = 17,
    threads: int | None = None,
):
    """The detector a spec names, ready for :class:`~hcviz.perception.sweep.SweepPerception`.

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

    onnx_path = cast(Path, path)  # parse_detector_spec gives a path with every spec but the builtin
    return OnnxDetector(onnx_path, class_map=class_map or DEFAULT_CLASS_MAP, threads=threads, **kw)


def load_detector_for(params: Any, **kwargs: Any):
    """The detector of a :class:`~hcviz.params.PerceptionParams` (its ``detector`` and
    ``detector_classes``, when it has them; the built-in model otherwise)."""
    return load_detector(
        getattr(params, "detector", BUILTIN),
        class_map=getattr(params, "detector_classes", None),
        batch_size=getattr(params, "detector_batch", 17),
        **kwargs,
    )
