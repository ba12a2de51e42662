"""Test fixtures for the app built from real parts: a real MCAP recording and the real SQLite
memory store beside it, pre-filled with a synthetic month of observations.

* :func:`synthetic_recording_with_store` writes ``PATH.mcap`` with
  :class:`hcviz.recording.writer.RecordingWriter` — frames (synthetic textured colour + a
  quantised depth ramp), the robot's TF tree, an occupancy map of the office and a sweep marker
  per sweep — with the sweep ids, waypoints and times of
  :func:`hcviz_testkit.reasoning_month.synthetic_month`, and writes that month's observations into
  ``PATH.hcdb`` (:class:`hcviz.memory.SQLiteStore`) with the default perception parameters'
  hash, so that opening the recording finds them processed (a real cache hit, as on a second
  open). Sweeps left out of ``processed`` are not in the store: real perception
  (``hcviz.workflows.process.process_recording``) runs on them when the app starts.
* :class:`ObservedSource` is :class:`hcviz.app.state.RecordingSource` counting its calls, for
  tests that observe reading and processing; it wraps the real reading and the real
  perception, it does not replace them.

No viser here.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Collection
from pathlib import Path
from typing import Any

import numpy as np

from hcviz.app.sources import RecordingSource
from hcviz.geometry import CameraIntrinsics
from hcviz.memory.store import SweepRecord, lattice_cells
from hcviz.observations import Observation, ObservationBatch
from hcviz.params import Params, perception_hash
from hcviz.recording.types import OccupancyMap, SweepInfo

DAY = 86400.0
SWEEP_SECONDS = 60.0
"""Each synthetic sweep lasts this long (its observations lie inside it)."""
VIEW_RANGE = 5.0
"""Floor within this distance of a sweep's waypoint counts as observed by it (as in the month)."""


def waypoint_name(sweep_id: int) -> str:
    """The waypoint of a sweep of the synthetic month (``WayPoint1`` … ``WayPoint10``)."""
    from hcviz_testkit.reasoning_month import WAYPOINTS

    return f"WayPoint{int(sweep_id) % len(WAYPOINTS) + 1}"


def waypoint_xy(sweep_id: int) -> tuple[float, float]:
    from hcviz_testkit.reasoning_month import WAYPOINTS

    return WAYPOINTS[int(sweep_id) % len(WAYPOINTS)]


def month_index(batch: ObservationBatch, sweeps: int) -> list[SweepInfo]:
    """The sweep index of a synthetic month: ids 0..sweeps-1, their waypoints, and a start at the
    sweep's first observation (a sweep without observations starts where the month puts it)."""
    t_first = np.full(sweeps, np.inf)
    np.minimum.at(t_first, batch.sweep_id.astype(np.int64), batch.t)
    nominal = 1.7e9 + np.arange(sweeps) / sweeps * 30 * DAY
    start = np.where(np.isfinite(t_first), t_first, nominal)
    return [
        SweepInfo(
            s,
            waypoint_name(s),
            int(round(start[s] * 1e9)),
            int(round((start[s] + SWEEP_SECONDS) * 1e9)),
            "custom",
        )
        for s in range(sweeps)
    ]


def observations_from_batch(
    batch: ObservationBatch, waypoints: Collection[str] | None = None
) -> list[Observation]:
    """The :class:`~hcviz.observations.Observation` records of a batch (for ``Store.write_sweep``).

    ``waypoints``: one name per row (default: the batch's own column)."""
    n = len(batch)
    if n == 0:
        return []
    polys = np.split(np.asarray(batch.poly_coords, np.float64), batch.poly_offsets[1:-1])
    wps = (
        list(waypoints)
        if waypoints is not None
        else (batch.waypoint.tolist() if batch.waypoint is not None else [""] * n)
    )
    x, y, z = batch.xyz.T.tolist()
    return [
        Observation(
            kind=k,
            sweep_id=s,
            waypoint=w,
            t=t,
            x=xx,
            y=yy,
            z=zz,
            score=sc,
            polygon=p,
            area=a,
            angle_deg=ang,
            n_points=npt,
        )
        for k, s, w, t, xx, yy, zz, sc, p, a, ang, npt in zip(
            batch.kind.tolist(),
            batch.sweep_id.tolist(),
            wps,
            batch.t.tolist(),
            x,
            y,
            z,
            batch.score.tolist(),
            polys,
            batch.area.tolist(),
            batch.angle_deg.tolist(),
            batch.n_points.tolist(),
            strict=True,
        )
    ]


