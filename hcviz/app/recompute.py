"""The recompute worker: the analysis of the app's current selection, off the GUI callbacks (no
viser; a part of :class:`hcviz.app.state.AppState`).

The worker thread asks the one :class:`~hcviz.analysis.analyser.Analyser` for the analysis of the
latest state (reasoning + density + scoring, each stage cached by its inputs). Requests coalesce:
a burst of slider changes costs one recompute with the newest values, never a queue.
"""

from __future__ import annotations

import logging
import threading
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from shapely.geometry import Polygon

from hcviz.analysis.analyser import Analyser, Analysis, AnalysisSummary
from hcviz.analysis.labels import RegionLabel, label_regions, label_scores, matched_label_scores
from hcviz.analysis.objects import OfficeObject, objects_by_region, office_objects
from hcviz.analysis.occupancy import OccupancyEvidence, occupancy_evidence
from hcviz.analysis.profiles import region_profiles
from hcviz.app.events import Events
from hcviz.memory.store import Store
from hcviz.observations import ObservationBatch
from hcviz.params import Params
from hcviz.reasoning.algorithm1 import ReasoningResult

log = logging.getLogger("hcviz.app")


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
    """Per row of ``batch``: the verification's reason code (``hcviz.perception.relabel.REASONS``; 0 kept)."""
    labels: dict[str, RegionLabel] = field(default_factory=dict)
    """Final region id → its label (:func:`hcviz.analysis.labels.label_regions`, as regions.geojson's)."""
    label_scores: dict[str, object] = field(default_factory=dict)
    """The labels against the reference regions' kinds (:func:`hcviz.analysis.labels.matched_label_scores`)."""
    occupancy: dict[str, OccupancyEvidence] | None = None
    """Region id → its use over time (:func:`hcviz.analysis.occupancy.occupancy_evidence`), as
    ``hcviz process`` weighs it in the labels; None until the worker, idle, has weighed it (a
    slider move shows labels without it first, then with it once the profiles are computed)."""

    @property
    def reasoning(self) -> ReasoningResult:
        result: ReasoningResult = self.analysis.reasoning
        return result

    @property
    def summary(self) -> AnalysisSummary:
        return self.analysis.summary

    @property
    def n_regions(self) -> int:
        return len(self.reasoning.regions)

    @property
    def n_expanded(self) -> int:
        return int(sum(1 for r in self.reasoning.regions if getattr(r, "expanded", False)))


def region_labels(
    analysis: Analysis,
    kinds: list[str | None],
    objects: list[OfficeObject] | None = None,
    occupancy: dict[str, OccupancyEvidence] | None = None,
) -> tuple[dict[str, RegionLabel], dict[str, object]]:
    """The final regions' labels (from the objects seen in them and, with ``occupancy``, their use
    over time, as ``hcviz process`` and ``hcviz evaluate`` compute them) and their scores against
    the reference regions' ``kinds``; ``objects``: the office objects of the analysis'
    observations when already known."""
    regions = analysis.reasoning.regions
    if objects is None:
        objects = office_objects(analysis.observations)
    labels = label_regions(analysis.reasoning, objects_by_region(objects, regions), occupancy=occupancy)
    score = analysis.score
    if score is None or not any(kinds):
        return labels, label_scores([])
    return labels, matched_label_scores(labels, regions, score.matches, kinds)


@dataclass(frozen=True)
class Selection:
    """What one recompute analyses, read under the state's lock."""

    params: Params
    sweep_ids: list[int]
    store_version: int
    reference: list[Polygon]
    kinds: list[str | None] = field(default_factory=list)
    """The true kind of each reference region (None: its label is not scored)."""


