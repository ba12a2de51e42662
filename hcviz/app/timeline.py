"""The app's time: the sweep index, the window the reasoning uses, the current sweep and play
(no viser; a part of :class:`hcviz.app.state.AppState`)."""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Any

from hcviz.app.events import Events
from hcviz.app.sources import DataSource
from hcviz.errors import HcvizError

DAY = 86400.0

WINDOW_PRESETS = ("everything", "paper", "first", "custom")
"""What chose the window (``custom``: the time range slider or play)."""


class Timeline:
    """The index of the source's sweeps, the time window, the robot/recording filter, the current
    sweep and play. ``changed`` asks for a recompute."""

    def __init__(
        self,
        source: DataSource,
        events: Events,
        lock: threading.RLock,
        changed: Callable[[], None],
        stop: threading.Event,
        *,
        paper_n: int = 16,
    ) -> None:
        self.source = source
        self._events = events
        self._lock = lock
        self._changed = changed
        self._stop = stop
        self.index: list[Any] = sorted(source.sweep_index(), key=lambda s: (s.start_ns, s.sweep_id))
        self._by_id: dict[int, Any] = {int(s.sweep_id): s for s in self.index}
        self.t_start = self.t_end = 0.0
        if self.index:
            self.t_start = self.index[0].start_ns * 1e-9
            self.t_end = max(s.end_ns for s in self.index) * 1e-9
        self.paper_n = paper_n
        self._paper_ids: list[int] | None = None
        self.window: tuple[float, float] = (self.t_start, self.t_end)
        self.preset = "everything"
        """One of :data:`WINDOW_PRESETS`."""
        self.sweep_filter: tuple[str | None, str | None] = (None, None)
        """(robot, recording) the selection is restricted to (None: all) — a floor of a shared
        memory (:class:`hcviz.app.floor_source.FloorSource`) has several."""
        newest = -1 if getattr(source, "live", False) else 0  # a live recording opens on its newest sweep
        self.current_sweep: int | None = int(self.index[newest].sweep_id) if self.index else None
        self.playing = False
        self.play_step_days = max(self.days() / 30.0, 1.0 / 24.0)
        """Play grows the window by this much per tick (a month: a day per tick)."""
        self.play_interval_s = 0.75
        self._player: threading.Thread | None = None

    def known(self, sweep_id: int) -> bool:
        """Whether ``sweep_id`` is in the index."""
        return int(sweep_id) in self._by_id

    def sweep_info(self, sweep_id: int) -> Any:
        return self._by_id[int(sweep_id)]

    def days(self) -> float:
        """Length of the recording in days."""
        return (self.t_end - self.t_start) / DAY

    # -- a live source ----------------------------------------------------------------------------

    def add_sweep(self, info: Any) -> bool | None:
        """A sweep a live source found complete: the index and the time range grow; a window that
        showed everything (or reached the end) grows with them. Emits ``index`` and ``window``;
        returns whether the current sweep was the newest (None: the sweep was known)."""
        with self._lock:
            sid = int(info.sweep_id)
            if sid in self._by_id:
                return None
            empty = not self.index
            was_newest = self.current_sweep is None or self.current_sweep == int(self.index[-1].sweep_id)
            at_end = empty or self.preset == "everything" or self.window[1] >= self.t_end - 1e-6
            self._by_id[sid] = info
            self.index = sorted([*self.index, info], key=lambda s: (s.start_ns, s.sweep_id))
            self.t_start = self.index[0].start_ns * 1e-9
            self.t_end = max(s.end_ns for s in self.index) * 1e-9
            if at_end:
                t0 = self.t_start if empty or self.preset == "everything" else self.window[0]
                self.window = (t0, self.t_end)
            self._paper_ids = None
            self.play_step_days = max(self.days() / 30.0, 1.0 / 24.0)
        self._events.emit("index", list(self.index))
        self._events.emit("window", self.window, self.preset)
        return was_newest

    # -- selection of sweeps ----------------------------------------------------------------------

    def paper_ids(self) -> list[int]:
        if self._paper_ids is None:
            from hcviz.workflows.sweeps import paper_subset

            self._paper_ids = list(paper_subset(self.filtered_index(), self.paper_n))
        return self._paper_ids

    def filtered_index(self) -> list[Any]:
        """The index entries the robot/recording filter lets through (all without a filter)."""
        robot, recording = self.sweep_filter
        if robot is None and recording is None:
            return self.index
        return [
            s
            for s in self.index
            if (robot is None or getattr(s, "robot", None) == robot)
            and (recording is None or getattr(s, "recording", None) == recording)
        ]

    def set_sweep_filter(self, robot: str | None = None, recording: str | None = None) -> None:
        """Restrict the selection to one robot's and/or one recording's sweeps (None: all); a
        name the source does not have is refused (HcvizError)."""
        choices: tuple[tuple[str, str | None, list[str]], ...] = (
            ("robot", robot, list(getattr(self.source, "robots", list)())),
            ("recording", recording, list(getattr(self.source, "recording_names", list)())),
        )
        for what, value, have in choices:
            if value is not None and value not in have:
                raise HcvizError(
                    f"{what} {value!r} is not on this floor (it has: {', '.join(have) or 'none'})"
                )
        with self._lock:
            self.sweep_filter = (robot, recording)
            self._paper_ids = None
        self._events.emit("filter", self.sweep_filter)
        self._events.emit("window", self.window, self.preset)
        self._changed()

    def window_sweep_ids(self) -> list[int]:
        """Every sweep the current selection takes (processed or not): the window's (or the
        paper subset's) sweeps that pass the robot/recording filter."""
        with self._lock:
            if self.preset == "paper":
                return sorted(self.paper_ids())
            t0, t1 = self.window
            return [
                int(s.sweep_id) for s in self.filtered_index() if t0 - 1e-6 <= s.start_ns * 1e-9 <= t1 + 1e-6
            ]

    def set_window_days(self, d0: float, d1: float) -> None:
        """Set the window in days from the recording's start (the time range slider)."""
        self.set_window(self.t_start + min(d0, d1) * DAY, self.t_start + max(d0, d1) * DAY, preset="custom")

    def set_window(self, t0: float, t1: float, *, preset: str = "custom") -> None:
        lo, hi = min(t0, t1), max(t0, t1)  # both ends inside the recording (a page may send 1e303)
        t0 = min(max(lo, self.t_start), self.t_end)
        t1 = min(max(hi, self.t_start), self.t_end)
        with self._lock:
            if (t0, t1) == self.window and preset == self.preset:
                return
            self.window = (t0, t1)
            self.preset = preset
        self._events.emit("window", self.window, self.preset)
        self._changed()

    def apply_preset(self, preset: str, days: float | None = None) -> None:
        """'everything', 'paper' (the paper's 16-sweep subset) or 'first' (the first ``days`` days)."""
        if preset == "everything":
            self.set_window(self.t_start, self.t_end, preset="everything")
        elif preset == "paper":
            with self._lock:
                self.preset = "paper"
                self.window = (self.t_start, self.t_end)
            self._events.emit("window", self.window, self.preset)
            self._changed()
        elif preset == "first":
            d = 1.0 if days is None else float(days)
            self.set_window(self.t_start, self.t_start + d * DAY, preset="first")
        else:
            raise ValueError(f"unknown preset {preset!r}")

    def set_current_sweep(self, sweep_id: int) -> None:
        sweep_id = int(sweep_id)
        if sweep_id not in self._by_id:
            raise KeyError(f"no sweep {sweep_id} in the recording")
        with self._lock:
            if sweep_id == self.current_sweep:
                return
            self.current_sweep = sweep_id
        self._events.emit("sweep", sweep_id)

    # -- play -------------------------------------------------------------------------------------

    def play(self) -> None:
        """Grow the window day by day through the recording (from its start, or from where it is)."""
        with self._lock:
            if self.playing:
                return
            self.playing = True
            t0, t1 = self.window
            if self.preset == "paper" or t1 >= self.t_end - 1:
                t0, t1 = self.t_start, self.t_start
            self.window, self.preset = (t0, t1), "custom"
        self._events.emit("window", self.window, self.preset)
        self._events.emit("play", True)
        self._player = threading.Thread(target=self._play_loop, name="hcviz-play", daemon=True)
        self._player.start()

    def pause(self) -> None:
        with self._lock:
            was = self.playing
            self.playing = False
        if was:
            self._events.emit("play", False)

    def _play_loop(self) -> None:
        while self.playing and not self._stop.is_set():
            t0, t1 = self.window
            t1 = min(self.t_end, t1 + self.play_step_days * DAY)
            self.set_window(t0, t1, preset="custom")
            ids = self.window_sweep_ids()
            if ids:
                self.set_current_sweep(ids[-1])
            if t1 >= self.t_end:
                break
            self._stop.wait(self.play_interval_s)
        self.pause()

    def stop(self) -> None:
        """Stop playing (the app's stop event is set) and wait for the player thread."""
        self.playing = False
        t = self._player
        if t is not None and t is not threading.current_thread():
            t.join(timeout=10)
