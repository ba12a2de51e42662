"""The app's "Fit to my references": the tuner (:mod:`hcviz.analysis.tuning`) run on the current
selection against the reference regions drawn or loaded, in a background thread.

:class:`FitJob` (no viser) holds the search's state: idle → running (progress after each trial) →
done (before and after: scores, parameters, the fitted regions beside the current ones) → applied
or discarded. Nothing changes the app's parameters until :meth:`FitJob.apply`.
:class:`FitPanel` shows it: a folder of handles, a scene layer of the fitted regions (dashed
magenta outlines over the current cyan ones), Apply and Discard buttons. Its callbacks only call
the job's methods.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from shapely.geometry import Polygon

from hcviz.analysis.tuning import Case, Fit, Score, TrialReport, fit, score_params
from hcviz.app.panel_base import show_value
from hcviz.app.state import AppState
from hcviz.errors import HcvizError
from hcviz.params import Params

if TYPE_CHECKING:
    import viser

log = logging.getLogger("hcviz.app")

DEFAULT_APP_TRIALS = 150


@dataclass
class FitStatus:
    """A snapshot of the job (what the panel shows)."""

    phase: str = "idle"
    """``idle``, ``running``, ``done``, ``error``."""
    trial: int = 0
    trials: int = 0
    best: Score | None = None
    error: str | None = None
    result: FitResult | None = None


@dataclass
class FitResult:
    """A finished search: the parameters before (the app's) and after, scored on the selection."""

    before: Params
    after: Params
    fit: Fit
    before_score: Score
    after_score: Score
    before_regions: list[Polygon] = field(default_factory=list)
    after_regions: list[Polygon] = field(default_factory=list)


class FitJob:
    """One search at a time over the app's selection and reference regions."""

    def __init__(self, state: AppState) -> None:
        self.state = state
        self.status = FitStatus()
        self._lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._listeners: list[Callable[[FitStatus], None]] = []

    def on_change(self, fn: Callable[[FitStatus], None]) -> None:
        self._listeners.append(fn)

    def _set(self, **changes: Any) -> None:
        with self._lock:
            for k, v in changes.items():
                setattr(self.status, k, v)
            snap = FitStatus(**vars(self.status))
        for fn in list(self._listeners):
            try:
                fn(snap)
            except Exception:
                log.exception("fit listener failed")

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def start(self, trials: int = DEFAULT_APP_TRIALS, seed: int = 0) -> None:
        """Start the search in a background thread (returns at once). Refused, with a message,
        without reference regions, without processed sweeps in the selection, or while one runs."""
        if self.running:
            self.state.notify("warning", "a fit is already running")
            return
        reference = self.state.book.polygons()
        ids = self.state.selected_sweep_ids()
        if not reference:
            self.state.notify("error", "Fit to my references: draw or load reference regions first")
            return
        if not ids:
            self.state.notify("error", "Fit to my references: no processed sweep in the selection")
            return
        if trials < 1:
            self.state.notify("error", f"Fit to my references: trials must be >= 1 (got {trials})")
            return
        self._stop.clear()
        self._set(phase="running", trial=0, trials=int(trials), best=None, error=None, result=None)
        self._thread = threading.Thread(
            target=self._run,
            args=(list(ids), reference, self.state.params, int(trials), int(seed)),
            name="hcviz-fit",
            daemon=True,
        )
        self._thread.start()

    def _run(self, ids: list[int], reference: list[Polygon], base: Params, trials: int, seed: int) -> None:
        store = self.state.source.open_store()  # this thread's own connection
        try:
            rec = self.state.source.recording
            case = Case(rec.name if rec is not None else "selection", store, ids, reference)

            def progress(r: TrialReport) -> None:
                self._set(trial=r.trial, best=r.best)

            fitted = fit(
                [case], base=base, trials=trials, seed=seed, progress=progress, stop=self._stop.is_set
            )
            before = score_params([case], base)
            before_regions = [r.polygon for r in case.analyse(base).reasoning.regions]
            after_regions = [r.polygon for r in case.analyse(fitted.params).reasoning.regions]
            result = FitResult(
                base, fitted.params, fitted, before, fitted.score, before_regions, after_regions
            )
            self._set(phase="done", result=result)
        except Exception as exc:  # shown in the page; the app keeps running
            log.exception("fit failed")
            text = str(exc) if isinstance(exc, HcvizError) else f"{type(exc).__name__}: {exc}"
            self._set(phase="error", error=text)
            self.state.notify("error", f"Fit to my references failed: {text}")
        finally:
            store.close()

    def wait(self, timeout: float | None = None) -> bool:
        """Block until the search ends; False on timeout."""
        t = self._thread
        if t is not None:
            t.join(timeout)
            return not t.is_alive()
        return True

    def cancel(self) -> None:
        self._stop.set()

    def apply(self) -> bool:
        """Set the fitted parameters in the app (perception parameters stay); False when there is
        no finished fit."""
        result = self.status.result
        if result is None:
            return False
        self.state.set_params(result.after)
        self._set(phase="idle", result=None)
        self.state.notify("info", "fitted parameters applied")
        return True

    def discard(self) -> None:
        """Forget the finished fit; the app's parameters stay as they are."""
        self._set(phase="idle", result=None)


def status_markdown(s: FitStatus) -> str:
    """The panel's text for a status."""
    if s.phase == "running":
        best = (
            ""
            if s.best is None
            else f"; best mean IoU {s.best.mean_iou:.3f}, {s.best.covered}/{s.best.reference} covered"
        )
        return f"fitting: trial {s.trial} / {s.trials}{best}"
    if s.phase == "error":
        return f"fit failed: {s.error}"
    if s.phase == "done" and s.result is not None:
        r = s.result
        b, a = r.before_score, r.after_score
        changed = [
            f"{k.split('.')[1]} {_show(v)}" for k, v in r.fit.values.items() if v != _value(r.before, k)
        ]
        return "\n\n".join(
            [
                "| | mean IoU | covered | extra |\n|---|---|---|---|\n"
                f"| current | {b.mean_iou:.3f} | {b.covered}/{b.reference} | {b.extra} |\n"
                f"| fitted | {a.mean_iou:.3f} | {a.covered}/{a.reference} | {a.extra} |",
                "fitted: " + (", ".join(changed) or "no change"),
                f"{r.fit.trials} trials; in-sample on this selection (use `hcviz tune` with several "
                "recordings for cross-validated scores)",
            ]
        )
    return "Fits τe, τp, ε, min samples, τd and the table rules to the reference regions."


def _value(p: Params, key: str) -> Any:
    section, name = key.split(".")
    return getattr(getattr(p, section), name)


def _show(v: Any) -> str:
    return f"{v:.3g}" if isinstance(v, float) else str(v)


C_FITTED = (200, 0, 200)
FITTED_NODE = "/hcviz/fitted"


class FitPanel:
    """The "Fit to my references" folder and the fitted-regions layer."""

    def __init__(self, server: viser.ViserServer, state: AppState, *, order: int = 8) -> None:
        self.server = server
        self.state = state
        self.job = FitJob(state)
        gui = server.gui
        self._last_ui = 0.0
        with gui.add_folder("Fit to my references", order=order):
            self.trials = gui.add_number("Trials", initial_value=DEFAULT_APP_TRIALS, min=1, max=5000, step=1)
            self.seed = gui.add_number("Seed", initial_value=0, min=0, max=2**31 - 1, step=1)
            self.start = gui.add_button("Fit to my references", hint="Needs reference regions (Annotation)")
            self.progress = gui.add_progress_bar(0.0, animated=False, visible=False)
            self.md = gui.add_markdown(status_markdown(self.job.status))
            self.show_fitted = gui.add_checkbox("Show fitted regions", initial_value=True, disabled=True)
            self.apply = gui.add_button("Apply", disabled=True, color="green")
            self.discard = gui.add_button("Discard", disabled=True)
        self.start.on_click(lambda _e: self._start())

        @self.apply.on_click
        def _(_e: object) -> None:
            self.job.apply()

        self.discard.on_click(lambda _e: self.job.discard())
        self.show_fitted.on_update(lambda _e: self._draw(self.job.status))
        self.job.on_change(self.show)

    def _start(self) -> None:
        try:
            trials, seed = int(self.trials.value), int(self.seed.value)
        except (TypeError, ValueError, OverflowError):
            self.state.notify("error", "Fit to my references: trials and seed must be whole numbers")
            return
        self.job.start(trials, seed)

    def show(self, s: FitStatus) -> None:
        """Show a status (from the fit thread: throttled while running)."""
        now = time.monotonic()
        if s.phase == "running" and s.trial not in (0, s.trials) and now - self._last_ui < 0.2:
            return
        self._last_ui = now
        with self.server.atomic():
            self.md.content = status_markdown(s)
            self.progress.visible = s.phase == "running"
            show_value(self.progress, 100.0 * s.trial / s.trials if s.trials else 0.0)
            done = s.phase == "done" and s.result is not None
            self.apply.disabled = self.discard.disabled = not done
            self.show_fitted.disabled = not done
            self.start.disabled = s.phase == "running"
            self._draw(s)

    def _draw(self, s: FitStatus) -> None:
        from hcviz.app.scene_geometry import polygon_segments

        result = s.result
        if result is None or not self.show_fitted.value or not result.after_regions:
            self.server.scene.remove_by_name(FITTED_NODE)
            return
        segs = polygon_segments(result.after_regions, 0.06)
        self.server.scene.add_line_segments(FITTED_NODE, segs, C_FITTED, thickness=0.06)
