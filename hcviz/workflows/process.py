"""The one-way data flow, wired: recording → perception → memory → reasoning → analysis.

The CLI (`process`, `evaluate`, `experiment`), the benchmarks and the app all call these functions;
nothing here imports viser.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from shapely.geometry import Polygon

from hcviz.analysis.analyser import Analyser, Analysis, analysis_summary, density_grid
from hcviz.errors import HcvizError, RecordingError
from hcviz.memory.store import Store
from hcviz.params import Params, perception_hash, with_topics
from hcviz.recording.types import SweepInfo

if TYPE_CHECKING:
    from hcviz.memory.sqlite import SQLiteStore

__all__ = [
    "Analyser",
    "Analysis",
    "ProcessReport",
    "RunResult",
    "analyse",
    "analysis_summary",
    "choose_detector_for",
    "check_recording",
    "density_grid",
    "fused_cloud",
    "paper_subset",
    "parse_time",
    "parse_window",
    "process_recording",
    "run_selection",
    "run_viewpoints",
    "select_sweeps",
    "store_for",
    "waypoint_positions",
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
        if detector is None:
            from hcviz.perception.detector.plugins import load_detector_for

            detector = load_detector_for(params.perception)  # builtin or onnx:PATH
        perception = SweepPerception(params.perception, detector)
        bar = None
        if progress:
            from tqdm import tqdm

            bar = tqdm(total=len(todo), desc=f"perception {recording.name}", unit="sweep")
        try:
            for sweep in reader.sweeps(sweep_ids=todo):
                if stop_event is not None and stop_event.is_set():
                    break
                record = perceive_and_store(perception, sweep, store, phash, report)
                if bar is not None:
                    bar.update(1)
                if on_sweep is not None:
                    on_sweep(record, report.processed + report.skipped, report.total)
        except RecordingError as exc:
            report.error = str(exc)
        finally:
            if bar is not None:
                bar.close()
        report.unreadable = sorted(s for s in reader.unreadable if s in todo)
        report.lost = [d.describe() for d in reader.unaccounted_damage()]
        report.unreadable_why = [reader.unreadable[s] for s in report.unreadable]
        report.warnings.extend(report.unreadable_why)
        report.seconds = time.perf_counter() - started
        return report
    finally:
        if own_store:
            store.close()


def perceive_and_store(perception: Any, sweep: Any, store: Store, phash: str, report: ProcessReport) -> Any:
    """Perception of one sweep, its observations written to the store in one transaction; counts
    it and its warnings in ``report``; returns the stored :class:`~hcviz.memory.SweepRecord`."""
    from hcviz.memory import SweepRecord

    result = perception.process(sweep)
    record = SweepRecord(
        sweep_id=sweep.sweep_id,
        waypoint=sweep.waypoint,
        start_t=sweep.start_ns * 1e-9,
        end_t=sweep.end_ns * 1e-9,
        params_hash=phash,
        status="done",
    )
    store.write_sweep(record, result.observations, result.coverage_cells)
    report.processed += 1
    report.warnings.extend(f"sweep {sweep.sweep_id}: {w}" for w in [*sweep.warnings, *result.warnings])
    return record


# --------------------------------------------------------------------------------------------
# Choosing sweeps and windows


def paper_subset(index: Sequence[Any], n: int = 16) -> list[int]:
    """``n`` sweep ids chosen the paper's way: spread over the recording so that every waypoint
    is visited, each at different times of day.

    Waypoints take turns (round robin, in order of first appearance); each pick is the sweep of
    that waypoint whose time of day is farthest (circularly) from the waypoint's earlier picks,
    ties broken by the day farthest from every earlier pick. Deterministic.
    """
    if n <= 0 or not index:
        return []
    by_wp: dict[str, list[Any]] = {}
    for s in index:
        by_wp.setdefault(s.waypoint, []).append(s)
    waypoints = list(by_wp)
    chosen: list[Any] = []
    chosen_tod: dict[str, list[float]] = {w: [] for w in waypoints}
    day_s = 86400.0
    t_start = min(s.start_ns for s in index) * 1e-9
    turn = 0
    while len(chosen) < min(n, len(index)):
        wp = waypoints[turn % len(waypoints)]
        turn += 1
        candidates = [s for s in by_wp[wp] if s not in chosen]
        if not candidates:
            if all(not [s for s in by_wp[w] if s not in chosen] for w in waypoints):
                break
            continue

        def key(s: Any, wp: str = wp) -> tuple[float, float, int]:
            t = s.start_ns * 1e-9
            tod = (t % day_s) / 3600.0
            gaps = [min(abs(tod - u), 24 - abs(tod - u)) for u in chosen_tod[wp]]
            tod_gap = min(gaps) if gaps else 12.0 - abs(tod - 12.0)  # first pick: near midday
            days = [abs(t - c.start_ns * 1e-9) / day_s for c in chosen]
            day_gap = min(days) if days else (t - t_start) / day_s
            return (round(tod_gap, 1), day_gap, -s.sweep_id)

        best = max(candidates, key=key)
        chosen.append(best)
        chosen_tod[wp].append(((best.start_ns * 1e-9) % day_s) / 3600.0)
    return sorted(s.sweep_id for s in chosen)


def parse_time(value: str, recording_start: float) -> float:
    """A time given as ISO 8601 or as seconds from the recording's start → epoch seconds."""
    value = value.strip()
    try:
        seconds = float(value)
    except ValueError:
        pass
    else:
        if not math.isfinite(seconds):
            raise HcvizError(f"window: {value!r} is not a finite time")
        return recording_start + seconds
    try:
        dt = datetime.fromisoformat(value.replace("Z", "+00:00"))
    except ValueError as exc:
        raise HcvizError(f"window: {value!r} is neither seconds from the start nor an ISO 8601 time") from exc
    if dt.tzinfo is None:
        dt = dt.replace(tzinfo=UTC)
    return dt.timestamp()


