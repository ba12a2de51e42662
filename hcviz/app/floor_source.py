"""The app on a floor of a shared PostGIS memory: every robot's and recording's sweeps of that
floor in one index (sweep ids are the memory-wide sweep keys), a robot/recording filter on the
selection (:meth:`hcviz.app.state.AppState.set_sweep_filter`), perception of the recordings that
are on this machine into their part of the memory."""

from __future__ import annotations

import dataclasses
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

from hcviz.errors import StoreError
from hcviz.memory.store import Store
from hcviz.params import Params


class FloorSource:
    """A floor of the PostGIS memory at ``url`` as the app's :class:`~hcviz.app.sources.DataSource`
    (the sweeps as :class:`hcviz.workflows.floor.FloorReader` reads them, keyed by sweep key).

    ``recording`` (optional) is added to the memory first (keyed by ``robot`` and ``floor``; its
    floor is the one shown, its map is drawn). Without it ``floor`` names the floor (it may be
    left out when the memory has one)."""

    def __init__(
        self,
        url: str,
        *,
        recording: Path | None = None,
        floor: str | None = None,
        robot: str | None = None,
        topics: str | None = None,
    ) -> None:
        from hcviz.memory.open import open_memory
        from hcviz.memory.postgis import PostGISStore
        from hcviz.workflows.floor import FloorReader

        self.store_url = url
        self.topics = topics
        self.recording = None if recording is None else Path(recording)
        if self.recording is not None:
            part = open_memory(url, self.recording, robot=robot, floor=floor or self._map_frame())
            try:
                floor = str(getattr(part, "floor", floor))
            finally:
                part.close()
        with PostGISStore(url, readonly=True) as memory:
            floors = memory.floors()
        if floor is None:
            if len(floors) != 1:
                have = ", ".join(floors) or "none"
                raise StoreError(f"{url}: give --floor (the memory has floors: {have})")
            floor = floors[0]
        elif floor not in floors:
            raise StoreError(f"floor {floor!r} is not in the memory (it has: {', '.join(floors) or 'none'})")
        self.floor: str = floor
        self.reader = FloorReader(url, floor, topics=topics, first=self.recording)

    def _map_frame(self) -> str | None:
        from hcviz.recording.open import open_recording

        assert self.recording is not None
        frame = getattr(open_recording(self.recording, topics=self.topics), "map_frame", None)
        return str(frame) if frame else None

    # -- the DataSource protocol ------------------------------------------------------------------

    def sweep_index(self) -> list[Any]:
        return self.reader.sweep_index()

    def robots(self) -> list[str]:
        """The robots with recordings of this floor, sorted."""
        return self.reader.robots()

    def recording_names(self) -> list[str]:
        """The recordings of this floor (their names in the memory), sorted."""
        return self.reader.recording_names()

    def read_sweep(self, sweep_id: int) -> Any:
        return self.reader.read_sweep(sweep_id)

    def read_map(self) -> Any:
        return self.reader.read_map()

    def open_store(self) -> Store:
        """A read-only view of the floor: every robot's observations, keyed by sweep key."""
        from hcviz.memory.postgis import PostGISStore

        return PostGISStore(self.store_url, floor=self.floor, readonly=True)

    def process(
        self, params: Params, on_sweep: Callable[[Any, int, int], None], stop_event: threading.Event
    ) -> Any:
        """Perception of every recording of the floor that is on this machine (the shown one
        first) into its part of the memory; ``on_sweep`` gets records keyed by sweep key."""
        from hcviz.memory.open import open_memory
        from hcviz.memory.postgis import SWEEP_SHIFT
        from hcviz.workflows.process import process_recording

        report = None
        for rid in self.reader.in_order():
            if stop_event.is_set():
                break
            _name, robot, floor = self.reader.recordings[rid]
            base = rid << SWEEP_SHIFT

            def keyed(record: Any, n_done: int, n_total: int, base: int = base) -> None:
                on_sweep(dataclasses.replace(record, sweep_id=base + int(record.sweep_id)), n_done, n_total)

            path = self.reader.reachable[rid]
            part = open_memory(self.store_url, path, robot=robot, floor=floor)
            try:
                report = process_recording(
                    path,
                    params,
                    progress=True,
                    on_sweep=keyed,
                    stop_event=stop_event,
                    topics=self.topics,
                    reader=self.reader.reader(rid),
                    store=part,
                )
            finally:
                part.close()
            if getattr(report, "error", None):
                break
        return report
