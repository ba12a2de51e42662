"""Per-sweep perception: tabletop candidates, chair and person detections lifted to the map frame.

All chair detections of a sweep are stored (no τd de-duplication here: reasoning de-duplicates at
query time with ``hcviz.reasoning.dedupe_chairs``, so a τd slider works without re-running
perception). Each lifted detection stores its 3D verification numbers in ``meta["verify"]``
(:func:`hcviz.perception.verify.measure_detection`); the verification thresholds are applied at
reasoning time (:func:`hcviz.perception.relabel.apply_verification`), so they re-filter without
re-running perception either. Bad frames (no depth, non-finite pose, wrong image size) and boxes that cannot be
lifted (image border, depth hole) give warnings; the rest of the sweep is processed.
"""

from __future__ import annotations

import time
from collections import defaultdict
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import cast

import numpy as np

from hcviz.blas import one_blas_thread
from hcviz.observations import Kind, Observation
from hcviz.params import PerceptionParams
from hcviz.perception.detector.base import Detection, Detector, detect_batch
from hcviz.perception.lifting import lift_box_explain
from hcviz.perception.tabletops import extract_tabletop_candidates
from hcviz.perception.verify import measure_detection, rounded
from hcviz.recording.types import Frame, Sweep

DETECTED_KINDS = ("chair", "person")
OBJECT_MAX_TOP = 2.5
"""An office object whose lifted points reach above this (m) is not one on a table or the floor."""
WALL_ABOVE_FILL = 0.5
"""An office object whose box is a vertical plane that goes on above the box is a wall (or a
picture on one), not an object."""


def office_object_problem(stats: dict[str, float], min_points: int) -> str:
    """Why a lifted office-object detection is not one ('' when it is): too few points, not on
    or above the floor, or a flat wall (:func:`~hcviz.perception.verify.measure_detection` numbers)."""
    n = stats.get("n", 0.0)
    if not n >= min_points:
        return "too few points"
    bottom, top = stats.get("bottom", float("nan")), stats.get("top", float("nan"))
    if not (bottom >= -0.1 and top <= OBJECT_MAX_TOP):
        return "not on or above the floor"
    planar = stats.get("plane_rms", float("nan")) <= 0.02 and stats.get("plane_tilt_deg", 90.0) <= 15.0
    if planar and stats.get("above_fill", 0.0) > WALL_ABOVE_FILL:
        return "a flat wall"
    return ""


@dataclass
class SweepResult:
    """What perception made of one sweep."""

    observations: list[Observation]
    coverage_cells: np.ndarray
    """(K, 2) int32 observed-floor cells (0.2 m) of the sweep, for the density map's mask."""
    warnings: list[str] = field(default_factory=list)
    """Perception's own warnings (bad frames, boxes not lifted); the reader's stay in ``Sweep.warnings``."""
    timings: dict[str, float] = field(default_factory=dict)


class NullDetector:
    """A detector that finds nothing (tabletops-only perception)."""

    classes: tuple[str, ...] = ()

    def detect(self, rgb: np.ndarray, depth: np.ndarray | None = None) -> list[Detection]:
        return []


def _polygon_area(p: np.ndarray) -> float:
    x, y = p[:, 0], p[:, 1]
    return float(0.5 * abs(np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y)))


