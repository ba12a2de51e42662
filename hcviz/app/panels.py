"""The GUI panels, one folder per module, built on ``server.gui`` (shared by every browser):

=====================  ======================================  ==============================
attribute              folder                                  module
=====================  ======================================  ==============================
``metrics``            Metrics                                 :mod:`hcviz.app.panel_metrics`
``recording``          Recording (detector, progress, floor)   :mod:`hcviz.app.panel_recording`
``time``               Time (window, sweep, play, presets)     :mod:`hcviz.app.panel_time`
``view``               Layers (layers, clip, camera)           :mod:`hcviz.app.panel_layers`
``parameters``         Parameters                              :mod:`hcviz.app.panel_parameters`
``annotation``         Annotation (reference regions)          :mod:`hcviz.app.panel_annotation`
``export``             Export                                  :mod:`hcviz.app.panel_export`
=====================  ======================================  ==============================

Each keeps one typed handle per element; its callbacks only call :class:`AppState` methods, and
state → GUI updates run under the shared :class:`~hcviz.app.panel_base.Guard` so that they do not
echo back into the state.
"""

from __future__ import annotations

import viser

from hcviz.app.layers import Layers
from hcviz.app.panel_annotation import MAX_GEOJSON_BYTES, AnnotationPanel
from hcviz.app.panel_base import Guard
from hcviz.app.panel_export import ExportPanel
from hcviz.app.panel_layers import LayersPanel
from hcviz.app.panel_metrics import MetricsPanel
from hcviz.app.panel_parameters import ParametersPanel
from hcviz.app.panel_recording import RecordingPanel
from hcviz.app.panel_time import TimePanel
from hcviz.app.state import AppState
from hcviz.app.uploads import limit_uploads


class Panels:
    """Every GUI folder of the app, in order."""

    def __init__(self, server: viser.ViserServer, state: AppState, layers: Layers) -> None:
        self.server = server
        self.state = state
        gui = server.gui
        gui.configure_theme(control_width="large", dark_mode=False, show_logo=False, show_share_button=False)
        guard = Guard(state)
        self.metrics = MetricsPanel(gui, state, guard)
        self.recording = RecordingPanel(gui, state, guard)
        self.time = TimePanel(gui, state, guard)
        self.view = LayersPanel(gui, server, state, layers, guard)
        self.parameters = ParametersPanel(gui, state, guard)
        self.annotation = AnnotationPanel(gui, server, state, layers, guard)
        self.export = ExportPanel(gui, server, state)
        limit_uploads(server, MAX_GEOJSON_BYTES, lambda text: state.notify("error", text))
        state.on("params", lambda _p: self.show_params())
        if state.analysis is not None:
            self.metrics.show_analysis(state.analysis)

    def show_params(self) -> None:
        """The parameters changed (a slider, a preset, a file, a detector switch)."""
        self.recording.show_detector()
        self.parameters.show_params()
