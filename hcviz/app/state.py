"""The app's state: pure Python, no viser.

One :class:`AppState` is shared by every browser connected to the app; the GUI callbacks only call
its methods (cheap: they change state and return) and the layers and panels listen to its events
(:meth:`AppState.on`, :data:`hcviz.app.events.EVENTS`). It is a façade over one part per concern,
each in its own module; every method below forwards to the part that owns it:

=========================  ===========================================================
part (module)              owns
=========================  ===========================================================
``events``                 listeners and the user-facing messages
``timeline``               the sweep index, the window, the current sweep, play
``processing``             the detector, perception's thread, progress, processed sweeps
``parameters``             the current parameters, presets, parameter files
``annotation``             the reference regions drawn, the selection, the score set
``view``                   the layers switched on, the clouds' clip height
``recompute``              the analyser, the recompute worker, the last analysis
``exports``                regions GeoJSON, viewpoints, summary, the export folder
=========================  ===========================================================

The heavy work runs in background threads (perception, the recompute worker, play); listeners are
called from whichever thread changed the state and must be thread-safe (viser's handles are).
"""

from __future__ import annotations

import threading
from pathlib import Path
from typing import Any, Generic, TypeVar, overload

from hcviz.analysis.analyser import Analyser
from hcviz.analysis.truth_references import TruthReference, read_truth_references
from hcviz.analysis.viewpoints import ViewpointResult
from hcviz.app.annotation import Annotation
from hcviz.app.controls import LAYERS
from hcviz.app.events import Events, Listener
from hcviz.app.exports import Exports
from hcviz.app.parameters import ParameterState
from hcviz.app.paramfiles import ParamFolder
from hcviz.app.processing import Processing, Progress
from hcviz.app.recompute import AppAnalysis, RecomputeWorker, Selection
from hcviz.app.references import ReferenceBook, RefRegion, reference_path
from hcviz.app.sources import DataSource
from hcviz.app.timeline import Timeline
from hcviz.app.view import ViewSettings
from hcviz.errors import HcvizError
from hcviz.params import Params
from hcviz.perception.detector.choice import DetectorChoice

T = TypeVar("T")


class Forward(Generic[T]):
    """An attribute of :class:`AppState` that is the same-named attribute of one of its parts
    (read-only unless ``writable``)."""

    def __init__(self, part: str, *, writable: bool = False) -> None:
        self.part = part
        self.writable = writable
        self.name = ""

    def __set_name__(self, owner: type, name: str) -> None:
        self.name = name

    @overload
    def __get__(self, obj: None, objtype: type | None = None) -> Forward[T]: ...
    @overload
    def __get__(self, obj: object, objtype: type | None = None) -> T: ...
    def __get__(self, obj: object | None, objtype: type | None = None) -> T | Forward[T]:
        if obj is None:
            return self
        value: T = getattr(getattr(obj, self.part), self.name)
        return value

    def __set__(self, obj: object, value: T) -> None:
        if not self.writable:
            raise AttributeError(f"AppState.{self.name} is read-only (its part {self.part[1:]} owns it)")
        setattr(getattr(obj, self.part), self.name, value)


