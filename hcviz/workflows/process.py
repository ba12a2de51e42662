"""The one-way data flow, wired: recording → perception → memory → reasoning → analysis.

Perception of a recording into its memory (:func:`process_recording`) and a selection of its
sweeps end to end (:func:`run_selection`): what ``hcviz process``, ``evaluate``, ``export``, the
benchmarks and the app call; nothing here imports viser.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from shapely.geometry import Polygon

from hcviz.analysis.analyser import Analyser, Analysis
from hcviz.errors import HcvizError, RecordingError
from hcviz.memory.store import Store
from hcviz.params import Params, perception_hash, with_topics
from hcviz.workflows.sweeps import SweepPrefetch, camera_xy, select_sweeps
from hcviz.workflows.viewpoints import run_viewpoints

if TYPE_CHECKING:
    from hcviz.memory.sqlite import SQLiteStore

__all__ = [
    "ProcessReport",
    "RunResult",
    "analyse",
    "check_recording",
    "choose_detector_for",
    "perceive_and_store",
    "process_recording",
    "run_selection",
    "store_for",
]


@dataclass
class ProcessReport:
    """What one `process_recording` call did."""

    total: int
    processed: int
    skipped: int
    sweep_ids: list[int]
    warnings: list[str] = field(default_factory=list)
    error: str | None = None
    seconds: float = 0.0
    unreadable: list[int] = field(default_factory=list)
    """Sweeps asked for that could not be read (an MCAP's corrupt chunk, a KTH room none of whose
    clouds reads; not processed)."""
    unreadable_why: list[str] = field(default_factory=list)
    """Why, one line each (naming the file), in the order of :attr:`unreadable` when known."""
    lost: list[str] = field(default_factory=list)
    """Damage that belongs to no sweep of the index (an MCAP's corrupt chunk that held a sweep
    marker, a KTH ``room.xml`` that does not parse), one line each."""
    notices: list[str] = field(default_factory=list)
    """Things to tell the user once per run (the built-in detector on a recording that is not the
    simulator's: :class:`hcviz.perception.detector.choice.DetectorChoice`)."""
    detector: Any = None
    """The :class:`~hcviz.perception.detector.choice.DetectorChoice` perception ran with."""
    restored: int = 0
    """Sweeps (counted in ``skipped``) whose rows of these parameters came back from the store's
    shelf (made before, replaced by another detector or other thresholds since) instead of perception."""
    timings: dict[str, float] = field(default_factory=dict)
    """Seconds spent per stage of this run: ``detector`` (loading it), ``decode`` (reading and
    decoding the sweeps, in the background thread when overlapped), ``decode_wait`` (perception
    waiting for a decoded sweep), ``perception``, ``store`` (the sweeps' transactions)."""
    camera_xy: dict[int, tuple[float, float]] = field(default_factory=dict)
    """The mean camera position (map xy) of each sweep perceived in this run (overlapped runs
    only): :func:`~hcviz.workflows.viewpoints.waypoint_positions` takes them instead of decoding those sweeps again."""

    @property
    def partial(self) -> bool:
        """Whether part of the recording could not be read (the CLI exits with status 3)."""
        return bool(self.unreadable or self.lost)

    def damage_line(self) -> str:
        """One line saying what could not be read ('' when nothing)."""
        parts = []
        if self.unreadable:
            ids = ", ".join(map(str, self.unreadable[:20])) + (", …" if len(self.unreadable) > 20 else "")
            first = f"; {self.unreadable_why[0]}" if self.unreadable_why else ""
            parts.append(f"{len(self.unreadable)} of {self.total} sweeps unreadable (sweeps {ids}{first})")
        if self.lost:
            parts.append(f"{len(self.lost)} unreadable parts without a known sweep ({self.lost[0]})")
        return "; ".join(parts)


def choose_detector_for(
    params: Params, recording: Any, *, simulated: bool | None = None
) -> tuple[Params, Any]:
    """``params`` with ``perception.detector`` made concrete for ``recording`` (``auto`` →
    ``builtin`` or the best pulled COCO model, :func:`hcviz.perception.detector.choice.choose_detector`)
    and the :class:`~hcviz.perception.detector.choice.DetectorChoice`. Idempotent: a concrete spec
    stays as it is, and so does ``auto`` where it means the built-in model (without a recording
    ``auto`` keys and loads the built-in model: :func:`hcviz.params.perception_hash`)."""
    import dataclasses

    from hcviz.perception.detector.choice import choose_detector

    choice = choose_detector(params.perception.detector, recording, simulated=simulated)
    # ``auto`` that means the built-in model stays ``auto``: it keys and loads the built-in model
    if choice.spec != params.perception.detector and not (
        choice.spec == "builtin" and choice.requested == "auto"
    ):
        params = dataclasses.replace(
            params, perception=dataclasses.replace(params.perception, detector=choice.spec)
        )
    return params, choice


def store_for(
    recording: Path, *, check: bool = True, source: Path | None = None, **kwargs: Any
) -> SQLiteStore:
    """The memory store beside a recording (PATH.mcap → PATH.hcdb), checked against the recording
    (:func:`check_recording`; ``source``: the file to check instead, e.g. the ``.NAME.part`` being
    written; nothing is checked when read-only or with ``check=False``)."""
    from hcviz.memory import SQLiteStore

    store = SQLiteStore.beside(Path(recording), **kwargs)
    if check:
        try:
            check_recording(store, Path(source or recording))
        except BaseException:
            store.close()
            raise
    return store


def check_recording(store: Store, recording: Path) -> None:
    """Make sure ``store`` holds the rows of this very recording (its fingerprint,
    :func:`hcviz.recording.fingerprint.reconcile`): the rows of a recording replaced under the
    same name go to the shelf (one line on stderr), so perception runs again; a grown recording
    keeps them. Every path that opens a recording's memory for perception comes through here."""
    import sys

    from hcviz.recording.fingerprint import reconcile

    line = reconcile(store, Path(recording))
    if line is not None:
        print(f"hcviz: {line}", file=sys.stderr)


def process_recording(
    recording: Path,
    params: Params,
    *,
    sweep_ids: Sequence[int] | None = None,
    progress: bool = True,
    on_sweep: Callable[[Any, int, int], None] | None = None,
    stop_event: threading.Event | None = None,
    detector: Any = None,
    topics: str | None = None,
    reader: Any = None,
    store: Store | None = None,
    overlap: bool = True,
    prefetch: int = 1,
) -> ProcessReport:
    """Run perception over the sweeps of a recording into its memory store, resuming.

    Sweeps already stored with the same perception parameters are skipped (a second run is
    instant). Rows made with other perception parameters are never deleted up front: a sweep's
    old rows are replaced, in the one transaction that writes its new ones, only when this run
    has processed it (so a failing or stopped run loses no cached sweep; reasoning reads only the
    rows of the current parameters, see :func:`analyse`). A store that cannot be written is
    refused (StoreError, one line) before any perception. A truncated recording is processed up
    to the break and the error is reported in ``ProcessReport.error``; sweeps in corrupt chunks
    are skipped and listed in ``ProcessReport.unreadable``. Stale temp files of killed writers
    in the recording's folder are removed first. ``topics``: see ``hcviz.recording.open.parse_topics``
    (default: ``params.perception.topics``; given, it replaces that field, cache key included).
    ``reader`` / ``store``: the recording and its store when the caller has them open already
    (:func:`run_selection`); a given store is left open.

    ``overlap`` (default): the next sweeps are read and decoded in a background thread while the
    current one is perceived (at most ``prefetch`` decoded sweeps wait, so memory stays bounded),
    and that thread starts before the detector loads; perception and the store's transactions
    stay in this thread, in the recording's order, so the rows and their ids are those of the
    sequential path (``overlap=False``, the benchmark's baseline).
    """
    from hcviz.io_util import remove_stale_temp_files
    from hcviz.perception.sweep import SweepPerception
    from hcviz.recording.open import open_recording

    started = time.perf_counter()
    recording = Path(recording)
    params = with_topics(params, topics)  # the topics are in the perception cache key
    topics = params.perception.topics or None
    params, choice = choose_detector_for(params, recording)  # auto → the detector for this recording
    remove_stale_temp_files(recording.parent)
    if reader is None:
        reader = open_recording(recording, topics=topics)
    index = reader.sweep_index()
    wanted = {s.sweep_id for s in index} if sweep_ids is None else set(int(s) for s in sweep_ids)
    phash = perception_hash(params.perception)
    own_store = store is None
    if store is None:
        store = store_for(recording, check=False)
    try:
        check_recording(store, recording)
        done = store.done_sweep_ids(phash) & wanted
        shelved = (store.shelved(phash) & wanted) - done
        if shelved:  # made with these parameters before (e.g. switching back to a detector)
            store.check_writable()
            done |= {sid for sid in sorted(shelved) if store.restore(sid, phash)}
        todo = {s.sweep_id for s in index if s.sweep_id in wanted and s.sweep_id not in done}
        report = ProcessReport(total=len(wanted), processed=0, skipped=len(done), sweep_ids=sorted(wanted))
        report.restored = len(shelved & done)
        report.detector = choice
        if choice.notice:
            report.notices.append(choice.notice)
        if not todo:
            report.lost = [d.describe() for d in reader.unaccounted_damage()]
            report.seconds = time.perf_counter() - started
            return report
        store.check_writable()
        timings = report.timings
        timings.update(detector=0.0, decode=0.0, decode_wait=0.0, perception=0.0, store=0.0)
        ahead = SweepPrefetch(reader, todo, prefetch) if overlap else None  # decodes while the detector loads
        try:
            t0 = time.perf_counter()
            if detector is None:
                from hcviz.perception.detector.plugins import load_detector_for

                detector = load_detector_for(params.perception)  # builtin or onnx:PATH
            perception = SweepPerception(params.perception, detector)
            timings["detector"] = time.perf_counter() - t0
        except BaseException:
            if ahead is not None:
                ahead.close(wait=False)
            raise
        bar = None
        if progress:
            from tqdm import tqdm

            bar = tqdm(total=len(todo), desc=f"perception {recording.name}", unit="sweep")

        def one(sweep: Any) -> None:
            record = perceive_and_store(perception, sweep, store, phash, report)
            if bar is not None:
                bar.update(1)
            if on_sweep is not None:
                on_sweep(record, report.processed + report.skipped, report.total)

        unreadable: dict[int, str] | None = None  # overlapped: what the reader had found by then
        try:
            if ahead is None:
                sweeps = iter(reader.sweeps(sweep_ids=todo))
                while True:
                    t0 = time.perf_counter()
                    try:
                        sweep = next(sweeps)
                    except StopIteration:
                        break
                    finally:
                        timings["decode"] += time.perf_counter() - t0
                    if stop_event is not None and stop_event.is_set():
                        break
                    one(sweep)
            else:
                t0 = time.perf_counter()
                for item in ahead:
                    timings["decode_wait"] += time.perf_counter() - t0
                    timings["decode"] += item.seconds
                    unreadable = item.unreadable
                    if item.error is not None:
                        raise item.error
                    if item.sweep is None or (stop_event is not None and stop_event.is_set()):
                        break
                    xy = camera_xy(item.sweep)
                    if xy is not None:
                        report.camera_xy[int(item.sweep.sweep_id)] = xy
                    one(item.sweep)
                    t0 = time.perf_counter()
        except RecordingError as exc:
            report.error = str(exc)
        except BaseException:
            if ahead is not None:
                ahead.close(wait=False)  # a daemon: an interrupted run does not wait for its decode
            raise
        finally:
            if bar is not None:
                bar.close()
        if ahead is not None:
            ahead.close()  # the reader is this thread's again
        if unreadable is None:
            unreadable = reader.unreadable
        report.unreadable = sorted(s for s in unreadable if s in todo)
        report.lost = [d.describe() for d in reader.unaccounted_damage()]
        report.unreadable_why = [unreadable[s] for s in report.unreadable]
        report.warnings.extend(report.unreadable_why)
        report.seconds = time.perf_counter() - started
        return report
    finally:
        if own_store:
            store.close()


def perceive_and_store(perception: Any, sweep: Any, store: Store, phash: str, report: ProcessReport) -> Any:
    """Perception of one sweep, its observations written to the store in one transaction; counts
    it and its warnings in ``report`` (and the seconds of each in ``report.timings``, when it has
    ``perception`` and ``store``); returns the stored :class:`~hcviz.memory.SweepRecord`."""
    from hcviz.memory import SweepRecord

    t0 = time.perf_counter()
    result = perception.process(sweep)
    t1 = time.perf_counter()
    record = SweepRecord(
        sweep_id=sweep.sweep_id,
        waypoint=sweep.waypoint,
        start_t=sweep.start_ns * 1e-9,
        end_t=sweep.end_ns * 1e-9,
        params_hash=phash,
        status="done",
    )
    store.write_sweep(record, result.observations, result.coverage_cells)
    if "store" in report.timings:
        report.timings["perception"] += t1 - t0
        report.timings["store"] += time.perf_counter() - t1
    report.processed += 1
    report.warnings.extend(f"sweep {sweep.sweep_id}: {w}" for w in [*sweep.warnings, *result.warnings])
    return record


# --------------------------------------------------------------------------------------------
# Analysis


def analyse(
    store: Store,
    params: Params,
    *,
    sweep_ids: Sequence[int] | None = None,
    reference: Sequence[Polygon] | None = None,
) -> Analysis:
    """:meth:`hcviz.analysis.analyser.Analyser.analyse` once over ``store`` (no cache kept)."""
    return Analyser(store).analyse(params, sweep_ids, reference)


# --------------------------------------------------------------------------------------------
# A selection end to end


@dataclass
class RunResult:
    """What :func:`run_selection` did and found."""

    params: Params
    sweep_ids: list[int]
    """The selected sweeps (``--window`` / ``--sweeps``, or all)."""
    report: ProcessReport
    analysis: Analysis
    index: list[Any]
    """The recording's sweep index (SweepInfo records)."""
    occupancy: Any = None
    """The recording's map (only with ``read_map=True``; None when it has none)."""
    viewpoints: Any = None
    """Each region's best viewpoints and the greedy cover (a ``ViewpointResult``; only with
    ``viewpoints=True`` and a map; None otherwise)."""
    profiles: Any = None
    """The regions' occupancy profiles (``hcviz.analysis.profiles.Profiles``; only with
    ``profiles=True``)."""


def run_selection(
    recording: Path,
    params: Params,
    *,
    window: str | None = None,
    sweeps: int | None = None,
    reference: Sequence[Polygon] | None = None,
    progress: bool = True,
    detector: Any = None,
    topics: str | None = None,
    read_map: bool = False,
    analyser: Analyser | None = None,
    viewpoints: bool = False,
    profiles: bool = False,
    store: Store | None = None,
    overlap: bool = True,
) -> RunResult:
    """Select sweeps (``window`` / ``sweeps``, see :func:`~hcviz.workflows.sweeps.select_sweeps`), run perception over
    them into the store (cached, resuming) and analyse them: what ``hcviz process``, ``evaluate``,
    ``export`` and ``experiment`` run. The recording and the store are opened once each. Notices
    and a recording error go to stderr. An empty selection raises :class:`HcvizError`.
    ``analyser``: the one to use (its caches kept; its store is replaced by this run's).
    ``viewpoints``: also read the map and the waypoints and compute where to watch each region
    from (:func:`run_viewpoints`; ``RunResult.viewpoints``, None without a map).
    ``profiles``: also compute the regions' occupancy profiles (``params.profiles``).
    ``store``: the memory to use (e.g. a PostGIS one, :func:`hcviz.memory.open.open_memory`; left
    open); default: the SQLite store beside the recording. ``overlap``: see
    :func:`process_recording` (False: the sequential path, and the viewpoints decode the
    waypoints' sweeps again instead of taking the camera positions perception saw)."""
    import sys

    from hcviz.recording.open import open_recording

    select_sweeps([], window=window, sweeps=sweeps)  # the options, before anything is read
    recording = Path(recording)
    params = with_topics(params, topics)  # ``topics`` or the params file's perception.topics
    topics = params.perception.topics or None
    params, choice = choose_detector_for(params, recording)  # auto → the detector for this recording
    reader = open_recording(recording, topics=topics)
    index = reader.sweep_index()
    ids = select_sweeps(index, window=window, sweeps=sweeps)
    if not ids:
        raise HcvizError(f"{recording}: the selection holds no sweep")
    own_store = store is None
    if store is None:
        store = store_for(recording)
    try:
        report = process_recording(
            recording,
            params,
            sweep_ids=ids,
            progress=progress,
            detector=detector,
            topics=topics,
            reader=reader,
            store=store,
            overlap=overlap,
        )
        report.detector = choice  # as asked (``auto``), not as process_recording saw it made concrete
        for notice in report.notices:
            print(f"hcviz: note: {notice}", file=sys.stderr)
        if report.error:
            print(f"warning: {report.error}", file=sys.stderr)
        analyser = analyser if analyser is not None else Analyser()
        walls_map = reader.read_map() if params.reasoning.clip_walls else None
        analysis = analyser.analyse(params, ids, reference, store=store, occupancy=walls_map)
        found = None
        if profiles:
            from hcviz.analysis.profiles import region_profiles

            found = region_profiles(store, analysis, params.profiles)
    finally:
        if own_store:
            store.close()
    occupancy = (
        walls_map if walls_map is not None else reader.read_map() if (read_map or viewpoints) else None
    )
    vp = None
    if viewpoints:
        vp = run_viewpoints(reader, index, occupancy, analysis, params, known=report.camera_xy)
        if vp is None and params.viewpoints.enabled:
            print(f"hcviz: note: {recording}: no occupancy map (/map): no viewpoints", file=sys.stderr)
    return RunResult(
        params=params,
        sweep_ids=list(ids),
        report=report,
        analysis=analysis,
        index=list(index),
        occupancy=occupancy,
        viewpoints=vp,
        profiles=found,
    )