def office_map(resolution: float = 0.1) -> OccupancyMap:
    """The synthetic office's floor: free inside, walls around."""
    from hcviz_testkit.reasoning_month import SIZE

    rows, cols = int(round(SIZE[1] / resolution)), int(round(SIZE[0] / resolution))
    grid = np.zeros((rows, cols), np.int8)
    grid[0, :] = grid[-1, :] = grid[:, 0] = grid[:, -1] = 100
    return OccupancyMap(grid, resolution, (0.0, 0.0))


def observed_cells(xy: tuple[float, float], res: float, view_range: float = VIEW_RANGE) -> np.ndarray:
    """Floor cells (on the store's lattice) of the office within ``view_range`` of ``xy``."""
    from hcviz_testkit.reasoning_month import SIZE

    gx, gy = np.meshgrid(np.arange(0.0, SIZE[0], res) + res / 2, np.arange(0.0, SIZE[1], res) + res / 2)
    pts = np.column_stack([gx.ravel(), gy.ravel()])
    near = np.hypot(pts[:, 0] - xy[0], pts[:, 1] - xy[1]) < view_range
    return lattice_cells(pts[near], res)


def write_month_recording(
    path: Path,
    index: list[SweepInfo],
    *,
    frames_per_sweep: int = 3,
    image_size: tuple[int, int] = (64, 48),
    seed: int = 0,
    large: Collection[int] = (),
    large_frames: int = 17,
    large_size: tuple[int, int] = (320, 240),
) -> Path:
    """Write a recording with one sweep per entry of ``index``: the map, the TF tree (the robot
    at the sweep's waypoint, the pan-tilt head turning), ``frames_per_sweep`` frames of
    ``image_size`` per sweep, spread over the sweep, and its marker.

    Sweeps in ``large`` get ``large_frames`` frames of ``large_size`` instead (real perception
    costs about as much as on a robot's sweep: benchmarks).
    """
    from hcviz.recording.writer import RecordingWriter
    from hcviz_testkit.recordings import dynamic_chain, static_chain, synthetic_images

    rng = np.random.default_rng(seed)
    large = set(int(s) for s in large)
    images: dict[tuple[int, int, int], tuple[np.ndarray, np.ndarray]] = {}
    with RecordingWriter(path, depth_encoding="raw16") as w:
        w.write_map(office_map(), index[0].start_ns if index else 0)
        w.write_static_transforms(static_chain())
        for info in index:
            n, (iw, ih) = (
                (large_frames, large_size) if info.sweep_id in large else (frames_per_sweep, image_size)
            )
            k = CameraIntrinsics.xtion(iw, ih)
            xy = waypoint_xy(info.sweep_id)
            yaw = 0.3 * info.sweep_id
            step = (info.end_ns - info.start_ns) // max(n - 1, 1)
            for i in range(n):
                stamp = info.start_ns + i * step if i < n - 1 else info.end_ns
                pan = np.deg2rad(-160 + 320 * i / max(n - 1, 1))
                tilt = np.deg2rad([-30.0, 0.0, 30.0][i % 3])
                w.write_transforms(dynamic_chain(stamp, xy, yaw, pan, tilt))
                key = (iw, ih, i % 8)  # a few distinct images per size keep writing fast
                if key not in images:
                    images[key] = synthetic_images(iw, ih, rng, phase=0.7 * i)
                color, depth = images[key]
                w.write_frame(stamp, color, depth, k)
            w.write_sweep_marker(info.sweep_id, info.waypoint, info.start_ns, info.end_ns, info.pattern)
    return Path(path)