class AppState:
    """Shared state of the app (one per server, all clients)."""

    def __init__(
        self,
        source: DataSource,
        params: Params | None = None,
        *,
        reference_file: Path | None = None,
        paper_n: int = 16,
        params_dir: Path | None = None,
    ) -> None:
        self.source = source
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self._events = Events(self._lock)
        ev, lock = self._events, self._lock
        if params_dir is None:
            params_dir = source.recording.parent if source.recording is not None else Path.cwd()
        changed = self.request_recompute
        self._parameters = ParameterState(
            params or Params(), ParamFolder(params_dir), source.recording, ev, lock, changed
        )
        self._timeline = Timeline(source, ev, lock, changed, self._stop, paper_n=paper_n)
        self._processing = Processing(
            source, self._parameters, self._timeline, ev, lock, changed, self.wait_idle, self.add_sweep
        )
        truth: list[TruthReference] = []
        truth_problem = None
        if source.recording is not None:
            try:
                truth = read_truth_references(source.recording) or []
            except HcvizError as exc:
                truth_problem = f"{exc}; no truth references"
        if reference_file is None and source.recording is not None:
            reference_file = reference_path(source.recording)
        book = ReferenceBook(reference_file)
        self._annotation = Annotation(book, truth, ev, lock, changed)
        self._view = ViewSettings(
            {name: default for name, _, default in LAYERS if name != "truth" or truth}, ev, lock
        )
        ev.messages.extend(("warning", p) for p in book.problems)
        if truth_problem:
            ev.messages.append(("warning", truth_problem))
        self._recompute = RecomputeWorker(
            ev, lock, self._stop, self._selection, source.open_store, self._walls_map, self.refresh_reference
        )
        self._exports = Exports(
            source,
            self._timeline,
            lambda: self._parameters.params,
            lambda: self.analysis or self.recompute_now(),
        )

    # -- what crosses the parts -------------------------------------------------------------------

    def on(self, event: str, fn: Listener) -> Listener:
        return self._events.on(event, fn)

    def notify(self, level: str, text: str) -> None:
        self._events.notify(level, text)

    messages: Forward[list[tuple[str, str]]] = Forward("_events")

    def start(self, *, process: bool = True) -> None:
        """Start the recompute worker and (optionally) perception in the background."""
        self._processing.load_processed()
        self._processing.detector_notice()
        self._recompute.start()
        self.request_recompute()
        if process:
            self._processing.start_processing()

    def stop(self) -> None:
        self._stop.set()
        self._timeline.playing = False
        self._processing.stop()
        self._recompute.stop()
        self._timeline.stop()

    def add_sweep(self, info: Any) -> None:
        """A sweep a live source found complete: the index, the time range and the progress' total
        grow; the newest sweep becomes the current one when the current one was the newest."""
        was_newest = self._timeline.add_sweep(info)
        if was_newest is None:
            return
        self._processing.grow_total(len(self._timeline.index))
        if was_newest:
            self._timeline.set_current_sweep(int(self._timeline.index[-1].sweep_id))
        self.request_recompute()

    def selected_sweep_ids(self) -> list[int]:
        """The processed sweeps the reasoning uses."""
        with self._lock:
            return [i for i in self._timeline.window_sweep_ids() if i in self._processing.processed]

    def _selection(self) -> Selection:
        with self._lock:
            return Selection(
                self._parameters.params,
                self.selected_sweep_ids(),
                self._processing.store_version,
                self._annotation.reference_polygons(),
                self._annotation.reference_kinds(),
            )

    def _walls_map(self) -> Any:
        """The source's occupancy map for ``reasoning.clip_walls`` (None without one)."""
        try:
            return self.source.read_map()
        except (HcvizError, OSError, ValueError):
            return None

    # -- processing (hcviz.app.processing) --------------------------------------------------------

    progress: Forward[Progress] = Forward("_processing")
    processed: Forward[set[int]] = Forward("_processing")
    detector_requested: Forward[str] = Forward("_processing")
    detector_choice: Forward[DetectorChoice] = Forward("_processing")
    live_status: Forward[Any] = Forward("_processing")
    perception_in_process: Forward[bool] = Forward("_processing", writable=True)

    def detector_options(self) -> list[str]:
        return self._processing.detector_options()

    def set_detector(self, spec: str) -> None:
        self._processing.set_detector(spec)

    def _load_processed(self) -> None:
        self._processing.load_processed()

    def wait_until_processed(self, timeout: float | None = None) -> bool:
        return self._processing.wait_until_processed(timeout)

    # -- time (hcviz.app.timeline) ----------------------------------------------------------------

    index: Forward[list[Any]] = Forward("_timeline")
    t_start: Forward[float] = Forward("_timeline")
    t_end: Forward[float] = Forward("_timeline")
    window: Forward[tuple[float, float]] = Forward("_timeline")
    preset: Forward[str] = Forward("_timeline")
    sweep_filter: Forward[tuple[str | None, str | None]] = Forward("_timeline")
    current_sweep: Forward[int | None] = Forward("_timeline")
    paper_n: Forward[int] = Forward("_timeline")
    playing: Forward[bool] = Forward("_timeline")
    play_step_days: Forward[float] = Forward("_timeline", writable=True)
    play_interval_s: Forward[float] = Forward("_timeline", writable=True)

    def days(self) -> float:
        return self._timeline.days()

    def sweep_info(self, sweep_id: int) -> Any:
        return self._timeline.sweep_info(sweep_id)

    def window_sweep_ids(self) -> list[int]:
        return self._timeline.window_sweep_ids()

    def set_sweep_filter(self, robot: str | None = None, recording: str | None = None) -> None:
        self._timeline.set_sweep_filter(robot, recording)

    def set_window_days(self, d0: float, d1: float) -> None:
        self._timeline.set_window_days(d0, d1)

    def apply_preset(self, preset: str, days: float | None = None) -> None:
        self._timeline.apply_preset(preset, days)

    def set_current_sweep(self, sweep_id: int) -> None:
        self._timeline.set_current_sweep(sweep_id)

    def play(self) -> None:
        self._timeline.play()

    def pause(self) -> None:
        self._timeline.pause()

    # -- parameters (hcviz.app.parameters) --------------------------------------------------------

    params: Forward[Params] = Forward("_parameters", writable=True)
    param_folder: Forward[ParamFolder] = Forward("_parameters")

    def set_param(self, key: str, value: Any) -> None:
        self._parameters.set_param(key, value)

    def set_params(self, params: Params) -> None:
        self._parameters.set_params(params)

    def reset_params(self) -> None:
        self._parameters.reset_params()

    def set_preset(self, name: str) -> None:
        self._parameters.set_preset(name)

    def save_params(self, name: str) -> Path:
        return self._parameters.save_params(name)

    def load_params(self, name: str) -> None:
        self._parameters.load_params(name)

    def load_params_bytes(self, content: bytes, source: str) -> None:
        self._parameters.load_params_bytes(content, source)

    def params_name(self) -> str:
        return self._parameters.params_name()

    # -- annotation (hcviz.app.annotation) --------------------------------------------------------

    book: Forward[ReferenceBook] = Forward("_annotation")
    truth_references: Forward[list[TruthReference]] = Forward("_annotation")
    draft: Forward[list[tuple[float, float]]] = Forward("_annotation")
    draft_label: Forward[str] = Forward("_annotation", writable=True)
    selected: Forward[str | None] = Forward("_annotation")
    score_set: Forward[str] = Forward("_annotation")

    def add_draft_point(self, x: float, y: float) -> None:
        self._annotation.add_draft_point(x, y)

    def undo_draft_point(self) -> None:
        self._annotation.undo_draft_point()

    def cancel_draft(self) -> None:
        self._annotation.cancel_draft()

    def finish_draft(self, label: str | None = None) -> RefRegion | None:
        return self._annotation.finish_draft(label)

    def select_reference(self, rid: str | None) -> None:
        self._annotation.select_reference(rid)

    def select_at(self, x: float, y: float) -> str | None:
        return self._annotation.select_at(x, y)

    def rename_reference(self, rid: str, label: str) -> None:
        self._annotation.rename_reference(rid, label)

    def delete_reference(self, rid: str) -> None:
        self._annotation.delete_reference(rid)

    def move_vertex(self, rid: str, index: int, x: float, y: float) -> bool:
        return self._annotation.move_vertex(rid, index, x, y)

    def import_reference(
        self, data: bytes | str | dict[str, Any], *, replace: bool = False, source: str = "upload"
    ) -> int:
        return self._annotation.import_reference(data, replace=replace, source=source)

    def export_reference(self) -> dict[str, Any]:
        return self._annotation.export_reference()

    def refresh_reference(self) -> bool:
        return self._annotation.refresh_reference()

    def set_score_set(self, which: str) -> None:
        self._annotation.set_score_set(which)

    def correct_label(self, rid: str, kind: str) -> RefRegion | None:
        """Save the true ``kind`` of final region ``rid`` of the current analysis with the reference
        regions (:meth:`hcviz.app.annotation.Annotation.correct_label`): on the user's reference
        region it covers (its match in the region scores, when scoring against them), else as a new
        reference region with the region's outline. None when refused (a warning says why)."""
        a = self.analysis
        regions = [] if a is None else list(a.reasoning.regions)
        idx = next((i for i, r in enumerate(regions) if str(r.id) == rid), None)
        if a is None or idx is None:
            self._events.notify("warning", f"label correction not saved: no final region {rid}")
            return None
        covers = None
        score = a.analysis.score
        if self._annotation.score_set == "mine" and score is not None:
            mine = [r for r in self.book.snapshot() if len(r.coords) >= 3]
            hit = [ref for g, ref, _iou in score.matches if g == idx and ref < len(mine)]
            covers = mine[hit[0]].id if hit else None
        poly = regions[idx].polygon
        coords = [(float(x), float(y)) for x, y in poly.exterior.coords][:-1]
        holes = [[(float(x), float(y)) for x, y in h.coords][:-1] for h in poly.interiors]
        saved = self._annotation.correct_label(coords, kind, covers, rid, holes)
        if saved is not None and self._annotation.score_set == "truth":
            self._events.notify(
                "info",
                "scoring against the truth's reference regions: score against yours to score corrections",
            )
        return saved

    # -- view settings (hcviz.app.view) -----------------------------------------------------------

    layers: Forward[dict[str, bool]] = Forward("_view")
    clip_height: Forward[float] = Forward("_view")
    clip_auto: Forward[bool] = Forward("_view")
    ceiling: Forward[float | None] = Forward("_view")

    def set_layer(self, name: str, visible: bool) -> None:
        self._view.set_layer(name, visible)

    def set_clip_height(self, height: float) -> None:
        self._view.set_clip_height(height)

    def clip_under_ceiling(self) -> None:
        self._view.clip_under_ceiling()

    def note_ceiling(self, ceiling: float | None) -> None:
        self._view.note_ceiling(ceiling)

    # -- recompute (hcviz.app.recompute) ----------------------------------------------------------

    analysis: Forward[AppAnalysis | None] = Forward("_recompute")
    analyser: Forward[Analyser] = Forward("_recompute")
    recompute_errors: Forward[list[str]] = Forward("_recompute")

    def request_recompute(self) -> None:
        self._recompute.request_recompute()

    def wait_idle(self, timeout: float | None = None) -> bool:
        return self._recompute.wait_idle(timeout)

    def recompute_now(self) -> AppAnalysis:
        return self._recompute.recompute_now()

    # -- export (hcviz.app.exports) ---------------------------------------------------------------

    def export_dir(self) -> Path:
        return self._exports.export_dir()

    def regions_geojson(self) -> dict[str, Any]:
        return self._exports.regions_geojson()

    def viewpoints(self, a: AppAnalysis | None = None) -> ViewpointResult | None:
        return self._exports.viewpoints(a)

    def summary(self) -> dict[str, Any]:
        return self._exports.summary()

    def export_files(self) -> dict[str, Path]:
        return self._exports.export_files()
