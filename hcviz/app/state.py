"""The app's state: pure Python, no viser.

One :class:`AppState` is shared by every browser connected to the app. It holds the parameters,
the time window, the current sweep, the reference regions the user draws and the last analysis;
the GUI callbacks only call its methods (cheap: they change state and return). The heavy work
runs in background threads:

* the *perception* thread runs ``hcviz.workflows.process.process_recording`` over the recording and
  reports each committed sweep;
* the *recompute* worker asks the one :class:`~hcviz.analysis.analyser.Analyser` for the
  analysis of the latest state (reasoning + density + scoring, each stage cached by its inputs).
  Requests coalesce: a burst of slider changes costs one recompute with the newest values, never
  a queue.

Listeners (the viser layers and panels) subscribe with :meth:`AppState.on` and are called from
whichever thread changed the state; they must be thread-safe (viser's handles are).
"""

from __future__ import annotations

import copy
import dataclasses
import logging
import threading
import time
import traceback
import uuid
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from shapely.geometry import Point

from hcviz.analysis.analyser import Analyser, Analysis
from hcviz.analysis.geojson import loads_geojson, one_line, reasoning_to_geojson, references_to_geojson
from hcviz.analysis.truth_references import TruthReference, read_truth_references

# The controls and the data sources live in hcviz.app.controls and hcviz.app.sources; the names
# below stay importable from here ("X as X" re-exports them) for tests and scripts.
from hcviz.app.controls import LAYERS as LAYERS
from hcviz.app.controls import PARAM_SPECS as PARAM_SPECS
from hcviz.app.controls import SPEC_BY_KEY as SPEC_BY_KEY
from hcviz.app.controls import ParamSpec as ParamSpec
from hcviz.app.controls import get_param as get_param
from hcviz.app.controls import with_param as with_param
from hcviz.app.paramfiles import ParamFolder, params_from_bytes
from hcviz.app.references import (  # re-exported: tests import them from here
    ReferenceBook,
    RefRegion,
    reference_path,
    regions_from_geojson,
)
from hcviz.app.sources import DataSource as DataSource
from hcviz.app.sources import RecordingSource as RecordingSource
from hcviz.app.view import CLIP_MAX, CLIP_MIN, DEFAULT_CLIP_HEIGHT, clip_for_ceiling
from hcviz.errors import GeoJSONError, HcvizError
from hcviz.io_util import atomic_write_text, dumps_json
from hcviz.memory.store import Store
from hcviz.observations import ObservationBatch
from hcviz.params import Params, perception_hash

log = logging.getLogger("hcviz.app")

DAY = 86400.0

# ----------------------------------------------------------------------------------------------
# Analysis of the current selection


@dataclass
class AppAnalysis:
    """What the scene and the metrics show, from one recompute."""

    version: int
    params: Params
    sweep_ids: list[int]
    analysis: Analysis
    """The analyser's :class:`~hcviz.analysis.analyser.Analysis` (reasoning, density, peaks,
    peak_classes, score, summary)."""
    batch: ObservationBatch
    """The window's observations, rejected detections relabelled ``<kind>_rejected``."""
    seconds: float
    stats: dict[str, float] = field(default_factory=dict)
    reject_codes: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    """Per row of ``batch``: the verification's reason code (``hcviz.perception.verify.REASONS``; 0 kept)."""

    @property
    def reasoning(self) -> Any:
        return self.analysis.reasoning

    @property
    def summary(self) -> dict[str, Any]:
        return self.analysis.summary

    @property
    def n_regions(self) -> int:
        return len(self.analysis.reasoning.regions)

    @property
    def n_expanded(self) -> int:
        return int(sum(1 for r in self.analysis.reasoning.regions if getattr(r, "expanded", False)))


@dataclass
class Progress:
    """Perception progress over the recording."""

    done: int = 0
    total: int = 0
    running: bool = False
    finished: bool = False
    error: str | None = None
    started: float = 0.0
    seq: int = 0
    """Increases with every change (listeners drop snapshots older than one they showed)."""

    @property
    def fraction(self) -> float:
        return self.done / self.total if self.total else 1.0


Listener = Callable[..., None]


