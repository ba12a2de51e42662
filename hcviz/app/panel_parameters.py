"""The "Parameters" panel folder: the preset, one control per tunable parameter
(:data:`hcviz.app.controls.PARAM_SPECS`), and parameter files by name or upload."""

from __future__ import annotations

from typing import Any

import viser

from hcviz.app.controls import PARAM_SPECS, get_param
from hcviz.app.panel_base import Guard, show_value
from hcviz.app.paramfiles import MAX_PARAMS_BYTES
from hcviz.app.state import AppState
from hcviz.app.uploads import UploadRefused, check_upload
from hcviz.errors import HcvizError, ParamsError
from hcviz.params import PRESETS

ParamHandle = viser.GuiDropdownHandle[str] | viser.GuiSliderHandle[int] | viser.GuiSliderHandle[float]


class ParametersPanel:
    """The "Parameters" folder (the detector, perception's one choice, is the Recording folder's)."""

    def __init__(self, gui: viser.GuiApi, state: AppState, guard: Guard) -> None:
        self.state = state
        self._guard = guard
        self.param_handles: dict[str, ParamHandle] = {}
        with gui.add_folder("Parameters", order=4):
            self.preset: viser.GuiDropdownHandle[str] = gui.add_dropdown(
                "Preset",
                tuple(PRESETS),
                initial_value=state.params.preset,
                hint="paper: the paper's method bit for bit; hcviz: tighter, usage-pruned regions (the sliders show its values)",
            )
            for spec in PARAM_SPECS:
                value = get_param(state.params, spec.key)
                h: ParamHandle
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
        self._wire()

    def _wire(self) -> None:
        st, guard = self.state, self._guard
        for key, handle in self.param_handles.items():

            def bind(key: str = key, handle: ParamHandle = handle) -> None:
                @handle.on_update
                def _(_e: Any) -> None:
                    if guard.user():
                        try:
                            st.set_param(key, handle.value)
                        except ParamsError as exc:  # a bad value from the page: say so, show the valid one
                            st.notify("error", str(exc))
                            self.show_params()

            bind()

        self.reset_params.on_click(lambda _e: st.reset_params())

        @self.preset.on_update
        def _(_e: Any) -> None:
            if guard.user():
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

    def show_params(self) -> None:
        with self._guard.syncing():
            show_value(self.preset, self.state.params.preset)
            for key, handle in self.param_handles.items():
                v = get_param(self.state.params, key)
                shown: Any = v if isinstance(v, str) else (int(v) if isinstance(v, int) else float(v))
                show_value(handle, shown)
