"""The "Layers" panel folder: a checkbox per scene layer, the clouds' clip height (following the
measured ceiling until set by hand) and "Reset camera"."""

from __future__ import annotations

from typing import Any

import viser

from hcviz.app.controls import LAYERS
from hcviz.app.layers import Layers
from hcviz.app.panel_base import Guard, page_number, show_value
from hcviz.app.state import AppState
from hcviz.app.view import CLIP_MAX, CLIP_MIN, CLIP_STEP


class LayersPanel:
    """The "Layers" folder."""

    def __init__(
        self, gui: viser.GuiApi, server: viser.ViserServer, state: AppState, layers: Layers, guard: Guard
    ) -> None:
        self.server = server
        self.state = state
        self.layers = layers
        self._guard = guard
        self.layer_boxes: dict[str, viser.GuiCheckboxHandle] = {}
        with gui.add_folder("Layers", order=3):
            for lname, label, _default in LAYERS:
                if lname in state.layers:  # e.g. no truth layer without a truth file
                    self.layer_boxes[lname] = gui.add_checkbox(label, initial_value=state.layers[lname])
            self.clip: viser.GuiSliderHandle[float] = gui.add_slider(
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
        self._wire()
        state.on("layers", self._layer_changed)
        state.on("clip", lambda _h: self.show_clip())
        self.show_clip()

    def _wire(self) -> None:
        st, guard = self.state, self._guard
        for lname, box in self.layer_boxes.items():

            def make(lname: str = lname, box: viser.GuiCheckboxHandle = box) -> None:
                @box.on_update
                def _(_e: Any) -> None:
                    if guard.user():
                        st.set_layer(lname, bool(box.value))

            make()

        @self.clip.on_update
        def _(_e: Any) -> None:
            if guard.user():
                with guard.page_value("Clip clouds above (m)", self.show_clip):
                    st.set_clip_height(page_number("Clip clouds above (m)", self.clip.value))

        self.clip_ceiling.on_click(lambda _e: st.clip_under_ceiling())

        @self.reset_view.on_click
        def _(e: viser.GuiEvent[viser.GuiButtonHandle]) -> None:
            clients = [e.client] if e.client is not None else list(self.server.get_clients().values())
            for c in clients:
                self.layers.floor.reset_camera(c)

    def _layer_changed(self, name: str, visible: bool) -> None:
        with self._guard.syncing():
            show_value(self.layer_boxes[name], visible)

    def show_clip(self) -> None:
        st = self.state
        with self._guard.syncing():
            show_value(self.clip, st.clip_height)
        seen = f"ceiling measured at {st.ceiling:.2f} m" if st.ceiling is not None else "no ceiling seen"
        how = (
            "just under the ceiling"
            if st.clip_auto and st.ceiling is not None
            else ("default height" if st.clip_auto else "set by hand")
        )
        self.md_clip.content = f"clouds clipped at {st.clip_height:.2f} m ({how}; {seen})"
