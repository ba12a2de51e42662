"""The app on a recording that is still being written: :class:`LiveRecordingSource` follows the
growing MCAP (:class:`hcviz.recording.follow.RecordingFollower`); each sweep that completes in it
goes through perception into the memory (:func:`hcviz.workflows.follow.follow_recording`) and is announced
to the app's state, whose time range grows with it."""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from hcviz.app.perception_process import NICE
from hcviz.memory.store import Store
from hcviz.params import Params


class LiveRecordingSource:
    """A :class:`~hcviz.app.sources.DataSource` on a growing MCAP (``path``; a ``.NAME.part`` the
    simulator writes is followed through its rename to ``NAME``). The store, the reference regions
    and the parameter files go beside ``final`` (default ``NAME`` for a ``.NAME.part``, else
    ``path``). ``writer_alive``: whether the writer still runs (the demo's simulator).
    ``idle_timeout_s``: the following ends when the file has not grown for this long (a writer
    of unknown fate; None: until the writer closes the file or is gone)."""

    live = True
    simulated: bool | None = None
    """Whether the data is hcviz's simulator's (the demo says so before the file exists); None:
    the recording's own ``hcviz`` metadata decides (``--detector auto``)."""

    def __init__(
        self,
        path: Path,
        *,
        final: Path | None = None,
        writer_alive: Callable[[], bool] | None = None,
        poll_s: float = 0.5,
        idle_timeout_s: float | None = None,
    ) -> None:
        from hcviz.recording.follow import RecordingFollower, final_name

        self.path = Path(path)
        self.recording = Path(final or final_name(self.path) or self.path)
        self.follower = RecordingFollower(
            self.path,
            alt_path=self.recording if self.recording != self.path else None,
            writer_alive=writer_alive,
            poll_s=poll_s,
            idle_timeout_s=idle_timeout_s,
        )
        self.follower.poll()  # what is complete already is in the index from the start
        self.poll_s = float(poll_s)
        self.idle_timeout_s = idle_timeout_s
        self.in_process = True
        """Perception in a process of its own (never holding the app's GIL, as for a finished
        recording: :mod:`hcviz.app.perception_process`); False: in the calling thread (the old
        path). The app's state sets it."""
        self.perception_nice = NICE
        """The perception process' niceness increment."""
        self.perception_pids: list[int] = []
        """The pids of the perception processes :meth:`follow` started."""

    def sweep_index(self) -> list[Any]:
        return list(self.follower.index)

    def read_sweep(self, sweep_id: int) -> Any:
        return self.follower.read_sweep(sweep_id)

    def read_map(self) -> Any:
        return self.follower.read_map()

    def open_store(self) -> Store:
        from hcviz.workflows.process import store_for

        # checked against the file followed (a ``.NAME.part`` while written), not its final name
        return store_for(self.recording, source=self.follower.current_path())

    def process(
        self, params: Params, on_sweep: Callable[[Any, int, int], None], stop_event: threading.Event
    ) -> Any:
        return self.follow(params, on_sweep, stop_event)

    def follow(
        self,
        params: Params,
        on_sweep: Callable[[Any, int, int], None],
        stop_event: threading.Event,
        *,
        on_index: Callable[[Any], None] | None = None,
        on_status: Callable[[Any], None] | None = None,
    ) -> Any:
        """Perception of every sweep as it completes in the file, until the writer closes it
        (returns the :class:`~hcviz.workflows.process.ProcessReport`). With :attr:`in_process`,
        perception follows the file in a process of its own (:func:`follow_in_child`) while this
        source's follower keeps the app's index and status; else in the calling thread."""
        if self.in_process:
            return self._follow_in_process(params, on_sweep, stop_event, on_index, on_status)
        from hcviz.workflows.follow import follow_recording

        run = follow_recording(
            self.path,
            params,
            store_recording=self.recording,
            follower=self.follower,
            stop_event=stop_event,
            on_index=on_index,
            on_sweep=on_sweep,
            on_status=on_status,
        )
        return run.report

    def _follow_in_process(
        self,
        params: Params,
        on_sweep: Callable[[Any, int, int], None],
        stop_event: threading.Event,
        on_index: Callable[[Any], None] | None,
        on_status: Callable[[Any], None] | None,
    ) -> Any:
        """The child follows the file and perceives; this process's follower announces the sweeps
        (``on_index``) and the status, and tells the child when the writer is gone."""
        import multiprocessing as mp

        from hcviz.app.perception_process import run_in_process
        from hcviz.workflows.follow import FollowStatus

        writer_gone = mp.get_context("spawn").Event()
        done: set[int] = set()
        lock = threading.Lock()
        indexing_over = threading.Event()

        def status() -> None:
            if on_status is None:
                return
            f = self.follower
            with lock:
                waiting = [i for i in f.index if int(i.sweep_id) not in done]
            behind = time.time() - f.arrived[waiting[0].sweep_id] if waiting else 0.0
            on_status(
                FollowStatus(
                    len(f.index), len(f.index) - len(waiting), max(behind, 0.0), f.newest_ns, not f.ended
                )
            )

        def index() -> None:
            try:
                for info in self.follower.follow(indexing_over):
                    if on_index is not None:
                        on_index(info)
                    status()
            finally:
                if not self.follower.closed:  # the writer is gone (a closed file the child sees itself)
                    writer_gone.set()

        def sweep_stored(record: Any, n_done: int, n_total: int) -> None:
            with lock:
                done.add(int(record.sweep_id))
            on_sweep(record, n_done, max(n_total, len(self.follower.index)))
            status()

        indexer = threading.Thread(target=index, name="hcviz-live-index", daemon=True)
        indexer.start()
        kwargs = {
            "path": self.path,
            "params": params,
            "store_recording": self.recording,
            "alt_path": self.recording if self.recording != self.path else None,
            "poll_s": self.poll_s,
            "idle_timeout_s": self.idle_timeout_s,
            "writer_gone": writer_gone,
            "parent_pid": os.getpid(),
        }
        try:
            report = run_in_process(
                "hcviz.app.live_source:follow_in_child",
                kwargs,
                sweep_stored,
                stop_event,
                on_start=self.perception_pids.append,
                nice=self.perception_nice,
            )
        finally:
            indexing_over.set()
            indexer.join(timeout=5.0)
        status()
        return report


