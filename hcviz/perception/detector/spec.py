"""The detector spec grammar, as ``--detector`` and ``perception.detector`` give it: ``auto`` (the
default: the built-in model for hcviz's simulator recordings, the best pulled COCO model for
anything else), ``builtin`` (the shipped model), ``NAME`` (a model pulled or added with ``hcviz
models``) or ``onnx:PATH``. Parsed without loading anything (so that :mod:`hcviz.params` validates
it and keys the perception cache with it without importing a model)."""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from hcviz.errors import DetectorError

AUTO = "auto"
BUILTIN = "builtin"
ONNX_PREFIX = "onnx:"
SPEC_HELP = (
    "auto (the built-in model for hcviz's simulator recordings, the best pulled COCO model for real "
    "data), builtin (the shipped model), a pulled model's NAME (hcviz models list) or onnx:PATH "
    "(a YOLOX / Ultralytics YOLO / RT-DETR ONNX export)"
)
SpecKind = Literal["auto", "builtin", "model", "onnx"]


def spec_problem(spec: object) -> str | None:
    """Why ``spec`` is not a detector spec (None when it is one)."""
    from hcviz.perception.detector.models import NAME_PATTERN

    if not isinstance(spec, str):
        return f"must be {SPEC_HELP}"
    if spec in (AUTO, BUILTIN):
        return None
    if spec.startswith(ONNX_PREFIX):
        return (
            None
            if spec[len(ONNX_PREFIX) :].strip()
            else "onnx: needs a path, e.g. onnx:models/yolox_nano.onnx"
        )
    if NAME_PATTERN.match(spec):
        return None
    return f"must be {SPEC_HELP} (got {spec[:60]!r})"


def parse_detector_spec(spec: str) -> tuple[SpecKind, Path | str | None]:
    """``("auto", None)``, ``("builtin", None)``, ``("model", NAME)`` or ``("onnx", PATH)``;
    DetectorError (one line) otherwise."""
    problem = spec_problem(spec)
    if problem:
        raise DetectorError(f"--detector: {problem}")
    if spec == AUTO:
        return "auto", None
    if spec == BUILTIN:
        return "builtin", None
    if spec.startswith(ONNX_PREFIX):
        return "onnx", Path(spec[len(ONNX_PREFIX) :].strip()).expanduser()
    return "model", spec


def onnx_spec_path(spec: str) -> Path:
    """The ONNX file an ``onnx:PATH`` or a model ``NAME`` spec runs (a pulled model's file is
    verified against its manifest: DetectorError, one line, when it is not pulled or changed)."""
    kind, value = parse_detector_spec(spec)
    if kind == "onnx":
        return Path(str(value))
    if kind == "model":
        from hcviz.perception.detector.models import model_file

        return model_file(str(value))
    raise DetectorError(f"--detector: {spec!r} is not an ONNX model")


def onnx_spec_identity(spec: str, class_map: str | None = None, extra_classes: str = "") -> str:
    """``onnx-<file sha256[:16]>-<settings>`` of the ONNX file an ``onnx:PATH`` or ``NAME`` spec
    names (a missing file or a bad class map: DetectorError, one line). A pulled model and the
    same file given as ``onnx:PATH`` have one identity (and so share cached perception)."""
    from hcviz.perception.detector.onnx import DEFAULT_CLASS_MAP, onnx_identity

    path = onnx_spec_path(spec)
    try:
        return onnx_identity(path, class_map or DEFAULT_CLASS_MAP, extra_classes=extra_classes)
    except ValueError as exc:
        raise DetectorError(f"perception.detector_classes: {exc}") from None
