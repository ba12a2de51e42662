"""Which sweeps a run takes (``--window`` / ``--sweeps``, the paper's subset), one sweep's fused
point cloud for display, and the sweeps of a recording decoded ahead in a background thread
(:class:`SweepPrefetch`, what ``process`` overlaps with perception)."""

from __future__ import annotations

import math
import queue
import threading
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from typing import Any

import numpy as np

from hcviz.errors import HcvizError

__all__ = [
    "Decoded",
    "SweepPrefetch",
    "camera_xy",
    "fused_cloud",
    "paper_subset",
    "parse_time",
    "parse_window",
    "select_sweeps",
]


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


def camera_xy(sweep: Any) -> tuple[float, float] | None:
    """The mean camera position (map xy) of a sweep's frames; None without frames."""
    if not sweep.frames:
        return None
    xy = np.mean([f.T_map_camera[:2, 3] for f in sweep.frames], axis=0)
    return float(xy[0]), float(xy[1])


@dataclass
class Decoded:
    """One item of :class:`SweepPrefetch`: a sweep (None at the end), the error that ended the
    reading (None when it ended normally), what the reader had found unreadable by then and the
    seconds the sweep took to read and decode."""

    sweep: Any
    error: BaseException | None
    unreadable: dict[int, str]
    seconds: float


class SweepPrefetch:
    """``reader.sweeps(sweep_ids)`` read and decoded in a background thread, at most ``depth``
    sweeps ahead of the consumer (a bounded queue, so memory stays that of ``depth + 2`` sweeps).

    Iterating gives :class:`Decoded` items in the reader's order, the last with ``sweep=None``
    (its ``error``: the exception the reader raised, e.g. a truncated recording's RecordingError).
    :meth:`close` stops the thread after the sweep it is decoding; with ``wait`` it also waits for
    it (so the reader is not in use any more). The thread is a daemon: an interrupted program
    does not wait for it."""

    def __init__(self, reader: Any, sweep_ids: set[int], depth: int = 1) -> None:
        self._reader = reader
        self._ids = sweep_ids
        self._queue: queue.Queue[Decoded] = queue.Queue(maxsize=max(1, int(depth)))
        self._cancel = threading.Event()
        self._thread = threading.Thread(target=self._run, name="hcviz-decode", daemon=True)
        self._thread.start()

    def _put(self, item: Decoded) -> bool:
        while not self._cancel.is_set():
            try:
                self._queue.put(item, timeout=0.05)
                return True
            except queue.Full:
                continue
        return False

    def _run(self) -> None:
        it = iter(self._reader.sweeps(sweep_ids=self._ids))
        try:
            while not self._cancel.is_set():
                t0 = time.perf_counter()
                try:
                    sweep = next(it)
                except StopIteration:
                    self._put(Decoded(None, None, dict(self._reader.unreadable), 0.0))
                    return
                except BaseException as exc:  # handed to the consumer, raised there
                    self._put(Decoded(None, exc, dict(self._reader.unreadable), time.perf_counter() - t0))
                    return
                item = Decoded(sweep, None, dict(self._reader.unreadable), time.perf_counter() - t0)
                if not self._put(item):
                    return
        finally:
            close = getattr(it, "close", None)
            if close is not None:
                close()

    def __iter__(self) -> Iterator[Decoded]:
        while True:
            item = self._queue.get()
            yield item
            if item.sweep is None:
                return

    def close(self, wait: bool = True) -> None:
        """Stop reading ahead (after the sweep being decoded); ``wait``: until the thread ended."""
        self._cancel.set()
        if wait:
            self._thread.join()