class AppState:
    """Shared state of the app (one per server, all clients)."""

    EVENTS = (
        "params",
        "window",
        "sweep",
        "progress",
        "analysis",
        "reference",
        "draft",
        "selection",
        "layers",
        "message",
        "play",
        "clip",
        "scoring",
        "index",
        "live",
        "filter",
    )
    SCORE_SETS = ("mine", "truth")
    """What the regions are scored against: the user's reference regions (the reference book) or
    the truth file's reference regions (a simulated recording)."""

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
        self.defaults = Params()
        if params_dir is None:
            params_dir = source.recording.parent if source.recording is not None else Path.cwd()
        self.param_folder = ParamFolder(params_dir)
        """The only folder the app reads and writes parameter files in (by name)."""
        self.params = params or Params()
        self.detector_requested = self.params.perception.detector
        """The detector as asked (``auto`` by default); :attr:`detector_choice` is what runs."""
        self.params, self.detector_choice = self._choose_detector(self.detector_requested)
        self.index = sorted(source.sweep_index(), key=lambda s: (s.start_ns, s.sweep_id))
        self._by_id = {int(s.sweep_id): s for s in self.index}
        if self.index:
            self.t_start = self.index[0].start_ns * 1e-9
            self.t_end = max(s.end_ns for s in self.index) * 1e-9
        else:
            self.t_start = self.t_end = 0.0
        self.paper_n = paper_n
        self._paper_ids: list[int] | None = None
        self.window: tuple[float, float] = (self.t_start, self.t_end)
        self.preset = "everything"
        self.sweep_filter: tuple[str | None, str | None] = (None, None)
        """(robot, recording) the selection is restricted to (None: all) — a floor of a shared
        memory (:class:`hcviz.app.floor_source.FloorSource`) has several."""
        newest = -1 if getattr(source, "live", False) else 0  # a live recording opens on its newest sweep
        self.current_sweep: int | None = int(self.index[newest].sweep_id) if self.index else None
        self.truth_references: list[TruthReference] = []
        """The reference regions of the truth file beside the recording (none for a real one)."""
        truth_problem = None
        if source.recording is not None:
            try:
                self.truth_references = read_truth_references(source.recording) or []
            except HcvizError as exc:
                truth_problem = f"{exc}; no truth references"
        self.score_set = "mine"
        """One of :attr:`SCORE_SETS`."""
        self.clip_height = DEFAULT_CLIP_HEIGHT
        """Clouds are drawn without their points above this (m); a view setting (hcviz.app.view)."""
        self.clip_auto = True
        """The clip follows the measured ceiling until the user sets it."""
        self.ceiling: float | None = None
        """The ceiling height measured in the current sweep's cloud (the last one seen), or None."""
        self.layers = {
            name: default for name, _, default in LAYERS if name != "truth" or self.truth_references
        }
        self.processed: set[int] = set()
        self.progress = Progress(total=len(self.index))
        if reference_file is None and source.recording is not None:
            reference_file = reference_path(source.recording)
        self.book = ReferenceBook(reference_file)
        self.draft: list[tuple[float, float]] = []
        self.draft_label = ""
        self.selected: str | None = None
        self.messages: list[tuple[str, str]] = [("warning", p) for p in self.book.problems]
        if truth_problem:
            self.messages.append(("warning", truth_problem))
        self.analysis: AppAnalysis | None = None
        self.playing = False
        self.play_step_days = max(self.days() / 30.0, 1.0 / 24.0)
        """Play grows the window by this much per tick (a month: a day per tick)."""
        self.play_interval_s = 0.75

        self._lock = threading.RLock()
        self._vp_lock = threading.Lock()
        self._vp_cache: tuple[Any, Any] | None = None
        self._robot_xy: np.ndarray | None = None
        self._listeners: dict[str, list[Listener]] = {e: [] for e in self.EVENTS}
        self._cond = threading.Condition()
        self._dirty = False
        self._busy = False
        self._version = 0
        self._store_version = 0
        self._stop = threading.Event()
        self._run_stop = threading.Event()
        """Stops one perception run (a detector switch); :attr:`_stop` stops the whole app."""
        self.perception_in_process = False
        """True: perception of a recording runs in a process of its own (never holding the page's
        GIL, :mod:`hcviz.app.perception_process`, through the source's ``in_process``). False (the
        default): in a thread here, as before. Not the default yet: under heavy load one run of the
        app's detector-switch test saw SQLite report "database disk image is malformed" when the
        app opened the store right after the child had written it (not reproduced, not explained);
        until that is understood the process path is opt-in and measured beside the thread."""
        self._worker: threading.Thread | None = None
        self._perception: threading.Thread | None = None
        self._player: threading.Thread | None = None
        self._store: Store | None = None
        self._store_thread: int | None = None
        self.analyser = Analyser()
        """The one analysis of the current selection (:mod:`hcviz.analysis.analyser`), fed the
        worker's store and the current parameters; its stage caches make a slider move cheap."""
        self.recompute_errors: list[str] = []
        self.live_status: Any = None
        """A live source's last :class:`~hcviz.workflows.follow.FollowStatus` (None: not live)."""

    # -- events ---------------------------------------------------------------------------------

    def on(self, event: str, fn: Listener) -> Listener:
        """Call ``fn(*args)`` whenever ``event`` happens (see :attr:`EVENTS`)."""
        if event not in self._listeners:
            raise ValueError(f"unknown event {event!r}")
        self._listeners[event].append(fn)
        return fn

    def _emit(self, event: str, *args: Any) -> None:
        for fn in list(self._listeners[event]):
            try:
                fn(*args)
            except Exception:  # a broken listener must not break the state
                log.exception("listener for %s failed", event)

    def _emit_progress(self) -> None:
        with self._lock:
            self.progress.seq += 1
            snap = dataclasses.replace(self.progress)
        self._emit("progress", snap)

    def notify(self, level: str, text: str) -> None:
        """Record a user-facing message (shown as a notification in every browser)."""
        (log.warning if level in ("warning", "error") else log.info)(text)
        with self._lock:
            self.messages.append((level, text))
        self._emit("message", level, text)

    # -- lifecycle ------------------------------------------------------------------------------

    def start(self, *, process: bool = True) -> None:
        """Start the recompute worker and (optionally) perception in the background."""
        self._load_processed()
        self._detector_notice()
        if self._worker is None:
            self._worker = threading.Thread(target=self._work_loop, name="hcviz-recompute", daemon=True)
            self._worker.start()
        self.request_recompute()
        if process:
            self.start_processing()

    def _detector_notice(self) -> None:
        """Say once (a notification) when the built-in detector runs on a recording that is not
        from hcviz's simulator: it is trained on simulated offices; how to plug in a real one."""
        notice = self.detector_choice.notice
        if notice and not any(text == notice for _, text in self.messages):
            self.notify("warning", notice)

    def _choose_detector(self, spec: str) -> tuple[Params, Any]:
        """The parameters with ``spec`` made concrete for this source (``auto``: the built-in
        model for the simulator's recordings, else the best pulled COCO model) and the choice."""
        from hcviz.workflows.process import choose_detector_for

        src: Any = self.source
        decide_from = getattr(src, "path", None) or src.recording
        base = dataclasses.replace(
            self.params, perception=dataclasses.replace(self.params.perception, detector=spec)
        )
        return choose_detector_for(base, decide_from, simulated=getattr(src, "simulated", None))

    def detector_options(self) -> list[str]:
        """What the detector dropdown offers: ``auto``, ``builtin`` and every pulled model."""
        from hcviz.perception.detector.models import pulled_models

        names = ["auto", "builtin", *(m.name for m in pulled_models())]
        for extra in (self.detector_requested, self.params.perception.detector):
            if extra not in names:
                names.append(extra)  # an onnx:PATH given on the command line
        return names

    def set_detector(self, spec: str) -> None:
        """Run perception with another detector: the current run stops, the sweeps already stored
        with that detector (or on the shelf from an earlier switch) come back at once, the rest are
        perceived again in the background. A detector that cannot load (not pulled, a changed
        file) is one notification and changes nothing."""
        try:
            params, choice = self._choose_detector(spec)
            perception_hash(params.perception)  # an unpulled model or a changed file: one line
        except HcvizError as exc:
            self.notify("error", str(exc))
            raise
        with self._lock:
            if spec == self.detector_requested and params == self.params:
                return
        self._stop_perception()
        with self._lock:
            self.detector_requested = spec
            self.params, self.detector_choice = params, choice
        self.notify("info", choice.line())
        self._detector_notice()
        self._emit("params", self.params)
        self._load_processed()
        self.start_processing()  # running before the recompute: a waiter sees the switch in progress
        self.request_recompute()

    def _stop_perception(self) -> None:
        """Stop the background perception run (if any) and wait for it to end."""
        t = self._perception
        if t is None or not t.is_alive():
            return
        self._run_stop.set()
        t.join(timeout=60)
        self._run_stop = threading.Event()

    def stop(self) -> None:
        self._stop.set()
        self._run_stop.set()
        self.playing = False
        with self._cond:
            self._cond.notify_all()
        for t in (self._worker, self._perception, self._player):
            if t is not None and t is not threading.current_thread():
                t.join(timeout=10)

    def _load_processed(self) -> None:
        """The sweeps already in the store with the current perception parameters."""
        store = self.source.open_store()
        try:
            done = store.done_sweep_ids(perception_hash(self.params.perception))
        finally:
            store.close()
        with self._lock:
            self.processed = {int(s) for s in done if int(s) in self._by_id}
            self.progress.done = len(self.processed)
            self.progress.finished = self.progress.done >= self.progress.total
            self._store_version += 1
        self._emit_progress()

    def start_processing(self) -> None:
        """Run perception over the recording in a background thread (resumes; instant when done)."""
        with self._lock:
            if self._perception is not None and self._perception.is_alive():
                return
            if self.progress.done >= self.progress.total and not getattr(self.source, "live", False):
                self.progress.finished = True
                self._emit_progress()
                return
            self.progress.running = True
            self.progress.started = time.time()
        self._perception = threading.Thread(target=self._process, name="hcviz-perception", daemon=True)
        self._perception.start()
        self._emit_progress()

    def _process(self) -> None:
        def on_sweep(record: Any, n_done: int, n_total: int) -> None:
            with self._lock:
                self.processed.add(int(record.sweep_id))
                self.progress.done = len(self.processed)
                self.progress.total = max(n_total, len(self.index))
                self._store_version += 1
            self._emit_progress()
            self.request_recompute()

        error = None
        try:
            follow = getattr(self.source, "follow", None)
            if follow is not None:  # a live source: the index grows as sweeps arrive
                report = follow(
                    self.params,
                    on_sweep,
                    self._run_stop,
                    on_index=self.add_sweep,
                    on_status=self.set_live_status,
                )
            else:
                if hasattr(self.source, "in_process"):  # a recording: perception in a process of its own
                    self.source.in_process = self.perception_in_process
                report = self.source.process(self.params, on_sweep, self._run_stop)
            error = getattr(report, "error", None)
        except Exception as exc:  # reported to the user; the app keeps running
            error = str(exc) if isinstance(exc, HcvizError) else f"{type(exc).__name__}: {exc}"
            log.error("perception failed: %s\n%s", error, traceback.format_exc())
        try:  # sweeps restored from the shelf (a detector switched back) never passed on_sweep
            self._load_processed()
        except Exception as exc:  # noqa: BLE001 - the app keeps running
            log.error("reading the processed sweeps failed: %s", exc)
        with self._lock:
            self.progress.running = False
            self.progress.finished = not self._run_stop.is_set()
            self.progress.error = error
            self._store_version += 1
        if error:
            self.notify("error", f"perception stopped: {error}")
        self._emit_progress()
        self.request_recompute()

    def wait_until_processed(self, timeout: float | None = None) -> bool:
        """Block until perception finished and the analysis covers it; False on timeout."""
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            with self._lock:
                done = not self.progress.running and (
                    self._perception is None or not self._perception.is_alive()
                )
            if done:
                left = None if deadline is None else max(0.0, deadline - time.monotonic())
                return self.wait_idle(left)
            if deadline is not None and time.monotonic() > deadline:
                return False
            time.sleep(0.05)

    # -- a live source ----------------------------------------------------------------------------

    def add_sweep(self, info: Any) -> None:
        """A sweep a live source found complete: the index and the time range grow; a window that
        showed everything (or reached the end) grows with them, and the newest sweep becomes the
        current one when the current one was the newest."""
        with self._lock:
            sid = int(info.sweep_id)
            if sid in self._by_id:
                return
            empty = not self.index
            was_newest = self.current_sweep is None or self.current_sweep == int(self.index[-1].sweep_id)
            at_end = empty or self.preset == "everything" or self.window[1] >= self.t_end - 1e-6
            self._by_id[sid] = info
            self.index = sorted([*self.index, info], key=lambda s: (s.start_ns, s.sweep_id))
            self.t_start = self.index[0].start_ns * 1e-9
            self.t_end = max(s.end_ns for s in self.index) * 1e-9
            if at_end:
                t0 = self.t_start if empty or self.preset == "everything" else self.window[0]
                self.window = (t0, self.t_end)
            self.progress.total = max(self.progress.total, len(self.index))
            self._paper_ids = None
            self.play_step_days = max(self.days() / 30.0, 1.0 / 24.0)
            newest = int(self.index[-1].sweep_id)
        self._emit("index", list(self.index))
        self._emit("window", self.window, self.preset)
        self._emit_progress()
        if was_newest:
            self.set_current_sweep(newest)
        self.request_recompute()

    def set_live_status(self, status: Any) -> None:
        """A live source's :class:`~hcviz.workflows.follow.FollowStatus` (shown as "live" in the page)."""
        with self._lock:
            self.live_status = status
        self._emit("live", status)

    # -- selection of sweeps --------------------------------------------------------------------

    def paper_ids(self) -> list[int]:
        if self._paper_ids is None:
            from hcviz.workflows.sweeps import paper_subset

            self._paper_ids = list(paper_subset(self.filtered_index(), self.paper_n))
        return self._paper_ids

    def filtered_index(self) -> list[Any]:
        """The index entries the robot/recording filter lets through (all without a filter)."""
        robot, recording = self.sweep_filter
        if robot is None and recording is None:
            return self.index
        return [
            s
            for s in self.index
            if (robot is None or getattr(s, "robot", None) == robot)
            and (recording is None or getattr(s, "recording", None) == recording)
        ]

    def set_sweep_filter(self, robot: str | None = None, recording: str | None = None) -> None:
        """Restrict the selection to one robot's and/or one recording's sweeps (None: all); a
        name the source does not have is refused (HcvizError)."""
        choices: tuple[tuple[str, str | None, list[str]], ...] = (
            ("robot", robot, list(getattr(self.source, "robots", list)())),
            ("recording", recording, list(getattr(self.source, "recording_names", list)())),
        )
        for what, value, have in choices:
            if value is not None and value not in have:
                raise HcvizError(
                    f"{what} {value!r} is not on this floor (it has: {', '.join(have) or 'none'})"
                )
        with self._lock:
            self.sweep_filter = (robot, recording)
            self._paper_ids = None
        self._emit("filter", self.sweep_filter)
        self._emit("window", self.window, self.preset)
        self.request_recompute()

    def window_sweep_ids(self) -> list[int]:
        """Every sweep the current selection takes (processed or not): the window's (or the
        paper subset's) sweeps that pass the robot/recording filter."""
        with self._lock:
            if self.preset == "paper":
                return sorted(self.paper_ids())
            t0, t1 = self.window
            return [
                int(s.sweep_id) for s in self.filtered_index() if t0 - 1e-6 <= s.start_ns * 1e-9 <= t1 + 1e-6
            ]

    def selected_sweep_ids(self) -> list[int]:
        """The processed sweeps the reasoning uses."""
        with self._lock:
            return [i for i in self.window_sweep_ids() if i in self.processed]

    def days(self) -> float:
        """Length of the recording in days."""
        return (self.t_end - self.t_start) / DAY

    def set_window_days(self, d0: float, d1: float) -> None:
        """Set the window in days from the recording's start (the time range slider)."""
        self.set_window(self.t_start + min(d0, d1) * DAY, self.t_start + max(d0, d1) * DAY, preset="custom")

    def set_window(self, t0: float, t1: float, *, preset: str = "custom") -> None:
        lo, hi = min(t0, t1), max(t0, t1)  # both ends inside the recording (a page may send 1e303)
        t0 = min(max(lo, self.t_start), self.t_end)
        t1 = min(max(hi, self.t_start), self.t_end)
        with self._lock:
            if (t0, t1) == self.window and preset == self.preset:
                return
            self.window = (t0, t1)
            self.preset = preset
        self._emit("window", self.window, self.preset)
        self.request_recompute()

    def apply_preset(self, preset: str, days: float | None = None) -> None:
        """'everything', 'paper' (the paper's 16-sweep subset) or 'first' (the first ``days`` days)."""
        if preset == "everything":
            self.set_window(self.t_start, self.t_end, preset="everything")
        elif preset == "paper":
            with self._lock:
                self.preset = "paper"
                self.window = (self.t_start, self.t_end)
            self._emit("window", self.window, self.preset)
            self.request_recompute()
        elif preset == "first":
            d = 1.0 if days is None else float(days)
            self.set_window(self.t_start, self.t_start + d * DAY, preset="first")
        else:
            raise ValueError(f"unknown preset {preset!r}")

    def set_current_sweep(self, sweep_id: int) -> None:
        sweep_id = int(sweep_id)
        if sweep_id not in self._by_id:
            raise KeyError(f"no sweep {sweep_id} in the recording")
        with self._lock:
            if sweep_id == self.current_sweep:
                return
            self.current_sweep = sweep_id
        self._emit("sweep", sweep_id)

    def sweep_info(self, sweep_id: int) -> Any:
        return self._by_id[int(sweep_id)]

    # -- play -----------------------------------------------------------------------------------

    def play(self) -> None:
        """Grow the window day by day through the recording (from its start, or from where it is)."""
        with self._lock:
            if self.playing:
                return
            self.playing = True
            t0, t1 = self.window
            if self.preset == "paper" or t1 >= self.t_end - 1:
                t0, t1 = self.t_start, self.t_start
            self.window, self.preset = (t0, t1), "custom"
        self._emit("window", self.window, self.preset)
        self._emit("play", True)
        self._player = threading.Thread(target=self._play_loop, name="hcviz-play", daemon=True)
        self._player.start()

    def pause(self) -> None:
        with self._lock:
            was = self.playing
            self.playing = False
        if was:
            self._emit("play", False)

    def _play_loop(self) -> None:
        while self.playing and not self._stop.is_set():
            t0, t1 = self.window
            t1 = min(self.t_end, t1 + self.play_step_days * DAY)
            self.set_window(t0, t1, preset="custom")
            ids = self.window_sweep_ids()
            if ids:
                self.set_current_sweep(ids[-1])
            if t1 >= self.t_end:
                break
            self._stop.wait(self.play_interval_s)
        self.pause()

    # -- parameters -----------------------------------------------------------------------------

    def set_param(self, key: str, value: Any) -> None:
        """Change one parameter (``section.name``); redraws the regions, no reload. A bad value
        (see :func:`with_param`) raises :class:`ParamsError` and changes nothing."""
        if key not in SPEC_BY_KEY:
            raise KeyError(f"not a tunable parameter: {key}")
        with self._lock:
            new = with_param(self.params, key, value)
            if new == self.params:
                return
            self.params = new
        self._emit("params", self.params)
        self.request_recompute()

    def set_params(self, params: Params) -> None:
        """Replace every tunable parameter (perception parameters stay: they need a re-run)."""
        with self._lock:
            merged = dataclasses.replace(params, perception=self.params.perception)
            if merged == self.params:
                return
            self.params = merged
        self._emit("params", self.params)
        self.request_recompute()

    def reset_params(self) -> None:
        self.set_params(self.defaults)

    def set_preset(self, name: str) -> None:
        """Start over from preset ``name`` (``paper`` or ``hcviz``): every tunable parameter takes
        the preset's value (ParamsError for an unknown name; perception parameters stay)."""
        from hcviz.params import preset_params

        self.set_params(preset_params(name))

    def save_params(self, name: str) -> Path:
        """Save the parameters as the named file in :attr:`param_folder` (a name, never a path)."""
        try:
            path = self.param_folder.save(name, self.params)
        except HcvizError as exc:
            self.notify("error", str(exc))
            raise
        self.notify("info", f"parameters saved to {path.name}")
        return path

    def load_params(self, name: str) -> None:
        """Load the named parameter file of :attr:`param_folder` (a name, never a path)."""
        try:
            params, path = self.param_folder.load(name)
        except HcvizError as exc:
            self.notify("error", str(exc))
            raise
        self.set_params(params)
        self.notify("info", f"parameters loaded from {path.name}")

    def load_params_bytes(self, content: bytes, source: str) -> None:
        """Apply an uploaded parameter file (parsed in memory; nothing is written)."""
        try:
            params = params_from_bytes(content, source)
        except HcvizError as exc:
            self.notify("error", str(exc))
            raise
        self.set_params(params)
        self.notify("info", f"parameters loaded from {source}")

    def params_name(self) -> str:
        """The default parameter-file name: the recording's stem (REC.params.json)."""
        rec = self.source.recording
        try:
            return ParamFolder.clean_name(rec.stem) if rec is not None else "params"
        except HcvizError:
            return "params"

    # -- layers ---------------------------------------------------------------------------------

    def set_layer(self, name: str, visible: bool) -> None:
        if name not in self.layers:
            raise KeyError(f"unknown layer {name!r}")
        with self._lock:
            if self.layers[name] == bool(visible):
                return
            self.layers[name] = bool(visible)
        self._emit("layers", name, bool(visible))

    # -- annotation -----------------------------------------------------------------------------

    def add_draft_point(self, x: float, y: float) -> None:
        with self._lock:
            self.draft.append((float(x), float(y)))
        self._emit("draft", list(self.draft))

    def undo_draft_point(self) -> None:
        with self._lock:
            if self.draft:
                self.draft.pop()
        self._emit("draft", list(self.draft))

    def cancel_draft(self) -> None:
        with self._lock:
            self.draft = []
        self._emit("draft", [])

    def finish_draft(self, label: str | None = None) -> RefRegion | None:
        """Close the polygon being drawn into a reference region (saved at once).

        An outline that crosses itself is repaired (its largest part kept) with a warning; one
        that cannot be (no area) is refused with a warning and the draft stays for an undo.
        """
        with self._lock:
            pts = list(self.draft)
            if len(pts) < 3:
                self.notify("warning", "a reference region needs at least 3 points")
                return None
            try:
                region = self.book.add(pts, label if label is not None else self.draft_label)
            except GeoJSONError as exc:
                self._book_notes()
                self.notify("warning", f"{exc}; undo a point and try again")
                return None
            self.draft = []
            self.selected = region.id
        self._book_notes()
        self._emit("draft", [])
        self._reference_changed()
        self._emit("selection", self.selected)
        return region

    def select_reference(self, rid: str | None) -> None:
        with self._lock:
            if rid is not None:
                self.book.get(rid)
            if rid == self.selected:
                return
            self.selected = rid
        self._emit("selection", rid)

    def select_at(self, x: float, y: float) -> str | None:
        """Select the reference region under a floor point (the smallest one), or none."""
        hits = [
            (r.area, r.id)
            for r in self.book.snapshot()
            if len(r.coords) >= 3 and r.polygon().buffer(0.05).contains(Point(x, y))
        ]
        rid = min(hits)[1] if hits else None
        self.select_reference(rid)
        return rid

    def _book_edit(self, what: str, edit: Callable[[], None]) -> bool:
        """Run one edit of the book; a refusal or a region gone (merged away) is a warning, not a raise."""
        try:
            edit()
            ok = True
        except GeoJSONError as exc:
            self.notify("warning", str(exc))
            ok = False
        except (KeyError, IndexError) as exc:
            self.notify("warning", f"cannot {what}: no such reference region or vertex ({exc})")
            ok = False
        self._book_notes()
        self._reference_changed()
        return ok

    def rename_reference(self, rid: str, label: str) -> None:
        self._book_edit(f"rename {rid}", lambda: self.book.rename(rid, label))

    def delete_reference(self, rid: str) -> None:
        self._book_edit(f"delete {rid}", lambda: self.book.delete(rid))

    def move_vertex(self, rid: str, index: int, x: float, y: float) -> bool:
        """Move one vertex (saved at once); False, with a warning, when the move is refused (the
        outline would cross itself or lose its area): the region stays as it was."""
        return self._book_edit(f"move a vertex of {rid}", lambda: self.book.move_vertex(rid, index, (x, y)))

    def import_reference(
        self, data: bytes | str | dict, *, replace: bool = False, source: str = "upload"
    ) -> int:
        """Add (or replace with) the regions of a GeoJSON; returns how many were imported.

        The rules are those of :mod:`hcviz.analysis.geojson`: a refused upload raises
        :class:`GeoJSONError` (also shown as an error) and changes nothing; repairs are warnings.
        """
        source = one_line(source, 200)
        notes: list[str] = []
        try:
            obj = data if isinstance(data, dict) else loads_geojson(data, source)
            regions = regions_from_geojson(obj, source, notes=notes)
            with self._lock:
                current = [] if replace else self.book.snapshot()
                used = {r.id for r in current}
                for r in regions:
                    if r.id in used:
                        r.id = f"{r.id[:180]}-imp{uuid.uuid4().hex[:4]}"
                    used.add(r.id)
                self.book.replace(current + regions)
        except GeoJSONError as exc:
            self._book_notes()
            self.notify("error", str(exc))
            raise
        for text in notes:
            self.notify("warning", text)
        self._book_notes()
        self._reference_changed()
        self.notify("info", f"imported {len(regions)} reference region(s) from {source}")
        return len(regions)

    def export_reference(self) -> dict[str, Any]:
        return references_to_geojson(self.book.snapshot())

    def refresh_reference(self) -> bool:
        """Merge the reference file when it changed on disk (see :class:`ReferenceBook`); True when
        the regions changed. Cheap (one ``stat``) when it did not; the recompute worker calls it
        while idle, every edit does too."""
        changed = self.book.refresh()
        self._book_notes()
        if changed:
            self._reference_changed()
        return changed

    def _book_notes(self) -> None:
        for level, text in self.book.take_notes():
            self.notify(level, text)

    def _reference_changed(self) -> None:
        regions = self.book.snapshot()
        with self._lock:
            gone = self.selected is not None and all(r.id != self.selected for r in regions)
            if gone:
                self.selected = None
        self._emit("reference", regions)
        if gone:
            self._emit("selection", None)
        self.request_recompute()

    # -- scoring against the user's or the truth's reference regions ---------------------------

    def reference_polygons(self) -> list[Any]:
        """The polygons the regions are scored against (see :attr:`score_set`)."""
        if self.score_set == "truth":
            return [r.polygon for r in self.truth_references]
        return self.book.polygons()

    def set_score_set(self, which: str) -> None:
        """Score against the user's reference regions (``mine``) or the truth's (``truth``); the
        user's regions are kept as they are either way (nothing is copied into the book)."""
        if which not in self.SCORE_SETS:
            raise ValueError(f"score against: one of {', '.join(self.SCORE_SETS)} (got {which!r})")
        if which == "truth" and not self.truth_references:
            raise HcvizError("this recording has no truth file with reference regions beside it")
        with self._lock:
            if which == self.score_set:
                return
            self.score_set = which
        self._emit("scoring", which)
        self.request_recompute()

    # -- clipping clouds (a view setting: nothing is recomputed) -------------------------------

    def set_clip_height(self, height: float) -> None:
        """Draw clouds without their points above ``height`` (m); the clip no longer follows the
        ceiling. Out of the slider's range or not finite: HcvizError, nothing changes."""
        h = float(height)
        if not (CLIP_MIN <= h <= CLIP_MAX):
            raise HcvizError(f"Clip clouds above (m): must be in [{CLIP_MIN:g}, {CLIP_MAX:g}] (got {height})")
        self._put_clip(h, auto=False)

    def clip_under_ceiling(self) -> None:
        """Let the clip follow the measured ceiling again (just under it, or the default height)."""
        self._put_clip(None, auto=True)

    def note_ceiling(self, ceiling: float | None) -> None:
        """The scene measured the current sweep's ceiling (None: none in view; the last one stays)."""
        with self._lock:
            if ceiling is not None:
                self.ceiling = float(ceiling)
        self._put_clip(None, auto=None)

    def _put_clip(self, height: float | None, *, auto: bool | None) -> None:
        """Set the clip (``None``: the ceiling's default, when it follows the ceiling) and whether
        it follows the ceiling (``None``: as it was); emits ``clip`` when either changed."""
        with self._lock:
            before = (self.clip_height, self.clip_auto)
            if auto is not None:
                self.clip_auto = auto
            if height is None and self.clip_auto:
                height = clip_for_ceiling(self.ceiling)
            if height is not None:
                self.clip_height = height
            if (self.clip_height, self.clip_auto) == before:
                return
        self._emit("clip", self.clip_height)

    # -- recompute ------------------------------------------------------------------------------

    def request_recompute(self) -> None:
        """Ask the worker for a new analysis of the current state (coalesces with pending ones)."""
        with self._cond:
            self._dirty = True
            self._cond.notify_all()

    def wait_idle(self, timeout: float | None = None) -> bool:
        """Block until no recompute is pending or running; False on timeout."""
        deadline = None if timeout is None else time.monotonic() + timeout
        with self._cond:
            while self._dirty or self._busy:
                if self._worker is None or not self._worker.is_alive():
                    break
                left = None if deadline is None else deadline - time.monotonic()
                if left is not None and left <= 0:
                    return False
                self._cond.wait(timeout=0.1 if left is None else min(left, 0.1))
        if self._worker is None or not self._worker.is_alive():
            if self._dirty:
                self.recompute_now()
        return True

    def _work_loop(self) -> None:
        while not self._stop.is_set():
            with self._cond:
                if not self._dirty and not self._stop.is_set():
                    self._cond.wait(timeout=0.5)
                if self._stop.is_set():
                    return
                idle = not self._dirty
                if not idle:
                    self._dirty = False
                    self._busy = True
            if idle:  # pick up a hand edit of the reference file (one stat when there is none)
                try:
                    self.refresh_reference()
                except Exception:  # never let it stop the worker
                    log.exception("reference refresh failed")
                continue
            try:
                self.recompute_now()
            except Exception as exc:
                msg = f"recompute failed: {type(exc).__name__}: {exc}"
                log.error("%s\n%s", msg, traceback.format_exc())
                self.recompute_errors.append(msg)
                self.notify("error", msg)
            finally:
                with self._cond:
                    self._busy = False
                    self._cond.notify_all()
        if self._store is not None:
            self._store.close()

    def _worker_store(self) -> Any:
        ident = threading.get_ident()
        if self._store is None or self._store_thread != ident:
            self._store = self.source.open_store()
            self._store_thread = ident
        return self._store

    def recompute_now(self) -> AppAnalysis:
        """The analysis of the current selection (runs in the caller's thread): the analyser
        re-runs only the stages whose inputs changed."""
        started = time.perf_counter()
        with self._lock:
            params = self.params
            ids = self.selected_sweep_ids()
            store_version = self._store_version
            reference = self.reference_polygons()
        if params.reasoning.clip_walls and self.analyser.occupancy is None:
            self.analyser.occupancy = self._walls_map()
        analysis = self.analyser.analyse(
            params, ids, reference or None, store=self._worker_store(), store_version=store_version
        )
        with self._lock:
            self._version += 1
            result = AppAnalysis(
                self._version,
                params,
                list(ids),
                analysis,
                analysis.observations,
                time.perf_counter() - started,
                dict(analysis.stage_seconds),
                analysis.reject_codes,
            )
            self.analysis = result
        self._emit("analysis", result)
        return result

    # -- export ---------------------------------------------------------------------------------

    def export_dir(self) -> Path:
        rec = self.source.recording
        return Path("exports") if rec is None else rec.with_name(rec.stem + ".exports")

    def _walls_map(self) -> Any:
        """The source's occupancy map for ``reasoning.clip_walls`` (None without one)."""
        try:
            return self.source.read_map()
        except (HcvizError, OSError, ValueError):
            return None

    def regions_geojson(self) -> dict[str, Any]:
        """The final regions of the last analysis as GeoJSON (a planner's input), with each
        region's viewpoints as ``hcviz process`` writes them."""
        a = self.analysis or self.recompute_now()
        vp = self.viewpoints(a)
        from hcviz.analysis.objects import objects_by_region, office_objects

        objects = objects_by_region(office_objects(a.analysis.observations), a.reasoning.regions)
        return reasoning_to_geojson(a.reasoning, None if vp is None else vp.by_region(), objects)

    def viewpoints(self, a: AppAnalysis | None = None) -> Any:
        """Where to watch each final region of ``a`` (default: the last analysis) from — the
        ``ViewpointResult`` of :func:`hcviz.workflows.process.run_viewpoints`, cached per analysis and
        viewpoint parameters; None without a map or with ``viewpoints.enabled`` off. Seconds on a
        month's regions: call it off the GUI callbacks."""
        a = a or self.analysis or self.recompute_now()
        if not a.params.viewpoints.enabled:
            return None
        key = (id(a.reasoning), a.params.viewpoints)
        with self._vp_lock:
            if self._vp_cache is not None and self._vp_cache[0] == key:
                return self._vp_cache[1]
            occupancy = self.source.read_map()
            if occupancy is None:
                result = None
            else:
                from hcviz.analysis.viewpoints import viewpoints_for_reasoning
                from hcviz.workflows.process import waypoint_positions

                if self._robot_xy is None:
                    pos = waypoint_positions(self.source, self.index)
                    self._robot_xy = np.array(list(pos.values()), float).reshape(-1, 2)
                result = viewpoints_for_reasoning(
                    occupancy, a.reasoning, a.params.viewpoints, robot_xy=self._robot_xy
                )
            self._vp_cache = (key, result)
            return result

    def summary(self) -> dict[str, Any]:
        """The summary JSON (the DESIGN §4 evaluate keys, plus the parameters and the window)."""
        a = self.analysis or self.recompute_now()
        out = copy.deepcopy(a.summary)
        out["parameters"] = self.params.to_dict()
        out["window"] = {
            "preset": self.preset,
            "t0": self.window[0],
            "t1": self.window[1],
            "sweep_ids": list(a.sweep_ids),
        }
        out["recording"] = None if self.source.recording is None else str(self.source.recording)
        floor = getattr(self.source, "floor", None)
        if floor is not None:  # a floor of a shared memory
            robot, recording = self.sweep_filter
            out["floor"] = {"floor": floor, "robot": robot, "recording": recording}
        return out

    def export_files(self) -> dict[str, Path]:
        """Write regions.geojson and summary.json into the export folder beside the recording."""
        out = self.export_dir()
        paths = {"regions": out / "regions.geojson", "summary": out / "summary.json"}
        atomic_write_text(paths["regions"], dumps_json(self.regions_geojson(), indent=1))
        atomic_write_text(paths["summary"], dumps_json(self.summary(), indent=2, default=str))
        return paths