def parse_window(spec: str, recording_start: float) -> tuple[float, float]:
    """'T0,T1' → (t0, t1) epoch seconds."""
    parts = spec.split(",")
    if len(parts) != 2:
        raise HcvizError(f"window: expected T0,T1, got {spec!r}")
    t0, t1 = (parse_time(p, recording_start) for p in parts)
    if t1 < t0:
        raise HcvizError(f"window: end {parts[1]!r} is before start {parts[0]!r}")
    return t0, t1


def select_sweeps(index: Sequence[Any], *, window: str | None = None, sweeps: int | None = None) -> list[int]:
    """The sweep ids a `--window` or `--sweeps N` option selects (all when neither is given).

    The options are checked even when ``index`` is empty, so ``select_sweeps([], window=...,
    sweeps=...)`` validates them before anything is read."""
    if window is not None and sweeps is not None:
        raise HcvizError("give either --window or --sweeps, not both")
    if sweeps is not None and (isinstance(sweeps, bool) or not isinstance(sweeps, int) or sweeps < 1):
        raise HcvizError(f"--sweeps: must be an integer >= 1 (got {sweeps!r})")
    start = min(s.start_ns for s in index) * 1e-9 if index else 0.0
    window_s = None if window is None else parse_window(window, start)
    if not index:
        return []
    if sweeps is not None:
        return paper_subset(index, sweeps)
    if window_s is not None:
        t0, t1 = window_s
        return [s.sweep_id for s in index if t0 <= s.start_ns * 1e-9 <= t1]
    return [s.sweep_id for s in index]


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
) -> RunResult:
    """Select sweeps (``window`` / ``sweeps``, see :func:`select_sweeps`), run perception over
    them into the store (cached, resuming) and analyse them: what ``hcviz process``, ``evaluate``,
    ``export`` and ``experiment`` run. The recording and the store are opened once each. Notices
    and a recording error go to stderr. An empty selection raises :class:`HcvizError`.
    ``analyser``: the one to use (its caches kept; its store is replaced by this run's).
    ``viewpoints``: also read the map and the waypoints and compute where to watch each region
    from (:func:`run_viewpoints`; ``RunResult.viewpoints``, None without a map).
    ``profiles``: also compute the regions' occupancy profiles (``params.profiles``).
    ``store``: the memory to use (e.g. a PostGIS one, :func:`hcviz.memory.open.open_memory`; left
    open); default: the SQLite store beside the recording."""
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
        vp = run_viewpoints(reader, index, occupancy, analysis, params)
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


