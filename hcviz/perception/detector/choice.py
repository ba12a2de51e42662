"""``--detector auto``: which detector runs on a recording, decided from what the recording says.

* A recording of hcviz's office simulator (:func:`hcviz.recording.provenance.written_by_simulator`)
  gets the built-in model, trained on exactly that renderer.
* Anything else — ROS bags, rosbag2 folders, other writers' MCAP, KTH rooms, streams, photos —
  gets the best pulled COCO model (:func:`hcviz.perception.detector.models.best_pulled`), and when
  none is pulled the built-in model with a notice naming ``hcviz models pull yolox-nano``.

Any other spec (``builtin``, ``NAME``, ``onnx:PATH``) is taken as given. The chosen spec is
concrete, so the perception cache stays keyed by the detector that really ran.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

from hcviz.perception.detector.spec import AUTO, BUILTIN

BUILTIN_ON_REAL_NOTICE = (
    "the built-in detector is trained on simulated offices only and does not generalise to real "
    "cameras (on real photos: person AP50 ≈ 0.03); for real data pull a COCO model once — "
    "hcviz models pull yolox-nano — and --detector auto (the default) takes it; or plug in your own: "
    "--detector onnx:PATH (YOLOX, Ultralytics YOLO, RT-DETR exports)"
)


@dataclass(frozen=True)
class DetectorChoice:
    """The detector a run uses and why."""

    spec: str
    """Concrete: ``builtin``, a pulled model's ``NAME`` or ``onnx:PATH``."""
    requested: str
    """As given (``auto`` by default)."""
    reason: str
    notice: str | None = None
    """Said once to the user (the built-in model on data that is not the simulator's)."""

    def line(self) -> str:
        """``detector: yolox-nano (auto: …)`` — printed by the commands that run perception."""
        how = f"{self.requested}: {self.reason}" if self.requested != self.spec else self.reason
        return f"detector: {self.spec} ({how})"

    def to_dict(self) -> dict[str, str]:
        return {"spec": self.spec, "requested": self.requested, "reason": self.reason}


def choose_detector(
    spec: str, recording: str | os.PathLike[str] | None = None, *, simulated: bool | None = None
) -> DetectorChoice:
    """The detector ``spec`` means for ``recording`` (a path, a URL or None). ``simulated``
    overrides what the recording says (photos: False)."""
    if spec != AUTO:
        notice = None
        if spec == BUILTIN and recording is not None and not _simulated(recording, simulated):
            notice = BUILTIN_ON_REAL_NOTICE
        return DetectorChoice(spec, spec, "as asked", notice)
    if _simulated(recording, simulated):
        return DetectorChoice(BUILTIN, AUTO, "a recording of hcviz's simulator")
    from hcviz.perception.detector.models import best_pulled

    best = best_pulled()
    if best is not None:
        return DetectorChoice(best.name, AUTO, "real data: the best pulled COCO model")
    return DetectorChoice(
        BUILTIN, AUTO, "real data, but no COCO model is pulled (hcviz models pull yolox-nano)",
        BUILTIN_ON_REAL_NOTICE,
    )  # fmt: skip


def _simulated(recording: str | os.PathLike[str] | None, simulated: bool | None) -> bool:
    if simulated is not None:
        return simulated
    if recording is None:
        return False
    from hcviz.recording.provenance import written_by_simulator

    return written_by_simulator(recording)
