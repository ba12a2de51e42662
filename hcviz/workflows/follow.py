"""Perception of a recording that is still being written, each sweep as it completes
(``process --follow``, the app's live source)."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hcviz.analysis.analyser import Analyser, Analysis
from hcviz.errors import RecordingError
from hcviz.memory.store import Store
from hcviz.params import Params, perception_hash
from hcviz.workflows.process import (
    ProcessReport,
    RunResult,
    check_recording,
    choose_detector_for,
    perceive_and_store,
    store_for,
)
from hcviz.workflows.viewpoints import run_viewpoints

__all__ = ["FollowStatus", "follow_recording"]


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
    (``RunResult.viewpoints`` and ``.profiles``, as :func:`~hcviz.workflows.process.run_selection` computes them).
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