class RecomputeWorker:
    """The analyser, the last analysis and the thread that keeps it current.

    ``select`` reads the current :class:`Selection`, ``open_store`` opens the worker's store
    connection, ``walls_map`` reads the occupancy map for ``reasoning.clip_walls`` and ``idle`` runs
    while nothing is asked (the reference file's refresh)."""

    def __init__(
        self,
        events: Events,
        lock: threading.RLock,
        stop: threading.Event,
        select: Callable[[], Selection],
        open_store: Callable[[], Store],
        walls_map: Callable[[], Any],
        idle: Callable[[], object],
    ) -> None:
        self._events = events
        self._lock = lock
        self._stop = stop
        self._select = select
        self._open_store = open_store
        self._walls_map = walls_map
        self._idle = idle
        self.analyser = Analyser()
        """The one analysis of the current selection (:mod:`hcviz.analysis.analyser`), fed the
        worker's store and the current parameters; its stage caches make a slider move cheap."""
        self.analysis: AppAnalysis | None = None
        self.recompute_errors: list[str] = []
        self._cond = threading.Condition()
        self._dirty = False
        self._busy = False
        self._version = 0
        self._thread: threading.Thread | None = None
        self._store: Store | None = None
        self._store_thread: int | None = None
        self._objects: tuple[ObservationBatch, list[OfficeObject]] | None = None
        """The office objects of the last observations (a slider move keeps them: labels are cheap)."""
        self._kinds: list[str | None] = []
        self._seen_cells: dict[int, np.ndarray] = {}
        """Each sweep's observed floor cells (the occupancy profiles' input), for one store version."""
        self._seen_version: int | None = None
        self._unweighable: int | None = None
        """The version of an analysis whose profiles failed (not tried again; its labels stay unweighed)."""

    def start(self) -> None:
        if self._thread is None:
            self._thread = threading.Thread(target=self._work_loop, name="hcviz-recompute", daemon=True)
            self._thread.start()

    def stop(self) -> None:
        """Wake the worker so that it sees the app's stop event, and wait for it."""
        with self._cond:
            self._cond.notify_all()
        t = self._thread
        if t is not None and t is not threading.current_thread():
            t.join(timeout=10)

    def request_recompute(self) -> None:
        """Ask the worker for a new analysis of the current state (coalesces with pending ones)."""
        with self._cond:
            self._dirty = True
            self._cond.notify_all()

    def _alive(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def wait_idle(self, timeout: float | None = None) -> bool:
        """Block until no recompute is pending or running; False on timeout."""
        deadline = None if timeout is None else time.monotonic() + timeout
        with self._cond:
            while self._dirty or self._busy or (self._alive() and self._unweighed()):
                if not self._alive():
                    break
                left = None if deadline is None else deadline - time.monotonic()
                if left is not None and left <= 0:
                    return False
                self._cond.wait(timeout=0.1 if left is None else min(left, 0.1))
        if not self._alive() and self._dirty:
            self.recompute_now()
        if not self._alive():
            self.weigh_occupancy()
        return True

    def _unweighed(self) -> bool:
        a = self.analysis
        return a is not None and a.occupancy is None and a.version != self._unweighable

    def _work_loop(self) -> None:
        while not self._stop.is_set():
            with self._cond:
                if not self._dirty and not self._stop.is_set() and not self._unweighed():
                    self._cond.wait(timeout=0.5)
                if self._stop.is_set():
                    return
                idle = not self._dirty
                if not idle:
                    self._dirty = False
                    self._busy = True
            if idle:
                try:  # the labels weighed with the regions' use over time (once per analysis)
                    self.weigh_occupancy()
                except Exception:  # never let it stop the worker
                    log.exception("occupancy profiles failed")
                try:  # pick up a hand edit of the reference file (one stat when there is none)
                    self._idle()
                except Exception:
                    log.exception("reference refresh failed")
                continue
            try:
                self.recompute_now()
            except Exception as exc:
                msg = f"recompute failed: {type(exc).__name__}: {exc}"
                log.error("%s\n%s", msg, traceback.format_exc())
                self.recompute_errors.append(msg)
                self._events.notify("error", msg)
            finally:
                with self._cond:
                    self._busy = False
                    self._cond.notify_all()
        if self._store is not None:
            self._store.close()

    def _worker_store(self) -> Store:
        ident = threading.get_ident()
        if self._store is None or self._store_thread != ident:
            self._store = self._open_store()
            self._store_thread = ident
        return self._store

    def recompute_now(self) -> AppAnalysis:
        """The analysis of the current selection (runs in the caller's thread): the analyser
        re-runs only the stages whose inputs changed."""
        started = time.perf_counter()
        sel = self._select()
        if sel.params.reasoning.clip_walls and self.analyser.occupancy is None:
            self.analyser.occupancy = self._walls_map()
        analysis = self.analyser.analyse(
            sel.params,
            sel.sweep_ids,
            sel.reference or None,
            store=self._worker_store(),
            store_version=sel.store_version,
        )
        batch = analysis.observations
        if self._objects is None or self._objects[0] is not batch:
            self._objects = (batch, office_objects(batch))
        if sel.store_version != self._seen_version:
            self._seen_cells, self._seen_version = {}, sel.store_version
        self._kinds = list(sel.kinds)
        labels, scores = region_labels(analysis, sel.kinds, self._objects[1])
        with self._lock:
            self._version += 1
            result = AppAnalysis(
                self._version,
                sel.params,
                list(sel.sweep_ids),
                analysis,
                analysis.observations,
                time.perf_counter() - started,
                dict(analysis.stage_seconds),
                analysis.reject_codes,
                labels,
                scores,
            )
            self.analysis = result
        self._events.emit("analysis", result)
        return result

    def weigh_occupancy(self) -> AppAnalysis | None:
        """The last analysis again with its labels weighed by the regions' occupancy profiles (as
        ``hcviz process`` labels them; :func:`hcviz.analysis.profiles.region_profiles`, the sweeps'
        observed floor cached per store version); None when there is nothing to weigh or a newer
        request came first. Runs while the worker is idle, so a slider move never waits for it."""
        current = self.analysis
        if current is None or not self._unweighed():
            return None
        with self._cond:
            if self._dirty:
                return None
            self._busy = True
        try:
            try:
                profiles = region_profiles(
                    self._worker_store(), current.analysis, current.params.profiles, self._seen_cells
                )
            except Exception:
                self._unweighable = current.version
                raise
            occupancy = occupancy_evidence(profiles)
            objects = None if self._objects is None else self._objects[1]
            labels, scores = region_labels(current.analysis, self._kinds, objects, occupancy)
            with self._lock:
                if self.analysis is not current or self._dirty:
                    return None  # superseded: the next analysis is weighed in its turn
                self._version += 1
                result = replace(
                    current, version=self._version, labels=labels, label_scores=scores, occupancy=occupancy
                )
                self.analysis = result
            self._events.emit("analysis", result)
            return result
        finally:
            with self._cond:
                self._busy = False
                self._cond.notify_all()
