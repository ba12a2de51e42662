"""The GUI panels: one typed handle per element; callbacks only call :class:`AppState` methods.

State → GUI updates (another browser moved a slider, a preset changed the window, a recompute
finished) are applied under a per-thread guard, so setting a handle's value from the state does
not echo back into the state.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from contextlib import contextmanager
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from hcviz.app.controls import LAYERS, PARAM_SPECS, get_param
from hcviz.app.paramfiles import MAX_PARAMS_BYTES
from hcviz.app.security import UploadRefused, check_upload, limit_uploads
from hcviz.app.state import DAY, AppAnalysis, AppState, Progress
from hcviz.app.view import CLIP_MAX, CLIP_MIN, CLIP_STEP
from hcviz.errors import HcvizError, ParamsError
from hcviz.io_util import dumps_json
from hcviz.params import PRESETS

log = logging.getLogger("hcviz.app")

MODES = ("navigate", "draw", "select")
MAX_GEOJSON_BYTES = 5_000_000
"""An imported reference GeoJSON larger than this is refused (thousands of regions fit in 1 MB)."""
NO_REGION = "(none)"
ALL = "(all)"
SCORE_TRUTH = "Score against truth references"
SCORE_MINE = "Score against my reference regions"


MAX_TEXT = 200
"""Text boxes (labels, names) keep at most this many characters of what the page sends."""


def page_number(control: str, value: Any) -> float:
    """A finite number from the page, or an HcvizError naming the control."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise HcvizError(f"{control}: must be a number (got {type(value).__name__})")
    if not math.isfinite(float(value)):
        raise HcvizError(f"{control}: must be finite (got {value})")
    return float(value)


def page_text(value: Any) -> str:
    """Printable text of at most :data:`MAX_TEXT` characters from a page's text box."""
    text = value if isinstance(value, str) else str(value)
    return "".join(ch if ch.isprintable() else " " for ch in text[:MAX_TEXT])


def _fmt_time(t: float) -> str:
    return datetime.fromtimestamp(t, tz=UTC).strftime("%Y-%m-%d %H:%M")


def _switch_detector(state: AppState, spec: str) -> None:
    try:
        state.set_detector(spec)
    except HcvizError:
        pass  # notified in the page by the state


def _detector_line(state: AppState) -> str:
    """``detector: **yolox-nano** (auto: real data: …)`` under the dropdown."""
    choice = state.detector_choice
    how = f"{choice.requested}: {choice.reason}" if choice.requested != choice.spec else choice.reason
    return f"detector: **{choice.spec}** ({how})"


def _chosen_topics(recording: Path | None) -> str:
    """What the reader chose (topics, frames, sweeps), as it printed it at open; read-only here:
    other topics need the recording re-opened (``--topics`` or ``perception.topics``)."""
    from hcviz.recording.rosbags_reader import chosen_description

    text = chosen_description(recording) if recording is not None else None
    if not text:
        return "topics: hcviz's own" if recording is not None else ""
    return "topics: `" + text.replace("`", "'") + "` (set with `--topics` or `perception.topics`)"