class SweepPerception:
    """Runs perception on sweeps. ``detector=None`` loads the detector of ``params.detector`` (the
    shipped one by default) at first use."""

    def __init__(
        self,
        params: PerceptionParams | None = None,
        detector: Detector | None = None,
        *,
        reference: bool = False,
    ) -> None:
        self.params = params if params is not None else PerceptionParams()
        self.detector = detector
        self.reference = reference
        """The code path before issue 26 (the benchmark's baseline): stages one after the other and
        Open3D's voxel grid on the whole cloud. The default runs the detector and the lifting in a
        thread beside the tabletop stage (torch, numpy and most of Open3D release the GIL) and
        gives the same observations."""

    def _detector(self) -> Detector:
        if self.detector is None:
            from hcviz.perception.detector.plugins import load_detector_for

            self.detector = load_detector_for(self.params)  # builtin or onnx:PATH (params.detector)
        return self.detector

    def _check_frame(self, f: Frame) -> str | None:
        if not np.all(np.isfinite(f.T_map_camera)):
            return f"frame {f.index}: camera pose is not finite; frame skipped"
        if f.depth is None or f.depth.ndim != 2 or f.depth.shape != (f.intrinsics.height, f.intrinsics.width):
            shape = None if f.depth is None else f.depth.shape
            return f"frame {f.index}: depth {shape} does not match the camera; frame skipped"
        if f.color is None or f.color.ndim != 3 or f.color.shape[2] != 3:
            return f"frame {f.index}: colour image is not (H, W, 3); frame skipped"
        with np.errstate(invalid="ignore"):
            if not np.any(np.isfinite(f.depth) & (f.depth > 0)):
                return f"frame {f.index}: all depth missing; frame skipped"
        return None

    def process(self, sweep: Sweep) -> SweepResult:
        """Tabletop candidates, lifted chair and person detections and the observed floor of a sweep."""
        if self.reference:  # the code path before issue 26: BLAS on every core
            return self._process(sweep)
        with one_blas_thread():  # small products: threads only cost (hcviz.blas)
            return self._process(sweep)

    def _process(self, sweep: Sweep) -> SweepResult:
        p = self.params
        t_all = time.perf_counter()
        warnings: list[str] = []
        frames: list[Frame] = []
        for f in sweep.frames:
            why = self._check_frame(f)
            if why:
                warnings.append(why)
            else:
                frames.append(f)
        if not frames:
            warnings.append("no usable frames")
        tm: dict[str, float] = {}
        sub = Sweep(sweep.sweep_id, sweep.waypoint, sweep.start_ns, sweep.end_ns, frames, sweep.pattern)
        detector = self._detector() if frames else None
        detector_warnings: list[str] = []
        stage: dict[str, float] = {}

        def detect() -> list[list[Detection]]:
            t = time.perf_counter()
            out: list[list[Detection]] = []
            if detector is not None and frames:
                try:
                    out = detect_batch(detector, [f.color for f in frames], [f.depth for f in frames])
                except Exception as exc:  # noqa: BLE001 - a plug-in detector must not stop the pipeline
                    detector_warnings.append(f"detector failed ({type(exc).__name__}: {exc})")
                    out = [[] for _ in frames]
            stage["detector"] = time.perf_counter() - t
            return out

        def detect_and_lift() -> tuple[list[Observation], dict[str, list[int]], int]:
            dets = detect()
            t = time.perf_counter()
            lifted = self._lift(sweep, frames, dets)
            stage["lifting"] = time.perf_counter() - t
            return lifted

        t0 = time.perf_counter()
        if self.reference:
            obs, cells = extract_tabletop_candidates(sub, p, tm, reference=True)
            stage["tabletops"] = time.perf_counter() - t0
            det_obs, dropped, n_det = detect_and_lift()
        else:  # detection and lifting in a thread beside the tabletop stage
            with ThreadPoolExecutor(max_workers=1, thread_name_prefix="hcviz-detector") as pool:
                pending = pool.submit(detect_and_lift)
                obs, cells = extract_tabletop_candidates(sub, p, tm)
                stage["tabletops"] = time.perf_counter() - t0
                det_obs, dropped, n_det = pending.result()
        warnings.extend(detector_warnings)
        obs.extend(det_obs)
        for why, idx in dropped.items():
            warnings.append(f"{len(idx)} {why} (frames {sorted(set(idx))})")
        t2 = time.perf_counter()
        timings = {
            "tabletops": stage["tabletops"],
            "detector": stage["detector"],
            "lifting": stage["lifting"],
            "tabletops_and_detector": t2 - t0,
            "total": time.perf_counter() - t_all,
            "frames": float(len(frames)),
            "detections": float(n_det),
            **{f"tabletops_{k}": v for k, v in tm.items()},
        }
        return SweepResult(observations=obs, coverage_cells=cells, warnings=warnings, timings=timings)

    def _lift(
        self, sweep: Sweep, frames: list[Frame], dets: list[list[Detection]]
    ) -> tuple[list[Observation], dict[str, list[int]], int]:
        """The detections lifted to the map frame and measured: their observations, the dropped
        ones by reason (frame indices) and the number of detections considered."""
        p = self.params
        obs: list[Observation] = []
        dropped: dict[str, list[int]] = defaultdict(list)
        n_det = 0
        from hcviz.perception.detector.onnx import OFFICE_KINDS

        for f, fd in zip(frames, dets):
            for d in fd:
                is_object = d.kind in OFFICE_KINDS
                if (d.kind not in DETECTED_KINDS and not is_object) or d.score < p.detector_score_threshold:
                    continue
                n_det += 1
                lifted, why = lift_box_explain(d.box, f.depth, f.intrinsics, f.T_map_camera, d.kind, p)
                if lifted is None:
                    dropped[f"{d.kind} box not lifted: {why}"].append(f.index)
                    continue
                c = lifted.centroid
                stats = measure_detection(
                    d.box, f.depth, f.intrinsics, f.T_map_camera, d.kind, range_m=lifted.range_m
                )
                if is_object:  # verified here (the paper's method does not use them)
                    problem = office_object_problem(stats, p.lift_min_points)
                    if problem:
                        dropped[f"{d.kind} not kept: {problem}"].append(f.index)
                        continue
                obs.append(
                    Observation(
                        kind=cast(Kind, d.kind),  # DETECTED_KINDS or OFFICE_KINDS, checked above
                        sweep_id=sweep.sweep_id,
                        waypoint=sweep.waypoint,
                        t=f.stamp_ns * 1e-9,
                        x=float(c[0]),
                        y=float(c[1]),
                        z=float(c[2]),
                        score=float(d.score),
                        polygon=np.asarray(lifted.footprint, np.float64),
                        area=_polygon_area(lifted.footprint),
                        n_points=lifted.n_points,
                        meta={
                            "frame": f.index,
                            "box": [round(float(v), 1) for v in d.box],
                            "range_m": round(lifted.range_m, 3),
                            "verify": rounded(stats),
                        },
                    )
                )
        return obs, dropped, n_det
