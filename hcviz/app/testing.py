"""A stand-in data source for the app's tests and benchmark: a month of synthetic observations
(``hcviz.reasoning.synthetic.synthetic_month``) in an in-memory store, tiny synthetic sweeps, and a
"perception" that commits the stored sweeps one by one. No recording, no detector, no viser.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from hcviz.geometry import R_LINK_OPTICAL, CameraIntrinsics, make_pose, rot_z
from hcviz.memory.store import floor_cells
from hcviz.observations import ObservationBatch
from hcviz.params import Params, perception_hash
from hcviz.recording.types import Frame, OccupancyMap, Sweep, SweepInfo


@dataclass(frozen=True)
class _Record:
    sweep_id: int
    waypoint: str
    start_t: float
    end_t: float


class MemoryStore:
    """The part of the store protocol the app uses, over one in-memory batch."""

    def __init__(self, source: FakeSource) -> None:
        self._src = source

    def done_sweep_ids(self, params_hash: str) -> set[int]:
        with self._src.lock:
            return set(self._src.done) if params_hash == self._src.phash else set()

    def query(self, kind: Any = None, *, sweep_ids: Sequence[int] | None = None, **_: Any) -> ObservationBatch:
        b = self._src.batch
        mask = np.ones(len(b), bool)
        if kind is not None:
            kinds = [kind] if isinstance(kind, str) else list(kind)
            mask &= np.isin(b.kind.astype(str), kinds)
        if sweep_ids is not None:
            mask &= np.isin(b.sweep_id, np.asarray(list(sweep_ids), np.int64))
        return b.select(mask)

    def coverage(self, sweep_ids: Sequence[int] | None = None, **_: Any) -> tuple[np.ndarray, float]:
        res = 0.1
        ids = self._src.sweep_ids if sweep_ids is None else list(sweep_ids)
        wps = {self._src.waypoint_of[i] for i in ids if i in self._src.waypoint_of}
        cells = [self._src.cells[w] for w in wps]
        if not cells:
            return np.zeros((0, 2), np.int32), res
        return floor_cells((np.concatenate(cells) + 0.5) * res, res), res

    def close(self) -> None:
        pass


class FakeSource:
    """A :class:`~hcviz.app.state.DataSource` without a recording."""

    def __init__(self, *, sweeps: int = 120, seed: int = 0, recording: Path | None = None,
                 done: Sequence[int] | None = None, process_delay: float = 0.0, image_size: tuple[int, int] = (64, 48),
                 frames_per_sweep: int = 3) -> None:
        from hcviz.reasoning.synthetic import _WAYPOINTS, SIZE, synthetic_month

        self.recording = None if recording is None else Path(recording)
        self.batch = synthetic_month(sweeps=sweeps, seed=seed)
        self.lock = threading.Lock()
        self.phash = perception_hash(Params().perception)
        ids, first = np.unique(self.batch.sweep_id, return_index=True)
        t_first = {int(i): float(self.batch.t[self.batch.sweep_id == i].min()) for i in ids}
        self.sweep_ids = [int(s) for s in range(sweeps)]
        self.waypoint_of = {s: f"WayPoint{s % len(_WAYPOINTS) + 1}" for s in self.sweep_ids}
        self.wp_xy = {f"WayPoint{i + 1}": xy for i, xy in enumerate(_WAYPOINTS)}
        day = 86400.0
        self.index = [SweepInfo(s, self.waypoint_of[s], int(t_first.get(s, 1.7e9 + s / sweeps * 30 * day) * 1e9),
                                int((t_first.get(s, 1.7e9 + s / sweeps * 30 * day) + 60) * 1e9), "medium")
                      for s in self.sweep_ids]
        self.done: set[int] = set(done) if done is not None else set()
        self.process_delay = process_delay
        self.image_size = image_size
        self.frames_per_sweep = frames_per_sweep
        self.size = SIZE
        self.cells: dict[str, np.ndarray] = {}
        ix, iy = np.meshgrid(np.arange(int(SIZE[0] * 10)), np.arange(int(SIZE[1] * 10)))
        allc = np.column_stack([ix.ravel(), iy.ravel()]).astype(np.int32)
        centres = (allc + 0.5) * 0.1
        for w, (x, y) in self.wp_xy.items():
            self.cells[w] = allc[np.hypot(centres[:, 0] - x, centres[:, 1] - y) < 5.0]
        self.process_calls = 0
        self.read_calls = 0

    def sweep_index(self) -> list[Any]:
        return list(self.index)

    def read_map(self) -> OccupancyMap:
        res = 0.1
        rows, cols = int(self.size[1] / res), int(self.size[0] / res)
        grid = np.zeros((rows, cols), np.int8)
        grid[0, :] = grid[-1, :] = grid[:, 0] = grid[:, -1] = 100
        return OccupancyMap(grid, res, (0.0, 0.0))

    def read_sweep(self, sweep_id: int) -> Sweep:
        self.read_calls += 1
        info = self.index[int(sweep_id)]
        x, y = self.wp_xy[info.waypoint]
        w, h = self.image_size
        k = CameraIntrinsics.xtion(w, h)
        rng = np.random.default_rng(sweep_id)
        frames = []
        for i in range(self.frames_per_sweep):
            yaw = 2 * np.pi * i / self.frames_per_sweep
            t = make_pose(rot_z(yaw) @ R_LINK_OPTICAL, np.array([x, y, 1.3]))
            color = rng.integers(0, 255, (h, w, 3), dtype=np.uint8)
            depth = np.full((h, w), 2.5, np.float32)
            frames.append(Frame(info.start_ns + i, color, depth, k, t, index=i))
        return Sweep(info.sweep_id, info.waypoint, info.start_ns, info.end_ns, frames, pattern="medium")

    def open_store(self) -> MemoryStore:
        return MemoryStore(self)

    def process(self, params: Params, on_sweep: Callable[[Any, int, int], None],
                stop_event: threading.Event) -> Any:
        self.process_calls += 1
        todo = [s for s in self.sweep_ids if s not in self.done]
        for s in todo:
            if stop_event.is_set():
                break
            if self.process_delay:
                time.sleep(self.process_delay)
            with self.lock:
                self.done.add(s)
                n = len(self.done)
            info = self.index[s]
            on_sweep(_Record(s, info.waypoint, info.start_ns * 1e-9, info.end_ns * 1e-9), n, len(self.sweep_ids))
        return None
