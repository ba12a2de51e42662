"""Perception of the app's recording in the background, and the detector it runs (no viser; a
part of :class:`hcviz.app.state.AppState`).

The *perception* thread runs the source's ``process`` (``hcviz.workflows.process.process_recording``)
or, for a recording still being written, its ``follow``, and reports each committed sweep. Its
sweeps reach the analysis in batches: the first of a run at once, then at most one batch per
:data:`APPLY_EVERY_S` (the processed set grows, the store version is bumped and one recompute is
asked for), so that a fast run costs the page one redraw per batch, not one per sweep, and a
slider's recompute between batches finds the analyser's caches warm. A batch that falls due while
the user moves sliders can be held back until they rest (:attr:`Processing.hold_after_params_s`,
at most :data:`MAX_HOLD_S` in all); off by default: measured with ``bench/bench_app.py [2]`` it did
not lower the slider's p99 or the page's stalls (a held batch lands, larger, during a later move).
The progress counts each sweep.
"""

from __future__ import annotations

import dataclasses
import logging
import threading
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from hcviz.app.events import Events
from hcviz.app.parameters import ParameterState
from hcviz.app.sources import DataSource
from hcviz.app.timeline import Timeline
from hcviz.errors import HcvizError
from hcviz.params import Params, perception_hash
from hcviz.perception.detector.choice import DetectorChoice

log = logging.getLogger("hcviz.app")

APPLY_EVERY_S = 2.0
"""Perception's sweeps are applied to the analysis (and so to the scene) at most this often."""
HOLD_AFTER_PARAMS_S = 0.0
"""A batch due less than this after a parameter change waits until the parameters rest this long
(0: never held; 1.0 was tried, see the module's docstring)."""
MAX_HOLD_S = 10.0
"""A batch is never held back longer than this (a user who keeps moving sliders still sees
perception's new sweeps)."""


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