def waypoint_positions(reader: Any, index: Sequence[Any]) -> dict[str, tuple[float, float]]:
    """Where the robot stood at each waypoint (map xy): the mean camera position of the first
    readable sweep of each waypoint in ``index``. One sweep is read per waypoint."""
    out: dict[str, tuple[float, float]] = {}
    for info in index:
        wp = str(info.waypoint)
        if wp in out:
            continue
        try:
            sweep = reader.read_sweep(int(info.sweep_id))
        except (HcvizError, ValueError, OSError):
            continue  # unreadable: the waypoint's next sweep is tried
        if sweep.frames:
            xy = np.mean([f.T_map_camera[:2, 3] for f in sweep.frames], axis=0)
            out[wp] = (float(xy[0]), float(xy[1]))
    return out


def run_viewpoints(
    reader: Any, index: Sequence[Any], occupancy: Any, analysis: Analysis, params: Params
) -> Any:
    """Where to watch each final region of ``analysis`` from
    (:func:`hcviz.analysis.viewpoints.viewpoints_for_reasoning`) on ``occupancy``, reachable from
    the recording's waypoints; None without a map or with ``viewpoints.enabled`` off."""
    if occupancy is None or not params.viewpoints.enabled:
        return None
    from hcviz.analysis.viewpoints import viewpoints_for_reasoning

    robot = np.array(list(waypoint_positions(reader, index).values()), float).reshape(-1, 2)
    return viewpoints_for_reasoning(occupancy, analysis.reasoning, params.viewpoints, robot_xy=robot)


def fused_cloud(sweep: Any, stride: int = 8, max_range: float = 6.0) -> tuple[np.ndarray, np.ndarray]:
    """Map-frame points and their RGB colours of a sweep, every ``stride``-th pixel (for display)."""
    from hcviz.geometry import transform_points

    pts, cols = [], []
    for frame in sweep.frames:
        d = frame.depth[::stride, ::stride]
        rays = frame.intrinsics.ray_directions(stride)
        valid = np.isfinite(d) & (d > 0) & (d < max_range)
        p = rays[valid] * d[valid][:, None]
        pts.append(transform_points(frame.T_map_camera, p))
        cols.append(frame.color[::stride, ::stride][valid])
    if not pts:
        return np.zeros((0, 3)), np.zeros((0, 3), np.uint8)
    return np.concatenate(pts).astype(np.float32), np.concatenate(cols).astype(np.uint8)


# --------------------------------------------------------------------------------------------
# Following a recording that is still being written


@dataclass
class FollowStatus:
    """Where the following of a growing recording stands (what the app shows as "live")."""

    seen: int
    """Complete sweeps in the file so far."""
    done: int
    """Of those, through perception (this run or cached)."""
    behind_s: float
    """Wall seconds since the oldest sweep not yet through perception completed in the file (0
    when perception has caught up)."""
    newest_ns: int
    """The newest log time in the file."""
    live: bool
    """Still following (the writer has not finished the file)."""

    @property
    def queued(self) -> int:
        """Sweeps in the file waiting for perception."""
        return self.seen - self.done


def _followed_file(follower: Any, stop_event: threading.Event | None, wait_s: float = 10.0) -> Path:
    """The file a follower reads, once it exists (waiting up to ``wait_s`` for a writer starting
    beside it): what ``--detector auto`` decides from."""
    deadline = time.monotonic() + wait_s
    path = Path(follower.current_path())
    while not path.exists() and time.monotonic() < deadline:
        if stop_event is not None and stop_event.is_set():
            break
        time.sleep(0.05)
        path = Path(follower.current_path())
    return path


