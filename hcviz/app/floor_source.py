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

from hcviz.errors import HcvizError, StoreError
from hcviz.memory.store import Store
from hcviz.params import Params
from hcviz.recording.types import SweepInfo


@dataclasses.dataclass(frozen=True)
class FloorSweepInfo(SweepInfo):
    """One sweep of the floor: a recording's SweepInfo with the memory-wide key as ``sweep_id``,
    and who made it (the robot, the recording's name in the memory)."""

    robot: str = ""
    recording: str = ""


class FloorSource:
    """A floor of the PostGIS memory at ``url`` as the app's :class:`~hcviz.app.sources.DataSource`.

    ``recording`` (optional) is added to the memory first (keyed by ``robot`` and ``floor``; its
    floor is the one shown). Without it ``floor`` names the floor (it may be left out when the
    memory has one). The index holds every sweep of the floor: a recording that is on this machine
    (its stored name is its resolved path) gives its own index, one that is not gives the sweeps
    stored of it (its observations are analysed; its clouds cannot be drawn)."""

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
        self._local = threading.local()
        self.refresh()

    def _map_frame(self) -> str | None:
        from hcviz.recording.open import open_recording

        assert self.recording is not None
        reader = open_recording(self.recording, topics=self.topics)
        frame = getattr(reader, "map_frame", None)
        return str(frame) if frame else None

    def _memory(self) -> Any:
        from hcviz.memory.postgis import PostGISStore

        return PostGISStore(self.store_url, floor=self.floor, readonly=True)

    def refresh(self) -> None:
        """Read the floor's recordings and their sweeps again (a recording added meanwhile)."""
        from hcviz.memory.postgis import SWEEP_SHIFT
        from hcviz.recording.open import open_recording

        with self._memory() as memory:
            self.recordings: dict[int, tuple[str, str, str]] = memory.recordings_by_id()
            stored = memory.sweeps()
        index: dict[int, FloorSweepInfo] = {}
        self.reachable: dict[int, Path] = {}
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

    # -- the DataSource protocol ------------------------------------------------------------------

    def sweep_index(self) -> list[Any]:
        return list(self._index)

    def robots(self) -> list[str]:
        """The robots with recordings of this floor, sorted."""
        return sorted({robot for _, robot, _ in self.recordings.values()})

    def recording_names(self) -> list[str]:
        """The recordings of this floor (their names in the memory), sorted."""
        return sorted(name for name, _, _ in self.recordings.values())

    def _reader(self, rid: int) -> Any:
        readers = getattr(self._local, "readers", None)
        if readers is None:
            readers = self._local.readers = {}
        if rid not in readers:
            from hcviz.recording.open import open_recording

            path = self.reachable.get(rid)
            if path is None:
                name, robot, _ = self.recordings.get(rid, ("?", "?", "?"))
                raise HcvizError(
                    f"{name}: robot {robot}'s recording is not on this machine (only its observations are in the memory)"
                )
            readers[rid] = open_recording(path, topics=self.topics)
        return readers[rid]

    def read_sweep(self, sweep_id: int) -> Any:
        """The sweep of memory-wide key ``sweep_id``, with its frames (from its recording file)."""
        from hcviz.memory.postgis import SWEEP_SHIFT

        key = int(sweep_id)
        return self._reader(key >> SWEEP_SHIFT).read_sweep(key & ((1 << SWEEP_SHIFT) - 1))

    def read_map(self) -> Any:
        """The map of the shown recording, else of the first recording of the floor on this machine."""
        order = sorted(self.reachable, key=lambda rid: (self.reachable[rid] != self._shown(), rid))
        for rid in order:
            occ = self._reader(rid).read_map()
            if occ is not None:
                return occ
        return None

    def _shown(self) -> Path | None:
        return None if self.recording is None else self.recording.resolve()

    def open_store(self) -> Store:
        """A read-only view of the floor: every robot's observations, keyed by sweep key."""
        return self._memory()

    def process(
        self, params: Params, on_sweep: Callable[[Any, int, int], None], stop_event: threading.Event
    ) -> Any:
        """Perception of every recording of the floor that is on this machine (the shown one
        first) into its part of the memory; ``on_sweep`` gets records keyed by sweep key."""
        from hcviz.memory.open import open_memory
        from hcviz.memory.postgis import SWEEP_SHIFT
        from hcviz.pipeline import process_recording

        report = None
        order = sorted(self.reachable, key=lambda rid: (self.reachable[rid] != self._shown(), rid))
        for rid in order:
            if stop_event.is_set():
                break
            name, robot, floor = self.recordings[rid]
            base = rid << SWEEP_SHIFT

            def keyed(record: Any, n_done: int, n_total: int, base: int = base) -> None:
                on_sweep(dataclasses.replace(record, sweep_id=base + int(record.sweep_id)), n_done, n_total)

            part = open_memory(self.store_url, self.reachable[rid], robot=robot, floor=floor)
            try:
                report = process_recording(
                    self.reachable[rid],
                    params,
                    progress=True,
                    on_sweep=keyed,
                    stop_event=stop_event,
                    topics=self.topics,
                    reader=self._reader(rid),
                    store=part,
                )
            finally:
                part.close()
            if getattr(report, "error", None):
                break
        return report
