"""The app on a recording that is still being written: :class:`LiveRecordingSource` follows the
growing MCAP (:class:`hcviz.recording.follow.RecordingFollower`); each sweep that completes in it
goes through perception into the memory (:func:`hcviz.workflows.follow.follow_recording`) and is announced
to the app's state, whose time range grows with it."""

from __future__ import annotations

import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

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
        (returns the :class:`~hcviz.workflows.process.ProcessReport`)."""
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