def follow_recording(
    recording: Path,
    params: Params,
    *,
    store_recording: Path | None = None,
    alt_path: Path | None = None,
    writer_alive: Callable[[], bool] | None = None,
    stop_event: threading.Event | None = None,
    on_index: Callable[[Any], None] | None = None,
    on_sweep: Callable[[Any, int, int], None] | None = None,
    on_status: Callable[[FollowStatus], None] | None = None,
    on_analysis: Callable[[Analysis, list[int]], None] | None = None,
    detector: Any = None,
    poll_s: float = 0.25,
    idle_timeout_s: float | None = None,
    follower: Any = None,
    with_outputs: bool = False,
    store: Store | None = None,
) -> RunResult:
    """Perception of each sweep of a growing MCAP as it completes, into the memory store
    (resuming: sweeps stored with the same perception parameters are skipped), until the writer
    closes the file, the writer is gone (``writer_alive``), the file stops growing
    (``idle_timeout_s``) or ``stop_event`` is set; then the analysis of every stored sweep.

    ``store_recording``: the recording the store is beside (default: ``recording``, or ``NAME``
    for a ``.NAME.part`` being written). ``alt_path``: the name the file will have once complete. Callbacks:
    ``on_index(info)`` when a sweep completes in the file, ``on_sweep(record, done, seen)`` when
    it is stored (or found cached), ``on_status(FollowStatus)`` after each, and
    ``on_analysis(analysis, ids)`` with the analysis refreshed after each stored sweep.
    ``follower``: a :class:`~hcviz.recording.follow.RecordingFollower` the caller made (the app's
    source, which reads sweeps through it too); then the options of the follower are its own.
    ``with_outputs``: also the regions' best viewpoints and occupancy profiles at the end
    (``RunResult.viewpoints`` and ``.profiles``, as :func:`run_selection` computes them).
    ``store``: the memory to write (e.g. the recording's part of a PostGIS memory; left open),
    default the SQLite store beside ``store_recording``."""
    from hcviz.perception.sweep import SweepPerception
    from hcviz.recording.follow import RecordingFollower, final_name

    own_follower = follower is None
    if follower is None:
        follower = RecordingFollower(
            recording,
            alt_path=alt_path,
            writer_alive=writer_alive,
            poll_s=poll_s,
            idle_timeout_s=idle_timeout_s,
        )
    params, choice = choose_detector_for(params, _followed_file(follower, stop_event))
    phash = perception_hash(params.perception)
    report = ProcessReport(total=0, processed=0, skipped=0, sweep_ids=[], detector=choice)
    if choice.notice:
        report.notices.append(choice.notice)
    analyser = Analyser()
    ids: list[int] = []
    own_store = store is None
    if store is None:
        store = store_for(Path(store_recording or final_name(Path(recording)) or recording), check=False)

    def status() -> None:
        if on_status is None:
            return
        waiting = follower.index[len(ids) :]
        behind = time.time() - follower.arrived[waiting[0].sweep_id] if waiting else 0.0
        on_status(
            FollowStatus(
                len(follower.index), len(ids), max(behind, 0.0), follower.newest_ns, not follower.ended
            )
        )

    def checked() -> bool:
        """Whether the followed file (once it exists) was checked against the store."""
        path = follower.current_path()
        if not path.exists():
            return False
        check_recording(store, path)
        return True

    try:
        fingerprinted = checked()
        done = store.done_sweep_ids(phash)
        # the detector loads while the first sweep is being written (not after it arrived)
        store.check_writable()
        if detector is None:
            from hcviz.perception.detector.plugins import load_detector_for

            detector = load_detector_for(params.perception)
        perception = SweepPerception(params.perception, detector)
        for info in follower.follow(stop_event):
            if not fingerprinted and checked():  # the file appeared after the start
                fingerprinted, done = True, store.done_sweep_ids(phash)
            sid = int(info.sweep_id)
            report.total += 1
            report.sweep_ids.append(sid)
            if on_index is not None:
                on_index(info)
            from hcviz.memory import SweepRecord

            record = SweepRecord(sid, info.waypoint, info.start_ns * 1e-9, info.end_ns * 1e-9, phash, "done")
            if sid in done:
                report.skipped += 1
            else:
                try:
                    sweep = follower.read_sweep(sid)
                except RecordingError as exc:
                    report.unreadable.append(sid)
                    report.unreadable_why.append(str(exc))
                    report.warnings.append(str(exc))
                    ids.append(sid)
                    status()
                    continue
                record = perceive_and_store(perception, sweep, store, phash, report)
            ids.append(sid)
            if on_sweep is not None:
                on_sweep(record, len(ids), len(follower.index))
            if on_analysis is not None and sid not in report.unreadable:
                stored = [i for i in ids if i not in report.unreadable]
                on_analysis(
                    analyser.analyse(params, stored, None, store=store, store_version=len(ids)), stored
                )
            status()
        report.warnings.extend(follower.warnings)
        report.error = follower.truncation
        report.lost = [
            d.describe()
            for d in follower.damage
            if not any(d.overlaps(i.start_ns, i.end_ns) for i in follower.index)
        ]
        stored = [i for i in ids if i not in report.unreadable]
        analysis = analyser.analyse(params, stored, None, store=store, store_version=len(ids) + 1)
        status()
        vp = found = None
        if with_outputs:  # the viewpoints and the profiles, as run_selection gives them
            from hcviz.analysis.profiles import region_profiles

            found = region_profiles(store, analysis, params.profiles)
            if params.viewpoints.enabled:
                vp = run_viewpoints(follower, list(follower.index), follower.read_map(), analysis, params)
    finally:
        if own_store:
            store.close()
        if own_follower:
            follower.close()
    return RunResult(
        params=params,
        sweep_ids=stored,
        report=report,
        analysis=analysis,
        index=list(follower.index),
        viewpoints=vp,
        profiles=found,
    )