WRITING_WITHIN_S = 120.0
"""An MCAP without footer modified this recently is taken as being written (older: a recording cut
short, read up to its break as before); followed, it is taken as ended once it has not grown for
this long."""


def _recently_written(path: Path) -> bool:
    import time

    try:
        return time.time() - path.stat().st_mtime < WRITING_WITHIN_S
    except OSError:
        return False


def open_source(recording: Path, topics: str | None = None) -> Any:
    """The app's source of a recording argument: a :class:`LiveRecordingSource` when the file is
    still being written (no MCAP footer yet and written to in the last
    :data:`WRITING_WITHIN_S`, a ``.part`` file, or ``NAME`` absent while ``.NAME.part`` exists),
    else a :class:`~hcviz.app.sources.RecordingSource`."""
    from hcviz.app.sources import RecordingSource
    from hcviz.errors import HcvizError
    from hcviz.recording.follow import is_growing_recording

    recording = Path(recording)
    part = recording.with_name(f".{recording.name}.part")
    if not recording.exists() and part.exists():
        return LiveRecordingSource(part, final=recording, idle_timeout_s=WRITING_WITHIN_S)
    if recording.is_file() and is_growing_recording(recording) and _recently_written(recording):
        if topics:
            raise HcvizError(f"{recording}: --topics is not taken on a recording still being written")
        return LiveRecordingSource(recording, idle_timeout_s=WRITING_WITHIN_S)
    return RecordingSource(recording, topics=topics)


def follow_in_child(
    *,
    path: Path,
    params: Params,
    store_recording: Path,
    alt_path: Path | None,
    poll_s: float,
    idle_timeout_s: float | None,
    writer_gone: Any,
    parent_pid: int,
    on_sweep: Callable[[Any, int, int], None],
    stop_event: Any,
) -> Any:
    """In the perception process: :func:`~hcviz.workflows.follow.follow_recording` of the growing
    file until it is complete, the app says its writer is gone (``writer_gone``) or the app itself
    is gone (its pid no longer this process's parent: nothing would read what follows)."""
    from hcviz.workflows.follow import follow_recording

    def writer_alive() -> bool:
        return not writer_gone.is_set() and os.getppid() == parent_pid

    stop = threading.Event()

    def watch() -> None:
        while not stop.is_set():
            if stop_event.is_set() or os.getppid() != parent_pid:
                stop.set()
            time.sleep(0.2)

    threading.Thread(target=watch, name="hcviz-live-stop", daemon=True).start()
    try:
        run = follow_recording(
            Path(path),
            params,
            store_recording=Path(store_recording),
            alt_path=None if alt_path is None else Path(alt_path),
            writer_alive=writer_alive,
            stop_event=stop,
            on_sweep=on_sweep,
            poll_s=poll_s,
            idle_timeout_s=idle_timeout_s,
        )
    finally:
        stop.set()
    return run.report
