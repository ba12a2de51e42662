"""Where the app's data comes from: the :class:`DataSource` protocol and :class:`RecordingSource`
(a recording on disk, perception through ``hcviz.workflows.process``, the store beside it); a floor of a
shared PostGIS memory is :class:`hcviz.app.floor_source.FloorSource`."""

from __future__ import annotations

import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any, Protocol

from hcviz.app.perception_process import NICE
from hcviz.memory.store import Store
from hcviz.params import Params


class DataSource(Protocol):
    """What the app reads: a recording with its memory store (or a stand-in in tests).

    A source of a recording still being written (:class:`hcviz.app.live_source.LiveRecordingSource`)
    also has ``live = True`` and ``follow(params, on_sweep, stop_event, on_index=, on_status=)``:
    the app's state calls that instead of :meth:`process`, and its index grows with each sweep."""

    @property
    def recording(self) -> Path | None:
        """The recording's file (None for a stand-in without one)."""
        ...

    def sweep_index(self) -> list[Any]:
        """SweepInfo-like records (sweep_id, waypoint, start_ns, end_ns), in time order."""
        ...

    def read_sweep(self, sweep_id: int) -> Any:
        """The Sweep (frames with colour, depth, poses)."""
        ...

    def read_map(self) -> Any:
        """The OccupancyMap, or None."""
        ...

    def open_store(self) -> Store:
        """A new connection to the memory store (one per thread)."""
        ...

    def process(
        self, params: Params, on_sweep: Callable[[Any, int, int], None], stop_event: threading.Event
    ) -> Any:
        """Run perception over every sweep into the store, calling ``on_sweep`` after each."""
        ...


class RecordingSource:
    """A recording on disk, perception through ``hcviz.workflows.process``, the store beside it."""

    def __init__(self, recording: Path, topics: str | None = None) -> None:
        from hcviz.recording.open import open_recording

        self.recording = Path(recording)
        self.topics = topics
        self._reader_cls = open_recording
        self._index = open_recording(self.recording, topics=topics).sweep_index()
        self._local = threading.local()
        self.in_process = False
        """Perception in a process of its own (never holding the app's GIL); False: in the calling
        thread (the old path). The app's state sets it (its default: the process)."""
        self.perception_nice = NICE
        """The perception process' niceness increment (0: the app's priority, the old child)."""
        self.perception_pids: list[int] = []
        """The pids of the perception processes :meth:`process` started."""

    def _reader(self) -> Any:
        reader = getattr(self._local, "reader", None)
        if reader is None:
            reader = self._local.reader = self._reader_cls(self.recording, topics=self.topics)
        return reader

    def sweep_index(self) -> list[Any]:
        return list(self._index)

    def read_sweep(self, sweep_id: int) -> Any:
        return self._reader().read_sweep(sweep_id)

    def read_map(self) -> Any:
        return self._reader().read_map()

    def open_store(self) -> Store:
        from hcviz.workflows.process import store_for

        return store_for(self.recording)

    def process(
        self, params: Params, on_sweep: Callable[[Any, int, int], None], stop_event: threading.Event
    ) -> Any:
        """:func:`hcviz.workflows.process.process_recording` of the recording: in a process of its own when
        :attr:`in_process` (:func:`hcviz.app.perception_process.run_in_process`; ``on_sweep`` is
        called here all the same), else in the calling thread."""
        kwargs: dict[str, Any] = {
            "recording": self.recording,
            "params": params,
            "progress": True,
            "topics": self.topics,
        }
        if self.in_process:
            from hcviz.app.perception_process import run_in_process

            return run_in_process(
                "hcviz.workflows.process:process_recording",
                kwargs,
                on_sweep,
                stop_event,
                on_start=self.perception_pids.append,
                nice=self.perception_nice,
            )
        from hcviz.workflows.process import process_recording

        return process_recording(on_sweep=on_sweep, stop_event=stop_event, **kwargs)
