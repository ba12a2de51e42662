"""The "Recording" panel folder: the recording's name and topics, the detector (a switch re-runs
perception, off the page's callback), perception's progress, a live recording's status and, on a
floor of a shared memory, the robot/recording filter."""

from __future__ import annotations

import threading
import time
from pathlib import Path
from typing import Any

import viser

from hcviz.app.panel_base import Guard, fmt_time, page_text, recording_labels, show_value
from hcviz.app.processing import Progress
from hcviz.app.state import AppState
from hcviz.errors import HcvizError

ALL = "(all)"


def _switch_detector(state: AppState, spec: str) -> None:
    try:
        state.set_detector(spec)
    except HcvizError:
        pass  # notified in the page by the state


def detector_line(state: AppState) -> str:
    """``detector: **yolox-nano** (auto: real data: …)`` under the dropdown."""
    choice = state.detector_choice
    how = f"{choice.requested}: {choice.reason}" if choice.requested != choice.spec else choice.reason
    return f"detector: **{choice.spec}** ({how})"


def chosen_topics(recording: Path | None) -> str:
    """What the reader chose (topics, frames, sweeps), as it printed it at open; read-only here:
    other topics need the recording re-opened (``--topics`` or ``perception.topics``)."""
    from hcviz.recording.rosbags_reader import chosen_description

    text = chosen_description(recording) if recording is not None else None
    if not text:
        return "topics: hcviz's own" if recording is not None else ""
    return "topics: `" + text.replace("`", "'") + "` (set with `--topics` or `perception.topics`)"


class RecordingPanel:
    """The "Recording" folder."""

    def __init__(self, gui: viser.GuiApi, state: AppState, guard: Guard) -> None:
        self.state = state
        self._guard = guard
        self._last_progress_ui = 0.0
        self._progress_lock = threading.Lock()
        self._progress_seq = -1
        name = state.source.recording.name if state.source.recording else "(no recording)"
        with gui.add_folder("Recording", order=1):
            self.md_status = gui.add_markdown(f"**{name}**")
            self.md_topics = gui.add_markdown(chosen_topics(state.source.recording))
            self.detector: viser.GuiDropdownHandle[str] = gui.add_dropdown(
                "Detector",
                tuple(state.detector_options()),
                initial_value=state.detector_requested,
                hint="auto: the built-in model for the simulator's recordings, the best pulled COCO "
                "model (hcviz models pull) for real data; switching re-runs perception (switching "
                "back is instant)",
            )
            self.md_detector = gui.add_markdown(detector_line(state))
            self.progress = gui.add_progress_bar(0.0, animated=True)
            self.md_progress = gui.add_markdown("")
            self.md_live = gui.add_markdown("")
            self.floor_robot: viser.GuiDropdownHandle[str] | None = None
            self.floor_recording: viser.GuiDropdownHandle[str] | None = None
            """The robot/recording filter of a floor of a shared memory (None otherwise)."""
            self._recording_labels: dict[str, str] = {}
            src: Any = state.source
            if getattr(src, "floor", None) is not None:
                self.md_floor = gui.add_markdown(
                    f"floor **{src.floor}**: {len(src.recording_names())} recording(s) of "
                    f"{len(src.robots())} robot(s)"
                )
                self.floor_robot = gui.add_dropdown(
                    "Robot", (ALL, *src.robots()), initial_value=ALL, hint="Only this robot's sweeps"
                )
                self._recording_labels = recording_labels(src.recording_names())
                self.floor_recording = gui.add_dropdown(
                    "Recording",
                    (ALL, *self._recording_labels),
                    initial_value=ALL,
                    hint="Only this recording's sweeps",
                )
        self._wire()
        state.on("progress", self.show_progress)
        state.on("live", self.show_live)
        state.on("filter", lambda _f: self.show_filter())
        if getattr(state.source, "live", False):
            self.md_live.content = "**live** — waiting for the first complete sweep"
        self.show_progress(state.progress)

    def _wire(self) -> None:
        st, guard = self.state, self._guard
        robot_box, recording_box = self.floor_robot, self.floor_recording
        if robot_box is not None and recording_box is not None:

            def set_filter(_e: Any) -> None:
                if guard.user():
                    with guard.page_value("Robot/Recording", self.show_filter):
                        robot = str(robot_box.value)
                        label = str(recording_box.value)
                        if label != ALL and label not in self._recording_labels:
                            raise HcvizError(f"Recording: {label[:80]!r} is not on this floor")
                        st.set_sweep_filter(
                            None if robot == ALL else robot,
                            None if label == ALL else self._recording_labels[label],
                        )

            robot_box.on_update(set_filter)
            recording_box.on_update(set_filter)

        @self.detector.on_update
        def _(_e: Any) -> None:
            if guard.user():
                with guard.page_value("Detector", self.show_detector):
                    spec = page_text(self.detector.value)
                    if spec not in st.detector_options():
                        raise HcvizError(f"Detector: {spec[:80]!r} is not one of the offered detectors")
                    threading.Thread(
                        target=_switch_detector, args=(st, spec), name="hcviz-detector", daemon=True
                    ).start()  # the running perception stops first: not on the page's callback

    def show_detector(self) -> None:
        """The dropdown shows the detector asked for, with what runs under it."""
        self.md_detector.content = detector_line(self.state)
        with self._guard.syncing():
            options = tuple(self.state.detector_options())
            if tuple(self.detector.options) != options:
                self.detector.options = options
            show_value(self.detector, self.state.detector_requested)

    def show_progress(self, p: Progress) -> None:
        with self._progress_lock:
            now = time.monotonic()
            if p.seq < self._progress_seq or (
                p.running and now - self._last_progress_ui < 0.2 and p.done < p.total
            ):
                return
            self._progress_seq = p.seq
            self._last_progress_ui = now
            self._show_progress(p)

    def _show_progress(self, p: Progress) -> None:
        show_value(self.progress, 100.0 * p.fraction)
        self.progress.animated = p.running
        if p.error:
            text = f"perception stopped: {p.error}"
        elif p.running:
            text = f"processing sweeps: {p.done} / {p.total}"
        else:
            text = f"processed: {p.done} / {p.total} sweeps"
        self.md_progress.content = text

    def show_live(self, status: Any) -> None:
        """'live' and how far behind perception is (a live source's FollowStatus)."""
        if status is None:
            self.md_live.content = ""
        elif status.live:
            newest = fmt_time(status.newest_ns * 1e-9) if status.newest_ns else "–"
            self.md_live.content = (
                f"**live** — {status.queued} sweep(s) queued, {status.behind_s:.0f} s behind; "
                f"newest data {newest}"
            )
        else:
            self.md_live.content = f"recording complete: {status.seen} sweeps"

    def show_filter(self) -> None:
        """The robot/recording dropdowns show the state's filter (another browser changed it)."""
        if self.floor_robot is None or self.floor_recording is None:
            return
        robot, recording = self.state.sweep_filter
        label = next((k for k, v in self._recording_labels.items() if v == recording), ALL)
        with self._guard.syncing():
            show_value(self.floor_robot, robot or ALL)
            show_value(self.floor_recording, label)