# --------------------------------------------------------------------------------------------
# Many recordings, one memory


def expand_recordings(paths: Sequence[Path]) -> list[Path]:
    """The recordings a ``process`` command names: each path, or the ``*.mcap`` files of a folder
    that is not itself a recording (no rosbag2 ``metadata.yaml``, no KTH ``room.xml`` inside; a
    folder with none of these stays itself, and opening it says why it is not a recording)."""
    out: list[Path] = []
    for p in map(Path, paths):
        if p.is_dir() and not (p / "metadata.yaml").exists() and not any(p.rglob("room.xml")):
            found = sorted(p.glob("*.mcap"))
            # a folder of no recordings is given to the reader, which says what it is not
            out.extend(found or [p])
        else:
            out.append(p)
    return out


@dataclass(frozen=True)
class FloorSweepInfo(SweepInfo):
    """One sweep of a floor of a shared memory: a recording's SweepInfo with the memory-wide
    sweep key as ``sweep_id``, and who made it (the robot, the recording's name in the memory)."""

    robot: str = ""
    recording: str = ""


class FloorReader:
    """The recordings of one floor of the PostGIS memory at ``url``, read as one recording: sweep
    ids are memory-wide sweep keys (``recording_id << SWEEP_SHIFT | sweep_id``).

    The index holds every sweep of the floor: a recording that is on this machine (its stored
    name is its resolved path) gives its own index, one that is not gives the sweeps stored of it
    (its observations are analysed; its frames cannot be read). ``first``: the recording whose
    map :meth:`read_map` prefers. One reader per recording and thread."""

    def __init__(self, url: str, floor: str, *, topics: str | None = None, first: Path | None = None) -> None:
        self.url, self.floor, self.topics = url, floor, topics
        self.first = None if first is None else Path(first).resolve()
        self._local = threading.local()
        self.refresh()

    def refresh(self) -> None:
        """Read the floor's recordings and their sweeps again (a recording added meanwhile)."""
        from hcviz.memory.postgis import SWEEP_SHIFT, PostGISStore
        from hcviz.recording.open import open_recording

        with PostGISStore(self.url, floor=self.floor, readonly=True) as memory:
            self.recordings: dict[int, tuple[str, str, str]] = memory.recordings_by_id()
            stored = memory.sweeps()
        index: dict[int, FloorSweepInfo] = {}
        self.reachable: dict[int, Path] = {}
        """recording_id → its file, for the floor's recordings that are on this machine."""
        for rid, (name, robot, _floor) in sorted(self.recordings.items()):
            path = Path(name)
            if not path.is_file():
                continue
            try:
                own = open_recording(path, topics=self.topics).sweep_index()
            except HcvizError:
                continue  # unreadable here: its stored sweeps stand in
            self.reachable[rid] = path
            for s in own:
                key = rid << SWEEP_SHIFT | int(s.sweep_id)
                index[key] = FloorSweepInfo(
                    key, str(s.waypoint), int(s.start_ns), int(s.end_ns), str(s.pattern), robot, name
                )
        for rec in stored:
            rid = int(rec.sweep_id) >> SWEEP_SHIFT
            if rec.sweep_id in index or rid not in self.recordings:
                continue
            name, robot, _floor = self.recordings[rid]
            start, end = round(rec.start_t * 1e9), round(rec.end_t * 1e9)
            index[rec.sweep_id] = FloorSweepInfo(
                rec.sweep_id, rec.waypoint, start, end, robot=robot, recording=name
            )
        self._index = sorted(index.values(), key=lambda s: (s.start_ns, s.sweep_id))

    def sweep_index(self) -> list[FloorSweepInfo]:
        return list(self._index)

    def robots(self) -> list[str]:
        """The robots with recordings of this floor, sorted."""
        return sorted({robot for _, robot, _ in self.recordings.values()})

    def recording_names(self) -> list[str]:
        """The recordings of this floor (their names in the memory), sorted."""
        return sorted(name for name, _, _ in self.recordings.values())

    def in_order(self) -> list[int]:
        """The ids of the recordings on this machine, ``first`` first."""
        return sorted(self.reachable, key=lambda rid: (self.reachable[rid] != self.first, rid))

    def reader(self, recording_id: int) -> Any:
        """This thread's reader of one of the floor's recordings (HcvizError: not on this machine)."""
        readers = getattr(self._local, "readers", None)
        if readers is None:
            readers = self._local.readers = {}
        if recording_id not in readers:
            from hcviz.recording.open import open_recording

            path = self.reachable.get(recording_id)
            if path is None:
                name, robot, _ = self.recordings.get(recording_id, ("?", "?", "?"))
                raise HcvizError(
                    f"{name}: robot {robot}'s recording is not on this machine "
                    "(only its observations are in the memory)"
                )
            readers[recording_id] = open_recording(path, topics=self.topics)
        return readers[recording_id]

    def read_sweep(self, sweep_id: int) -> Any:
        """The sweep of memory-wide key ``sweep_id``, with its frames (from its recording's file)."""
        from hcviz.memory.postgis import SWEEP_SHIFT

        key = int(sweep_id)
        return self.reader(key >> SWEEP_SHIFT).read_sweep(key & ((1 << SWEEP_SHIFT) - 1))

    def read_map(self) -> Any:
        """The map of ``first``, else of the first recording of the floor on this machine that has one."""
        for rid in self.in_order():
            occupancy = self.reader(rid).read_map()
            if occupancy is not None:
                return occupancy
        return None


