"""The detector spec grammar: ``builtin`` (the shipped model) or ``onnx:PATH``, as ``--detector``
and ``perception.detector`` give it; parsed without loading anything (so that :mod:`hcviz.params`
validates it and keys the perception cache with it without importing a model)."""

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
        return (
            None
            if spec[len(ONNX_PREFIX) :].strip()
            else "onnx: needs a path, e.g. onnx:models/yolox_nano.onnx"
        )
    return f"must be {SPEC_HELP} (got {spec[:60]!r})"


def parse_detector_spec(spec: str) -> tuple[str, Path | None]:
    """``("builtin", None)`` or ``("onnx", PATH)``; DetectorError (one line) otherwise."""
    problem = spec_problem(spec)
    if problem:
        raise DetectorError(f"--detector: {problem}")
    if spec == BUILTIN:
        return BUILTIN, None
    return "onnx", Path(spec[len(ONNX_PREFIX) :].strip()).expanduser()


def onnx_spec_identity(spec: str, class_map: str | None = None) -> str:
    """``onnx-<file sha256[:16]>-<settings>`` of the ONNX file an ``onnx:PATH`` spec names (a
    missing file or a bad class map: DetectorError, one line)."""
    from hcviz.perception.detector.onnx import DEFAULT_CLASS_MAP, onnx_identity

    kind, path = parse_detector_spec(spec)
    if kind == BUILTIN or path is None:
        raise DetectorError(f"--detector: {spec!r} is not an onnx:PATH spec")
    try:
        return onnx_identity(path, class_map or DEFAULT_CLASS_MAP)
    except ValueError as exc:
        raise DetectorError(f"perception.detector_classes: {exc}") from None
