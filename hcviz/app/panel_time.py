"""The "Time" panel folder: the window the reasoning uses (days), the current sweep, play and the
window presets (the paper's subset, the first N days, everything)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import viser

from hcviz.app.panel_base import Guard, fmt_time, page_number, show_value
from hcviz.app.state import AppState
from hcviz.app.timeline import DAY
from hcviz.errors import HcvizError


class TimePanel:
    """The "Time" folder."""

    def __init__(self, gui: viser.GuiApi, state: AppState, guard: Guard) -> None:
        self.state = state
        self._guard = guard
        days = max(state.days(), 0.01)
        n = max(len(state.index), 1)
        with gui.add_folder("Time", order=2):
            self.window: viser.GuiMultiSliderHandle[float] = gui.add_multi_slider(
                "Window (days)",
                min=0.0,
                max=round(days + 0.005, 2),
                step=0.01,
                initial_value=(0.0, round(days + 0.005, 2)),
                hint="The time range the reasoning uses",
            )
            self.md_window = gui.add_markdown("")
            self.sweep: viser.GuiSliderHandle[int] = gui.add_slider(
                "Sweep",
                min=0,
                max=max(n - 1, 1),
                step=1,
                initial_value=0,
                hint="Current sweep (its cloud and camera frusta)",
            )
            self.md_sweep = gui.add_markdown("")
            self.play = gui.add_button("Play", icon=None, hint="Grow the window through the recording")
            self.preset_paper = gui.add_button(f"Paper subset ({state.paper_n} sweeps)")
            first_max = max(round(days, 2), 0.1)
            self.first_days: viser.GuiNumberHandle[float] = gui.add_number(
                "First N days", initial_value=min(7.0, first_max), min=0.1, max=first_max, step=0.1
            )
            self.preset_first = gui.add_button("First N days")
            self.preset_all = gui.add_button("Everything")
        self._wire()
        state.on("window", lambda _w, _p: self.show_window())
        state.on("sweep", lambda _s: self.show_sweep())
        state.on("play", lambda playing: setattr(self.play, "label", "Pause" if playing else "Play"))
        state.on("index", lambda _i: self.show_index())
        self.show_window()
        self.show_sweep()

    def _wire(self) -> None:
        st, guard = self.state, self._guard

        @self.window.on_update
        def _(_e: Any) -> None:
            if guard.user():
                with guard.page_value("Window (days)", self.show_window):
                    d0, d1 = (page_number("Window (days)", v) for v in self.window.value)
                    st.set_window_days(d0, d1)

        @self.sweep.on_update
        def _(_e: Any) -> None:
            if guard.user() and st.index:
                with guard.page_value("Sweep", self.show_sweep):
                    i = int(np.clip(page_number("Sweep", self.sweep.value), 0, len(st.index) - 1))
                    st.set_current_sweep(int(st.index[i].sweep_id))

        @self.play.on_click
        def _(_e: Any) -> None:
            if st.playing:
                st.pause()
            else:
                st.play()

        self.preset_paper.on_click(lambda _e: st.apply_preset("paper"))

        @self.preset_first.on_click
        def _(_e: Any) -> None:
            with guard.page_value("First N days", self.show_window):
                days = page_number("First N days", self.first_days.value)
                if days <= 0:
                    raise HcvizError(f"First N days: must be > 0 (got {days:g})")
                st.apply_preset("first", days)

        self.preset_all.on_click(lambda _e: st.apply_preset("everything"))

    def show_index(self) -> None:
        """A live source's index grew: the time sliders' ranges grow with it."""
        st = self.state
        days = round(max(st.days(), 0.01) + 0.005, 2)
        with self._guard.syncing():
            self.window.max = days
            self.sweep.max = max(len(st.index) - 1, 1)
            self.first_days.max = max(round(st.days(), 2), 0.1)
        self.show_window()
        self.show_sweep()

    def show_window(self) -> None:
        st = self.state
        t0, t1 = st.window
        ids = st.window_sweep_ids()
        with self._guard.syncing():
            show_value(self.window, (round((t0 - st.t_start) / DAY, 2), round((t1 - st.t_start) / DAY, 2)))
        what = {
            "paper": f"the paper's {st.paper_n}-sweep subset",
            "everything": "everything",
            "first": "first days",
            "custom": "custom window",
        }.get(st.preset, st.preset)
        self.md_window.content = (
            f"{what}: {len(ids)} sweeps  \n{fmt_time(t0)} → {fmt_time(t1)}" if st.index else "no sweeps"
        )

    def show_sweep(self) -> None:
        st = self.state
        if st.current_sweep is None:
            return
        pos = next((i for i, s in enumerate(st.index) if int(s.sweep_id) == st.current_sweep), 0)
        info = st.index[pos]
        with self._guard.syncing():
            show_value(self.sweep, pos)
        who = ""
        if getattr(info, "robot", None) is not None:  # a floor of a shared memory
            who = f" of robot `{info.robot}` ({Path(info.recording).name})"
        self.md_sweep.content = (
            f"sweep {info.sweep_id}{who} at `{info.waypoint}`, {fmt_time(info.start_ns * 1e-9)}"
        )