@dataclass
class FloorResult:
    """The regions of one floor from every robot's and recording's observations in the memory."""

    floor: str
    recordings: list[tuple[str, str, str]]
    """(recording, robot, floor) of the memory's recordings on this floor."""
    analysis: Analysis
    profiles: Any = None
    """The regions' occupancy profiles (``hcviz.analysis.profiles.Profiles``)."""
    viewpoints: Any = None
    """Where to watch each region from (``ViewpointResult``; None without a map)."""


def process_fleet(
    recordings: Sequence[Path],
    params: Params,
    url: str,
    *,
    robot: str | None = None,
    floor: str | None = None,
    progress: bool = True,
    detector: Any = None,
    topics: str | None = None,
) -> tuple[list[ProcessReport], list[FloorResult]]:
    """Perception of every recording into the PostGIS memory at ``url`` (rows keyed by the
    recording, ``robot`` — default ``robot`` — and ``floor`` — default the recording's map frame),
    then the regions of each floor touched from all observations of that floor in the memory
    (every robot and recording stored there, made with these perception parameters)."""
    from hcviz.memory.open import open_memory
    from hcviz.memory.postgis import DEFAULT_FLOOR, PostGISStore
    from hcviz.recording.open import open_recording

    params = with_topics(params, topics)
    if recordings:  # one detector for the fleet (a floor's regions read one perception's rows)
        params, _choice = choose_detector_for(params, recordings[0])
    reports: list[ProcessReport] = []
    floors: list[str] = []
    for rec in recordings:
        reader = open_recording(Path(rec), topics=params.perception.topics or None)
        rec_floor = floor or str(getattr(reader, "map_frame", "") or DEFAULT_FLOOR)
        store = open_memory(url, rec, robot=robot, floor=rec_floor)
        try:
            reports.append(
                process_recording(
                    Path(rec), params, progress=progress, detector=detector, reader=reader, store=store
                )
            )
            stored_floor = getattr(store, "floor", rec_floor)
        finally:
            store.close()
        if stored_floor not in floors:
            floors.append(stored_floor)
    from hcviz.analysis.profiles import region_profiles

    results = []
    for f in floors:
        with PostGISStore(url, floor=f, readonly=True) as view:
            analysis = Analyser(view).analyse(params)
            profiles = region_profiles(view, analysis, params.profiles)
            result = FloorResult(f, view.recordings(), analysis, profiles)
        floor_reader = FloorReader(url, f, topics=params.perception.topics or None)
        index = floor_reader.sweep_index()
        result.viewpoints = run_viewpoints(floor_reader, index, floor_reader.read_map(), analysis, params)
        results.append(result)
    return reports, results