class Panels:
    """Every GUI element of the app, built on ``server.gui`` (shared by all browsers)."""

    def __init__(self, server: Any, state: AppState, layers: Any) -> None:
        self.server = server
        self.gui = server.gui
        self.state = state
        self.layers = layers
        self._local = threading.local()
        self._click_registered = False
        self._last_progress_ui = 0.0
        self._progress_lock = threading.Lock()
        self._progress_seq = -1
        gui = self.gui
        gui.configure_theme(control_width="large", dark_mode=False, show_logo=False, show_share_button=False)
        name = state.source.recording.name if state.source.recording else "(no recording)"

        # -- metrics (first, always in view) --------------------------------------------------
        with gui.add_folder("Metrics", order=0):
            self.md_regions = gui.add_markdown("regions: 0")
            self.md_expanded = gui.add_markdown("expanded regions: 0")
            self.md_counts = gui.add_markdown("")
            self.md_score = gui.add_markdown("")
            self.score_truth: Any = None
            """Switches scoring to the truth's reference regions and back (only with a truth file)."""
            if state.truth_references:
                self.score_truth = gui.add_button(
                    SCORE_TRUTH,
                    hint="The simulator's reference regions (truth file beside the recording); "
                    "your own reference regions stay as they are",
                )
            self.md_peaks = gui.add_markdown("")

        # -- recording ----------------------------------------------------------------------------
        with gui.add_folder("Recording", order=1):
            self.md_status = gui.add_markdown(f"**{name}**")
            self.md_topics = gui.add_markdown(_chosen_topics(state.source.recording))
            self.detector = gui.add_dropdown(
                "Detector",
                tuple(state.detector_options()),
                initial_value=state.detector_requested,
                hint="auto: the built-in model for the simulator's recordings, the best pulled COCO "
                "model (hcviz models pull) for real data; switching re-runs perception (switching "
                "back is instant)",
            )
            self.md_detector = gui.add_markdown(_detector_line(state))
            self.progress = gui.add_progress_bar(0.0, animated=True)
            self.md_progress = gui.add_markdown("")
            self.md_live = gui.add_markdown("")
            self.floor_robot: Any = None
            self.floor_recording: Any = None
            """The robot/recording filter of a floor of a shared memory (None otherwise)."""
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

        # -- time ---------------------------------------------------------------------------------
        days = max(state.days(), 0.01)
        n = max(len(state.index), 1)
        with gui.add_folder("Time", order=2):
            self.window = gui.add_multi_slider(
                "Window (days)",
                min=0.0,
                max=round(days + 0.005, 2),
                step=0.01,
                initial_value=(0.0, round(days + 0.005, 2)),
                hint="The time range the reasoning uses",
            )
            self.md_window = gui.add_markdown("")
            self.sweep = gui.add_slider(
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
            self.first_days = gui.add_number(
                "First N days", initial_value=min(7.0, first_max), min=0.1, max=first_max, step=0.1
            )
            self.preset_first = gui.add_button("First N days")
            self.preset_all = gui.add_button("Everything")

        # -- layers -------------------------------------------------------------------------------
        self.layer_boxes: dict[str, Any] = {}
        with gui.add_folder("Layers", order=3):
            for lname, label, _default in LAYERS:
                if lname in state.layers:  # e.g. no truth layer without a truth file
                    self.layer_boxes[lname] = gui.add_checkbox(label, initial_value=state.layers[lname])
            self.clip = gui.add_slider(
                "Clip clouds above (m)",
                min=CLIP_MIN,
                max=CLIP_MAX,
                step=CLIP_STEP,
                initial_value=state.clip_height,
                hint="Clouds are drawn without their points above this height (default: just under the ceiling)",
            )
            self.clip_ceiling = gui.add_button(
                "Clip under the ceiling", hint="Follow the measured ceiling again"
            )
            self.md_clip = gui.add_markdown("")
            self.reset_view = gui.add_button("Reset camera")

        # -- parameters ---------------------------------------------------------------------------
        self.param_handles: dict[str, Any] = {}
        with gui.add_folder("Parameters", order=4):
            self.preset = gui.add_dropdown(
                "Preset",
                tuple(PRESETS),
                initial_value=state.params.preset,
                hint="paper: the paper's method bit for bit; hcviz: tighter, usage-pruned regions (the sliders show its values)",
            )
            for spec in PARAM_SPECS:
                value = get_param(state.params, spec.key)
                if spec.choices:
                    h = gui.add_dropdown(spec.label, spec.choices, initial_value=str(value), hint=spec.hint)
                elif spec.is_int:
                    h = gui.add_slider(
                        spec.label,
                        min=int(spec.min),
                        max=int(spec.max),
                        step=int(spec.step),
                        initial_value=int(value),
                        hint=spec.hint,
                    )
                else:
                    h = gui.add_slider(
                        spec.label,
                        min=spec.min,
                        max=spec.max,
                        step=spec.step,
                        initial_value=float(value),
                        hint=spec.hint,
                    )
                self.param_handles[spec.key] = h
            self.reset_params = gui.add_button("Reset to paper defaults")
            self.params_file = gui.add_text(
                "Parameter file",
                state.params_name(),
                hint=f"A name (letters, digits, . _ -): saved as NAME.params.json in {state.param_folder.folder.name}/",
            )
            self.save_params = gui.add_button("Save parameters")
            self.load_params = gui.add_button("Load parameters")
            self.upload_params = gui.add_upload_button("Upload parameter file", mime_type="application/json")

        # -- annotation ---------------------------------------------------------------------------
        with gui.add_folder("Annotation", order=5):
            self.mode = gui.add_dropdown(
                "Mode",
                MODES,
                initial_value="navigate",
                hint="draw: click the floor to add points; select: click a region",
            )
            self.label = gui.add_text("Label", "", hint="Label of the region being drawn")
            self.finish = gui.add_button("Finish polygon")
            self.undo = gui.add_button("Undo last point")
            self.cancel = gui.add_button("Cancel polygon")
            self.md_draft = gui.add_markdown("")
            self.selected = gui.add_dropdown("Reference region", (NO_REGION,), initial_value=NO_REGION)
            self.rename_to = gui.add_text("Rename to", "")
            self.rename = gui.add_button("Rename")
            self.delete = gui.add_button("Delete region", color="red")
            self.vertex = gui.add_slider("Vertex", min=0, max=3, step=1, initial_value=0)
            self.move_vertex = gui.add_checkbox("Move vertex (drag the gizmo)", initial_value=False)
            self.import_ref = gui.add_upload_button("Import GeoJSON", mime_type="application/geo+json")
            self.export_ref = gui.add_button("Export reference GeoJSON")
            ref = state.book.path
            self.md_ref = gui.add_markdown(f"saved to `{ref.name}`" if ref else "")

        # -- export -------------------------------------------------------------------------------
        with gui.add_folder("Export", order=6):
            self.export_regions = gui.add_button("Regions GeoJSON")
            self.export_summary = gui.add_button("Summary JSON")
            self.export_png = gui.add_button("PNG of the view")
            self.export_foxglove = gui.add_button(
                "Foxglove MCAP",
                hint="Regions, tables, chair clusters and density as a sidecar MCAP to open beside the recording",
            )
            self.export_rerun = gui.add_button("rerun .rrd", hint="The same entities on a rerun timeline")
            self.md_export = gui.add_markdown("")

        self._wire()
        limit_uploads(server, MAX_GEOJSON_BYTES, lambda text: state.notify("error", text))
        state.on("progress", self.show_progress)
        state.on("window", lambda _w, _p: self.show_window())
        state.on("sweep", lambda _s: self.show_sweep())
        state.on("params", lambda _p: self.show_params())
        state.on("reference", lambda _r: self.show_reference())
        state.on("selection", lambda _r: self.show_reference())
        state.on("draft", self.show_draft)
        state.on("layers", self._layer_changed)
        state.on("play", lambda playing: setattr(self.play, "label", "Pause" if playing else "Play"))
        state.on("clip", lambda _h: self.show_clip())
        state.on("scoring", lambda _w: self.show_scoring())
        self.show_clip()
        state.on("index", lambda _i: self.show_index())
        state.on("live", self.show_live)
        state.on("filter", lambda _f: self.show_filter())
        self.show_window()
        self.show_sweep()
        if getattr(state.source, "live", False):
            self.md_live.content = "**live** — waiting for the first complete sweep"
        self.show_progress(state.progress)
        self.show_reference()
        if state.analysis is not None:
            self.show_analysis(state.analysis)

    # -- guard ------------------------------------------------------------------------------------

    @contextmanager
    def _syncing(self):
        prev = getattr(self._local, "syncing", False)
        self._local.syncing = True
        try:
            yield
        finally:
            self._local.syncing = prev

    @contextmanager
    def _page_value(self, control: str, show: Any) -> Any:
        """Run a callback on a value the page sent: a bad one is reported (one line naming the
        control) and the control shows the state's value again; nothing else changes."""
        try:
            yield
        except (HcvizError, ValueError, TypeError, KeyError, OverflowError) as exc:
            text = str(exc) if isinstance(exc, HcvizError) else f"{control}: not a usable value ({exc})"
            self.state.notify("error", text[:300])
            show()

    def _user(self) -> bool:
        """True when a callback comes from a user (not from the state being shown)."""
        return not getattr(self._local, "syncing", False)

    # -- wiring: every callback only changes state ------------------------------------------------

    def _wire(self) -> None:
        st = self.state

        @self.window.on_update
        def _(_e: Any) -> None:
            if self._user():
                with self._page_value("Window (days)", self.show_window):
                    d0, d1 = (page_number("Window (days)", v) for v in self.window.value)
                    st.set_window_days(d0, d1)

        @self.sweep.on_update
        def _(_e: Any) -> None:
            if self._user() and st.index:
                with self._page_value("Sweep", self.show_sweep):
                    i = int(np.clip(page_number("Sweep", self.sweep.value), 0, len(st.index) - 1))
                    st.set_current_sweep(int(st.index[i].sweep_id))

        if self.floor_robot is not None:

            def set_filter(_e: Any) -> None:
                if self._user():
                    with self._page_value("Robot/Recording", self.show_filter):
                        robot = str(self.floor_robot.value)
                        label = str(self.floor_recording.value)
                        if label != ALL and label not in self._recording_labels:
                            raise HcvizError(f"Recording: {label[:80]!r} is not on this floor")
                        st.set_sweep_filter(
                            None if robot == ALL else robot,
                            None if label == ALL else self._recording_labels[label],
                        )

            self.floor_robot.on_update(set_filter)
            self.floor_recording.on_update(set_filter)

        @self.detector.on_update
        def _(_e: Any) -> None:
            if self._user():
                with self._page_value("Detector", self.show_params):
                    spec = page_text(self.detector.value)
                    if spec not in st.detector_options():
                        raise HcvizError(f"Detector: {spec[:80]!r} is not one of the offered detectors")
                    threading.Thread(
                        target=_switch_detector, args=(st, spec), name="hcviz-detector", daemon=True
                    ).start()  # the running perception stops first: not on the page's callback

        @self.play.on_click
        def _(_e: Any) -> None:
            if st.playing:
                st.pause()
            else:
                st.play()

        self.preset_paper.on_click(lambda _e: st.apply_preset("paper"))

        @self.preset_first.on_click
        def _(_e: Any) -> None:
            with self._page_value("First N days", self.show_window):
                days = page_number("First N days", self.first_days.value)
                if days <= 0:
                    raise HcvizError(f"First N days: must be > 0 (got {days:g})")
                st.apply_preset("first", days)

        self.preset_all.on_click(lambda _e: st.apply_preset("everything"))

        for lname, box in self.layer_boxes.items():

            def make(lname: str = lname, box: Any = box):
                @box.on_update
                def _(_e: Any) -> None:
                    if self._user():
                        st.set_layer(lname, bool(box.value))

            make()

        @self.clip.on_update
        def _(_e: Any) -> None:
            if self._user():
                with self._page_value("Clip clouds above (m)", self.show_clip):
                    st.set_clip_height(page_number("Clip clouds above (m)", self.clip.value))

        self.clip_ceiling.on_click(lambda _e: st.clip_under_ceiling())

        if self.score_truth is not None:
            self.score_truth.on_click(lambda _e: self.toggle_scoring())

        @self.reset_view.on_click
        def _(e: Any) -> None:
            clients = [e.client] if e.client is not None else list(self.server.get_clients().values())
            for c in clients:
                self.layers.reset_camera(c)

        for key, handle in self.param_handles.items():

            def bind(key: str = key, handle: Any = handle):
                @handle.on_update
                def _(_e: Any) -> None:
                    if self._user():
                        try:
                            st.set_param(key, handle.value)
                        except ParamsError as exc:  # a bad value from the page: say so, show the valid one
                            st.notify("error", str(exc))
                            self.show_params()

            bind()

        self.reset_params.on_click(lambda _e: st.reset_params())

        @self.preset.on_update
        def _(_e: Any) -> None:
            if self._user():
                try:
                    st.set_preset(str(self.preset.value))
                except ParamsError as exc:  # a name the page made up: say so, show the preset in use
                    st.notify("error", str(exc))
                    self.show_params()

        @self.save_params.on_click
        def _(_e: Any) -> None:
            try:
                st.save_params(self.params_file.value)
            except HcvizError:
                pass  # already reported as a notification

        @self.load_params.on_click
        def _(_e: Any) -> None:
            try:
                st.load_params(self.params_file.value)
            except HcvizError:
                pass  # already reported as a notification

        @self.upload_params.on_upload
        def _(_e: Any) -> None:
            up = self.upload_params.value
            try:
                name = check_upload(up.name, up.content, MAX_PARAMS_BYTES)
                st.load_params_bytes(up.content, name)
            except UploadRefused as exc:
                st.notify("error", str(exc))
            except HcvizError:
                pass  # already reported as a notification

        @self.mode.on_update
        def _(_e: Any) -> None:
            self._set_click_mode(self.mode.value if self.mode.value in MODES else "navigate")

        self.finish.on_click(lambda _e: st.finish_draft(page_text(self.label.value)))
        self.undo.on_click(lambda _e: st.undo_draft_point())
        self.cancel.on_click(lambda _e: st.cancel_draft())

        @self.label.on_update
        def _(_e: Any) -> None:
            st.draft_label = page_text(self.label.value)

        @self.selected.on_update
        def _(_e: Any) -> None:
            if self._user():
                v = self.selected.value
                with self._page_value("Reference region", self.show_reference):
                    if v != NO_REGION and v not in {r.id for r in st.book.snapshot()}:
                        raise HcvizError(f"Reference region: no region {page_text(str(v))[:40]!r}")
                    st.select_reference(None if v == NO_REGION else v)

        @self.rename.on_click
        def _(_e: Any) -> None:
            label = page_text(self.rename_to.value)
            if st.selected is not None and label.strip():
                st.rename_reference(st.selected, label)

        @self.delete.on_click
        def _(_e: Any) -> None:
            if st.selected is not None:
                st.delete_reference(st.selected)

        @self.vertex.on_update
        def _(_e: Any) -> None:
            if self._user():
                with self._page_value("Vertex", self.show_reference):
                    page_number("Vertex", self.vertex.value)
                    self._update_gizmo()

        @self.move_vertex.on_update
        def _(_e: Any) -> None:
            self._update_gizmo()

        @self.import_ref.on_upload
        def _(_e: Any) -> None:
            up = self.import_ref.value
            try:
                name = check_upload(up.name, up.content, MAX_GEOJSON_BYTES)
                st.import_reference(up.content, source=name)
            except UploadRefused as exc:
                st.notify("error", str(exc))
            except HcvizError:
                pass  # already reported as a notification

        @self.export_ref.on_click
        def _(e: Any) -> None:
            self._download(e, "reference.geojson", dumps_json(st.export_reference(), indent=1).encode())

        @self.export_regions.on_click
        def _(e: Any) -> None:
            paths = st.export_files()
            self.md_export.content = f"wrote `{paths['regions']}`"
            self._download(e, "regions.geojson", paths["regions"].read_bytes())

        @self.export_summary.on_click
        def _(e: Any) -> None:
            paths = st.export_files()
            self.md_export.content = f"wrote `{paths['summary']}`"
            self._download(e, "summary.json", paths["summary"].read_bytes())

        @self.export_png.on_click
        def _(e: Any) -> None:
            self.export_view_png(e.client)

        @self.export_foxglove.on_click
        def _(e: Any) -> None:
            self.export_for_tool(e, "foxglove")

        @self.export_rerun.on_click
        def _(e: Any) -> None:
            self.export_for_tool(e, "rerun")

    def export_for_tool(self, event: Any, fmt: str) -> Path | None:
        """Write the current analysis as a Foxglove sidecar MCAP or a rerun .rrd into the export
        folder (hcviz.export) and send it as a download; a missing SDK is one notification."""
        from hcviz.export import export_app_state

        try:
            path = export_app_state(self.state, fmt)
        except HcvizError as exc:
            self.state.notify("error", str(exc))
            return None
        self.md_export.content = f"wrote `{path}`"
        self._download(event, path.name, path.read_bytes())
        return path

    def _download(self, event: Any, filename: str, content: bytes) -> None:
        client = getattr(event, "client", None)
        if client is not None:
            client.send_file_download(filename, content)

    def export_view_png(self, client: Any | None) -> Path | None:
        """Render the client's view to a PNG (saved in the export folder and sent to the browser)."""
        from io import BytesIO

        from PIL import Image

        if client is None:
            clients = list(self.server.get_clients().values())
            if not clients:
                return None
            client = clients[0]
        img = client.get_render(height=720, width=1280, transport_format="png", timeout=20.0)
        buf = BytesIO()
        Image.fromarray(np.asarray(img)).save(buf, format="PNG")
        out = self.state.export_dir() / "view.png"
        from hcviz.io_util import atomic_write_bytes

        atomic_write_bytes(out, buf.getvalue())
        self.md_export.content = f"wrote `{out}`"
        client.send_file_download("view.png", buf.getvalue())
        return out

    # -- clicks on the floor -----------------------------------------------------------------------

    def _set_click_mode(self, mode: str) -> None:
        if mode == "navigate":
            if self._click_registered:
                self.server.scene.remove_click_callback(self._on_click)
                self._click_registered = False
            return
        if not self._click_registered:
            self.server.scene.on_click()(self._on_click)
            self._click_registered = True

    def _on_click(self, event: Any) -> None:
        xy = floor_point(event.ray_origin, event.ray_direction)
        if xy is None:
            return
        self.handle_floor_click(*xy)

    def handle_floor_click(self, x: float, y: float) -> None:
        """What a click on the floor at (x, y) does in the current mode."""
        mode = self.mode.value
        if mode == "draw":
            self.state.add_draft_point(x, y)
        elif mode == "select":
            self.state.select_at(x, y)

    def _update_gizmo(self) -> None:
        st = self.state
        if self.move_vertex.value and st.selected is not None:
            self.layers.show_vertex_gizmo(st.selected, int(self.vertex.value))
        else:
            self.layers.show_vertex_gizmo(None, None)

    # -- state → GUI -------------------------------------------------------------------------------

    def _layer_changed(self, name: str, visible: bool) -> None:
        with self._syncing():
            self.layer_boxes[name].value = visible

    def show_analysis(self, a: AppAnalysis) -> None:
        c = a.reasoning.counts
        s = a.summary
        with self._syncing():
            self.md_regions.content = f"regions: {a.n_regions}"
            self.md_expanded.content = f"expanded regions: {a.n_expanded}"
            self.md_counts.content = (
                "| | |\n|---|---|\n"
                f"| sweeps used | {len(a.sweep_ids)} |\n"
                f"| chair detections | {c.get('chair_detections', 0)} |\n"
                f"| chair clusters | {c.get('chair_clusters', 0)} |\n"
                f"| tabletops | {c.get('tabletops', 0)} |\n"
                f"| initial regions | {c.get('initial_regions', 0)} |\n"
                f"| person detections | {s['density']['person_detections']} |\n"
                f"| recompute | {a.seconds * 1000:.0f} ms |"
            )
            r = s["regions"]
            against = "truth references" if self.state.score_set == "truth" else "your reference regions"
            if "reference" in r:
                self.md_score.content = (
                    f"scored against: {against}  \n"
                    f"reference covered: {r['reference_covered']} / {r['reference']}  \n"
                    f"extra regions: {r['extra']}  \nmean IoU: {r['mean_iou']:.2f}"
                )
            elif self.state.truth_references:
                self.md_score.content = (
                    "reference covered: – (draw or import reference regions, or score against the truth's)"
                )
            else:
                self.md_score.content = "reference covered: – (draw or import reference regions)"
            if "usage" in s:
                self.md_score.content += (
                    f"  \nunused regions (hatched): {s['usage']['unused']} — {s['usage']['note']}"
                )
            d = s["density"]
            self.md_peaks.content = f"density peaks: {d['peaks']} — within {d['within']}, near {d['near']}, outside {d['outside']}"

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
        self.progress.value = 100.0 * p.fraction
        self.progress.animated = p.running
        if p.error:
            text = f"perception stopped: {p.error}"
        elif p.running:
            text = f"processing sweeps: {p.done} / {p.total}"
        else:
            text = f"processed: {p.done} / {p.total} sweeps"
        self.md_progress.content = text

    def show_index(self) -> None:
        """A live source's index grew: the time sliders' ranges grow with it."""
        st = self.state
        days = round(max(st.days(), 0.01) + 0.005, 2)
        with self._syncing():
            self.window.max = days
            self.sweep.max = max(len(st.index) - 1, 1)
            self.first_days.max = max(round(st.days(), 2), 0.1)
        self.show_window()
        self.show_sweep()

    def show_live(self, status: Any) -> None:
        """'live' and how far behind perception is (a live source's FollowStatus)."""
        if status is None:
            self.md_live.content = ""
        elif status.live:
            newest = _fmt_time(status.newest_ns * 1e-9) if status.newest_ns else "–"
            self.md_live.content = (
                f"**live** — {status.queued} sweep(s) queued, {status.behind_s:.0f} s behind; "
                f"newest data {newest}"
            )
        else:
            self.md_live.content = f"recording complete: {status.seen} sweeps"

    def show_filter(self) -> None:
        """The robot/recording dropdowns show the state's filter (another browser changed it)."""
        if self.floor_robot is None:
            return
        robot, recording = self.state.sweep_filter
        label = next((k for k, v in self._recording_labels.items() if v == recording), ALL)
        with self._syncing():
            self.floor_robot.value = robot or ALL
            self.floor_recording.value = label

    def show_window(self) -> None:
        st = self.state
        t0, t1 = st.window
        ids = st.window_sweep_ids()
        with self._syncing():
            self.window.value = (round((t0 - st.t_start) / DAY, 2), round((t1 - st.t_start) / DAY, 2))
        what = {
            "paper": f"the paper's {st.paper_n}-sweep subset",
            "everything": "everything",
            "first": "first days",
            "custom": "custom window",
        }.get(st.preset, st.preset)
        self.md_window.content = (
            f"{what}: {len(ids)} sweeps  \n{_fmt_time(t0)} → {_fmt_time(t1)}" if st.index else "no sweeps"
        )

    def show_sweep(self) -> None:
        st = self.state
        if st.current_sweep is None:
            return
        pos = next((i for i, s in enumerate(st.index) if int(s.sweep_id) == st.current_sweep), 0)
        info = st.index[pos]
        with self._syncing():
            self.sweep.value = pos
        who = ""
        if getattr(info, "robot", None) is not None:  # a floor of a shared memory
            who = f" of robot `{info.robot}` ({Path(info.recording).name})"
        self.md_sweep.content = (
            f"sweep {info.sweep_id}{who} at `{info.waypoint}`, {_fmt_time(info.start_ns * 1e-9)}"
        )

    def show_params(self) -> None:
        self.md_detector.content = _detector_line(self.state)
        with self._syncing():
            options = tuple(self.state.detector_options())
            if tuple(self.detector.options) != options:
                self.detector.options = options
            self.detector.value = self.state.detector_requested
            self.preset.value = self.state.params.preset
            for key, handle in self.param_handles.items():
                v = get_param(self.state.params, key)
                handle.value = v if isinstance(v, str) else (int(v) if isinstance(v, int) else float(v))

    def show_reference(self) -> None:
        st = self.state
        regions = st.book.snapshot()
        options = (NO_REGION, *[r.id for r in regions])
        with self._syncing():
            self.selected.options = options
            self.selected.value = st.selected if st.selected in options else NO_REGION
            sel = next((r for r in regions if r.id == st.selected), None)
            if sel is not None:
                self.vertex.max = max(len(sel.coords) - 1, 1)
                self.rename_to.value = sel.label
        lines = [f"- `{r.id}` {r.label} ({r.area:.1f} m²)" for r in regions]
        path = st.book.path
        self.md_ref.content = (
            f"{len(regions)} reference region(s), saved to `{path.name}`" if path else ""
        ) + ("\n\n" + "\n".join(lines) if lines else "")
        if self.move_vertex.value:
            self._update_gizmo()

    def show_clip(self) -> None:
        st = self.state
        with self._syncing():
            self.clip.value = st.clip_height
        seen = f"ceiling measured at {st.ceiling:.2f} m" if st.ceiling is not None else "no ceiling seen"
        how = (
            "just under the ceiling"
            if st.clip_auto and st.ceiling is not None
            else ("default height" if st.clip_auto else "set by hand")
        )
        self.md_clip.content = f"clouds clipped at {st.clip_height:.2f} m ({how}; {seen})"

    def toggle_scoring(self) -> None:
        """The score button: against the truth's reference regions (and show them), or back."""
        if self.state.score_set == "truth":
            self.state.set_score_set("mine")
        else:
            self.state.set_score_set("truth")
            self.state.set_layer("truth", True)  # show what the regions are scored against

    def show_scoring(self) -> None:
        if self.score_truth is not None:
            self.score_truth.label = SCORE_MINE if self.state.score_set == "truth" else SCORE_TRUTH

    def show_draft(self, pts: list[tuple[float, float]]) -> None:
        self.md_draft.content = f"drawing: {len(pts)} point(s)" if pts else ""


def recording_labels(names: list[str]) -> dict[str, str]:
    """Short labels of recordings (their file names; the folder added where two share a name)
    → their names in the memory."""
    out: dict[str, str] = {}
    for name in names:
        p = Path(name)
        label = p.name if sum(Path(n).name == p.name for n in names) == 1 else f"{p.parent.name}/{p.name}"
        while label in out:
            label = f"{label} ({len(out)})"
        out[label] = name
    return out


def floor_point(origin: Any, direction: Any, z: float = 0.0) -> tuple[float, float] | None:
    """Where a click ray meets the floor plane z = ``z`` (None if it points away)."""
    o = np.asarray(origin, float)
    d = np.asarray(direction, float)
    if abs(d[2]) < 1e-9:
        return None
    t = (z - o[2]) / d[2]
    if t <= 0:
        return None
    p = o + t * d
    return float(p[0]), float(p[1])