class Processing:
    """The detector choice, the processed sweeps, perception's progress and its thread.

    ``changed`` asks for a recompute, ``wait_idle`` waits for the recompute worker and
    ``add_sweep`` is told of each sweep a live source finds complete."""

    def __init__(
        self,
        source: DataSource,
        parameters: ParameterState,
        timeline: Timeline,
        events: Events,
        lock: threading.RLock,
        changed: Callable[[], None],
        wait_idle: Callable[[float | None], bool],
        add_sweep: Callable[[Any], None],
    ) -> None:
        self.source = source
        self._parameters = parameters
        self._timeline = timeline
        self._events = events
        self._lock = lock
        self._changed = changed
        self._wait_idle = wait_idle
        self._add_sweep = add_sweep
        self.detector_requested = parameters.params.perception.detector
        """The detector as asked (``auto`` by default); :attr:`detector_choice` is what runs."""
        parameters.params, self.detector_choice = self.choose_detector(self.detector_requested)
        self.processed: set[int] = set()
        self.progress = Progress(total=len(timeline.index))
        self.store_version = 0
        """The count of writes to the store the analyses read (bumped per committed sweep)."""
        self.perception_in_process = True
        """True (the default): perception of a recording runs in a process of its own at a lower OS
        priority (never holding the page's GIL, :mod:`hcviz.app.perception_process`, through the
        source's ``in_process``). False: in a thread here (the old path, the benchmarks' baseline).
        The "database disk image is malformed" once seen with the process is explained and avoided
        there (a child's last close deleted the WAL under the app's connections)."""
        self.live_status: Any = None
        """A live source's last :class:`~hcviz.workflows.follow.FollowStatus` (None: not live)."""
        self._perception: threading.Thread | None = None
        self._run_stop = threading.Event()
        """Stops one perception run (a detector switch, or the app stopping)."""
        self.apply_every_s = APPLY_EVERY_S
        self._pending: set[int] = set()
        """Sweeps stored by perception, not yet applied to the analysis."""
        self._last_apply = float("-inf")
        self._apply_timer: threading.Timer | None = None
        self.applied_batches = 0
        """How many batches of perception's sweeps were applied (each one recompute)."""
        self.hold_after_params_s = HOLD_AFTER_PARAMS_S
        """0 (the default): batches are never held back for slider moves; > 0: held (tried, the bench's
        variant)."""
        self.held_batches = 0
        """How many times a due batch was held back for a parameter change."""
        self._last_params = float("-inf")
        self._held_since: float | None = None
        events.on("params", self._params_changed)

    def emit_progress(self) -> None:
        with self._lock:
            self.progress.seq += 1
            snap = dataclasses.replace(self.progress)
        self._events.emit("progress", snap)

    # -- the detector -----------------------------------------------------------------------------

    def detector_notice(self) -> None:
        """Say once (a notification) when the built-in detector runs on a recording that is not
        from hcviz's simulator: it is trained on simulated offices; how to plug in a real one."""
        notice = self.detector_choice.notice
        if notice and not any(text == notice for _, text in self._events.messages):
            self._events.notify("warning", notice)

    def choose_detector(self, spec: str) -> tuple[Params, DetectorChoice]:
        """The parameters with ``spec`` made concrete for this source (``auto``: the built-in
        model for the simulator's recordings, else the best pulled COCO model) and the choice."""
        from hcviz.workflows.process import choose_detector_for

        src: Any = self.source
        decide_from = getattr(src, "path", None) or src.recording
        current = self._parameters.params
        base = dataclasses.replace(current, perception=dataclasses.replace(current.perception, detector=spec))
        return choose_detector_for(base, decide_from, simulated=getattr(src, "simulated", None))

    def detector_options(self) -> list[str]:
        """What the detector dropdown offers: ``auto``, ``builtin`` and every pulled model."""
        from hcviz.perception.detector.models import pulled_models

        names = ["auto", "builtin", *(m.name for m in pulled_models())]
        for extra in (self.detector_requested, self._parameters.params.perception.detector):
            if extra not in names:
                names.append(extra)  # an onnx:PATH given on the command line
        return names

    def set_detector(self, spec: str) -> None:
        """Run perception with another detector: the current run stops, the sweeps already stored
        with that detector (or on the shelf from an earlier switch) come back at once, the rest are
        perceived again in the background. A detector that cannot load (not pulled, a changed
        file) is one notification and changes nothing."""
        try:
            params, choice = self.choose_detector(spec)
            perception_hash(params.perception)  # an unpulled model or a changed file: one line
        except HcvizError as exc:
            self._events.notify("error", str(exc))
            raise
        with self._lock:
            if spec == self.detector_requested and params == self._parameters.params:
                return
        self._stop_run()
        with self._lock:
            self.detector_requested = spec
            self._parameters.params, self.detector_choice = params, choice
        self._events.notify("info", choice.line())
        self.detector_notice()
        self._events.emit("params", self._parameters.params)
        self.load_processed()
        self.start_processing()  # running before the recompute: a waiter sees the switch in progress
        self._changed()

    # -- the perception thread --------------------------------------------------------------------

    def _stop_run(self) -> None:
        """Stop the background perception run (if any) and wait for it to end."""
        t = self._perception
        if t is None or not t.is_alive():
            return
        self._run_stop.set()
        t.join(timeout=60)
        self._run_stop = threading.Event()

    def stop(self) -> None:
        """Stop perception for good (the app stops) and wait for its thread."""
        self._run_stop.set()
        t = self._perception
        if t is not None and t is not threading.current_thread():
            t.join(timeout=10)

    def load_processed(self) -> None:
        """The sweeps already in the store with the current perception parameters."""
        store = self.source.open_store()
        try:
            done = store.done_sweep_ids(perception_hash(self._parameters.params.perception))
        finally:
            store.close()
        with self._lock:
            self.processed = {int(s) for s in done if self._timeline.known(int(s))}
            self.progress.done = len(self.processed)
            self.progress.finished = self.progress.done >= self.progress.total
            self.store_version += 1
        self.emit_progress()

    def grow_total(self, n_sweeps: int) -> None:
        """A live source's index grew to ``n_sweeps``: so does the progress' total."""
        with self._lock:
            self.progress.total = max(self.progress.total, n_sweeps)
        self.emit_progress()

    def start_processing(self) -> None:
        """Run perception over the recording in a background thread (resumes; instant when done)."""
        with self._lock:
            if self._perception is not None and self._perception.is_alive():
                return
            if self.progress.done >= self.progress.total and not getattr(self.source, "live", False):
                self.progress.finished = True
                self.emit_progress()
                return
            self.progress.running = True
            self.progress.started = time.time()
        self._perception = threading.Thread(target=self._process, name="hcviz-perception", daemon=True)
        self._perception.start()
        self.emit_progress()

    def _params_changed(self, _params: Any) -> None:
        with self._lock:
            self._last_params = time.monotonic()

    def _hold_left(self, now: float) -> float:
        """Seconds a due batch still waits for the sliders to rest (0: apply it now). Under the lock."""
        if self.hold_after_params_s <= 0:
            return 0.0
        left = self._last_params + self.hold_after_params_s - now
        if left <= 0:
            return 0.0
        if self._held_since is None:
            self._held_since = now
            self.held_batches += 1
        return max(0.0, min(left, self._held_since + MAX_HOLD_S - now))

    def _arm_timer(self, delay: float) -> None:
        """Apply the pending sweeps in ``delay`` seconds (under the lock; none armed yet)."""
        timer = threading.Timer(delay, self._apply_pending)
        timer.daemon = True
        timer.name = "hcviz-apply-sweeps"
        self._apply_timer = timer
        timer.start()

    def _apply_pending(self, force: bool = False) -> None:
        """Apply the sweeps stored since the last batch: one store version, one recompute (held
        back while the sliders move, unless ``force``: the run ended)."""
        with self._lock:
            self._apply_timer = None
            if not self._pending:
                return
            hold = 0.0 if force else self._hold_left(time.monotonic())
            if hold > 0:
                self._arm_timer(hold)
                return
            self._held_since = None
            self.processed |= self._pending
            self._pending = set()
            self.store_version += 1
            self._last_apply = time.monotonic()
            self.applied_batches += 1
        self._changed()

    def _on_sweep(self, record: Any, n_done: int, n_total: int) -> None:
        """A sweep perception stored: counted at once, applied with its batch."""
        now = time.monotonic()
        with self._lock:
            self._pending.add(int(record.sweep_id))
            self.progress.done = len(self.processed | self._pending)
            self.progress.total = max(n_total, len(self._timeline.index))
            due = self._last_apply + self.apply_every_s
            apply_now = now >= due and self._apply_timer is None
            if not apply_now and self._apply_timer is None:
                self._arm_timer(due - now)
        self.emit_progress()
        if apply_now:
            self._apply_pending()

    def _end_batches(self) -> None:
        """The run ended: no batch is left waiting (what it stored is applied at once)."""
        with self._lock:
            timer, self._apply_timer = self._apply_timer, None
        if timer is not None:
            timer.cancel()
        self._apply_pending(force=True)
        with self._lock:
            self._last_apply = float("-inf")  # the next run's first sweep is applied at once

    def _process(self) -> None:
        on_sweep = self._on_sweep
        error = None
        params = self._parameters.params
        try:
            src: Any = self.source
            if hasattr(src, "in_process"):  # perception in a process of its own (recordings, live files)
                src.in_process = self.perception_in_process
            follow = getattr(src, "follow", None)
            if follow is not None:  # a live source: the index grows as sweeps arrive
                report = follow(
                    params, on_sweep, self._run_stop, on_index=self._add_sweep, on_status=self.set_live_status
                )
            else:
                report = src.process(params, on_sweep, self._run_stop)
            error = getattr(report, "error", None)
        except Exception as exc:  # reported to the user; the app keeps running
            error = str(exc) if isinstance(exc, HcvizError) else f"{type(exc).__name__}: {exc}"
            log.error("perception failed: %s\n%s", error, traceback.format_exc())
        self._end_batches()
        try:  # sweeps restored from the shelf (a detector switched back) never passed on_sweep
            self.load_processed()
        except Exception as exc:  # noqa: BLE001 - the app keeps running
            log.error("reading the processed sweeps failed: %s", exc)
        with self._lock:
            self.progress.running = False
            self.progress.finished = not self._run_stop.is_set()
            self.progress.error = error
            self.store_version += 1
        if error:
            self._events.notify("error", f"perception stopped: {error}")
        self.emit_progress()
        self._changed()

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
                return self._wait_idle(left)
            if deadline is not None and time.monotonic() > deadline:
                return False
            time.sleep(0.05)

    def set_live_status(self, status: Any) -> None:
        """A live source's :class:`~hcviz.workflows.follow.FollowStatus` (shown as "live" in the page)."""
        with self._lock:
            self.live_status = status
        self._events.emit("live", status)
