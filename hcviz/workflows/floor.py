"""A floor of the shared (PostGIS) memory read as one recording: the sweeps of every robot's
recordings of it (what ``hcviz view --store postgresql://…`` shows and ``process`` of several
recordings finds viewpoints on)."""

from __future__ import annotations

import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hcviz.errors import HcvizError
from hcviz.recording.types import SweepInfo

__all__ = ["FloorReader", "FloorSweepInfo"]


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