def prefill_store(
    recording: Path,
    batch: ObservationBatch,
    index: list[SweepInfo],
    sweep_ids: Collection[int],
    params: Params | None = None,
) -> None:
    """Write the month's observations of ``sweep_ids`` into the real store beside ``recording``,
    as done sweeps of the perception parameters of ``params`` (default: the defaults)."""
    from hcviz.memory import SQLiteStore

    phash = perception_hash((params or Params()).perception)
    order = np.argsort(batch.sweep_id, kind="stable")
    sorted_ids = batch.sweep_id[order]
    by_id = {int(s.sweep_id): s for s in index}
    cells: dict[str, np.ndarray] = {}
    store = SQLiteStore.beside(recording)
    try:
        for sid in sorted(int(s) for s in sweep_ids):
            info = by_id[sid]
            lo, hi = np.searchsorted(sorted_ids, [sid, sid + 1])
            rows = batch.select(order[lo:hi])
            if info.waypoint not in cells:
                cells[info.waypoint] = observed_cells(waypoint_xy(sid), store.coverage_res)
            record = SweepRecord(
                sid, info.waypoint, info.start_ns * 1e-9, info.end_ns * 1e-9, params_hash=phash, status="done"
            )
            store.write_sweep(
                record, observations_from_batch(rows, [info.waypoint] * len(rows)), cells[info.waypoint]
            )
    finally:
        store.close()


def synthetic_recording_with_store(
    path: Path,
    sweeps: int = 120,
    seed: int = 0,
    *,
    processed: Collection[int] | None = None,
    frames_per_sweep: int = 3,
    image_size: tuple[int, int] = (64, 48),
    large: Collection[int] = (),
) -> Path:
    """A real recording at ``path`` (``.mcap``) with the sweeps of ``synthetic_month(sweeps, seed)``
    and its real memory store beside it holding the month's observations of the ``processed``
    sweeps (default: all), as if perception had already run on them. Returns ``path``.
    """
    from hcviz_testkit.reasoning_month import synthetic_month

    path = Path(path)
    batch = synthetic_month(sweeps=sweeps, seed=seed)
    index = month_index(batch, sweeps)
    write_month_recording(
        path, index, frames_per_sweep=frames_per_sweep, image_size=image_size, seed=seed, large=large
    )
    done = range(sweeps) if processed is None else processed
    prefill_store(path, batch, index, done)
    return path


def copy_recording(recording: Path, dest_dir: Path) -> Path:
    """Copy a recording and its memory store (``PATH.mcap``, ``PATH.hcdb`` and a WAL if one is
    left) into ``dest_dir``; returns the copy's recording path. The store must not be open."""
    import shutil

    recording = Path(recording)
    dest_dir = Path(dest_dir)
    dest_dir.mkdir(parents=True, exist_ok=True)
    store = recording.with_suffix(".hcdb")
    for f in (recording, store, store.with_name(store.name + "-wal")):
        if f.exists():
            shutil.copy2(f, dest_dir / f.name)
    return dest_dir / recording.name


class ObservedSource(RecordingSource):
    """The real :class:`RecordingSource`, counting its sweep reads and perception runs, and
    listing the sweeps its (real) perception committed, in order."""

    def __init__(self, recording: Path) -> None:
        super().__init__(recording)
        self.process_calls = 0
        self.read_calls = 0
        self.processed_sweeps: list[int] = []
        self._count_lock = threading.Lock()

    def read_sweep(self, sweep_id: int) -> Any:
        with self._count_lock:
            self.read_calls += 1
        return super().read_sweep(sweep_id)

    def process(
        self, params: Params, on_sweep: Callable[[Any, int, int], None], stop_event: threading.Event
    ) -> Any:
        with self._count_lock:
            self.process_calls += 1

        def observed(record: Any, n_done: int, n_total: int) -> None:
            self.processed_sweeps.append(int(record.sweep_id))
            on_sweep(record, n_done, n_total)

        return super().process(params, observed, stop_event)


def processed_app(recording: Path, processed_s: float = 120.0, idle_s: float = 60.0) -> Any:
    """The app (an ``AppHandle`` on a viser server of its own, port 0) over ``recording``, once its
    perception has run and its first analysis is done; the caller stops it."""
    import viser

    from hcviz.app.server import build_app

    handle = build_app(RecordingSource(recording), viser.ViserServer(host="127.0.0.1", port=0, verbose=False))
    assert handle.wait_until_processed(processed_s), (
        f"{recording}: perception did not finish in {processed_s} s"
    )
    assert handle.state.wait_idle(idle_s), f"{recording}: the analysis did not finish in {idle_s} s"
    return handle
