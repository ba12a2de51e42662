"""The "Annotation" panel folder: drawing reference regions on the floor (click mode, label,
finish/undo/cancel), selecting, renaming, deleting and moving a vertex of one (the gizmo), and
reference GeoJSON in and out."""

from __future__ import annotations

from typing import Any

import viser

from hcviz.app.layers import Layers
from hcviz.app.panel_base import NO_REGION, Guard, floor_point, page_number, page_text, show_value
from hcviz.app.panel_export import download
from hcviz.app.state import AppState
from hcviz.app.uploads import UploadRefused, check_upload
from hcviz.errors import HcvizError
from hcviz.io_util import dumps_json

MODES = ("navigate", "draw", "select")
MAX_GEOJSON_BYTES = 5_000_000
"""An imported reference GeoJSON larger than this is refused (thousands of regions fit in 1 MB)."""


class AnnotationPanel:
    """The "Annotation" folder and the clicks on the floor it asks for."""

    def __init__(
        self, gui: viser.GuiApi, server: viser.ViserServer, state: AppState, layers: Layers, guard: Guard
    ) -> None:
        self.server = server
        self.state = state
        self.layers = layers
        self._guard = guard
        self.click_registered = False
        """Whether floor clicks come here (the draw and select modes)."""
        with gui.add_folder("Annotation", order=5):
            self.mode: viser.GuiDropdownHandle[str] = gui.add_dropdown(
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
            self.selected: viser.GuiDropdownHandle[str] = gui.add_dropdown(
                "Reference region", (NO_REGION,), initial_value=NO_REGION
            )
            self.rename_to = gui.add_text("Rename to", "")
            self.rename = gui.add_button("Rename")
            self.delete = gui.add_button("Delete region", color="red")
            self.vertex: viser.GuiSliderHandle[int] = gui.add_slider(
                "Vertex", min=0, max=3, step=1, initial_value=0
            )
            self.move_vertex = gui.add_checkbox("Move vertex (drag the gizmo)", initial_value=False)
            self.import_ref = gui.add_upload_button("Import GeoJSON", mime_type="application/geo+json")
            self.export_ref = gui.add_button("Export reference GeoJSON")
            ref = state.book.path
            self.md_ref = gui.add_markdown(f"saved to `{ref.name}`" if ref else "")
        self._wire()
        state.on("reference", lambda _r: self.show_reference())
        state.on("selection", lambda _r: self.show_reference())
        state.on("draft", self.show_draft)
        self.show_reference()

    def _wire(self) -> None:
        st, guard = self.state, self._guard

        @self.mode.on_update
        def _(_e: Any) -> None:
            self._set_click_mode(self.mode.value if self.mode.value in MODES else "navigate")

        @self.finish.on_click
        def _(_e: Any) -> None:
            st.finish_draft(page_text(self.label.value))

        self.undo.on_click(lambda _e: st.undo_draft_point())
        self.cancel.on_click(lambda _e: st.cancel_draft())

        @self.label.on_update
        def _(_e: Any) -> None:
            st.draft_label = page_text(self.label.value)

        @self.selected.on_update
        def _(_e: Any) -> None:
            if guard.user():
                v = self.selected.value
                with guard.page_value("Reference region", self.show_reference):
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
            if guard.user():
                with guard.page_value("Vertex", self.show_reference):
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
        def _(e: viser.GuiEvent[viser.GuiButtonHandle]) -> None:
            download(e, "reference.geojson", dumps_json(st.export_reference(), indent=1).encode())

    # -- clicks on the floor ----------------------------------------------------------------------

    def _set_click_mode(self, mode: str) -> None:
        if mode == "navigate":
            if self.click_registered:
                self.server.scene.remove_click_callback(self._on_click)
                self.click_registered = False
            return
        if not self.click_registered:
            self.server.scene.on_click()(self._on_click)
            self.click_registered = True

    def _on_click(self, event: viser.SceneClickEvent) -> None:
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
            self.layers.references.show_vertex_gizmo(st.selected, int(self.vertex.value))
        else:
            self.layers.references.show_vertex_gizmo(None, None)

    # -- state → GUI ------------------------------------------------------------------------------

    def show_reference(self) -> None:
        st = self.state
        regions = st.book.snapshot()
        options = (NO_REGION, *[r.id for r in regions])
        with self._guard.syncing():
            self.selected.options = options
            show_value(self.selected, st.selected if st.selected in options else NO_REGION)
            sel = next((r for r in regions if r.id == st.selected), None)
            if sel is not None:
                self.vertex.max = max(len(sel.coords) - 1, 1)
                show_value(self.rename_to, sel.label)
        lines = [f"- `{r.id}` {r.label} ({r.area:.1f} m²)" for r in regions]
        path = st.book.path
        self.md_ref.content = (
            f"{len(regions)} reference region(s), saved to `{path.name}`" if path else ""
        ) + ("\n\n" + "\n".join(lines) if lines else "")
        if self.move_vertex.value:
            self._update_gizmo()

    def show_draft(self, pts: list[tuple[float, float]]) -> None:
        self.md_draft.content = f"drawing: {len(pts)} point(s)" if pts else ""
