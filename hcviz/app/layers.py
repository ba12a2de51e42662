"""The viser scene of the app state, shared by every client: one group per kind of layer, each
drawing under its layers' root nodes (:mod:`hcviz.app.scene`):

* :attr:`Layers.floor` (:mod:`hcviz.app.scene_floor`): the map, the floor's extent, the camera;
* :attr:`Layers.sweeps` (:mod:`hcviz.app.scene_sweeps`): clouds, frusta, waypoints;
* :attr:`Layers.references` (:mod:`hcviz.app.scene_reference`): reference regions, the draft,
  the truth's, the vertex gizmo;
* :attr:`Layers.analysis` (:mod:`hcviz.app.scene_analysis`): everything an analysis draws.

:class:`Layers` wires the state's events to them; toggling a layer sets its root's ``visible``.
"""

from __future__ import annotations

import threading
from typing import Any

import viser

from hcviz.app.scene import Scene
from hcviz.app.scene_analysis import AnalysisLayers
from hcviz.app.scene_floor import FloorLayer
from hcviz.app.scene_reference import ReferenceLayers
from hcviz.app.scene_sweeps import SweepLayers
from hcviz.app.state import AppState


class Layers:
    """Draws the app state into a viser server's scene (shared by every client)."""

    def __init__(
        self,
        server: viser.ViserServer,
        state: AppState,
        *,
        cloud_points: int = 60000,
        keep_sweeps: int = 12,
        thumb_width: int = 96,
    ) -> None:
        self.server = server
        self.state = state
        self._stop = threading.Event()
        self.scene = Scene(server, state.layers)
        self.floor = FloorLayer(self.scene, state.source)
        self.references = ReferenceLayers(self.scene, state)
        self.floor.draw_map()
        self.references.draw_truth()
        self.sweeps = SweepLayers(
            self.scene,
            state,
            self.floor,
            self._stop,
            cloud_points=cloud_points,
            keep_sweeps=keep_sweeps,
            thumb_width=thumb_width,
        )
        self.analysis = AnalysisLayers(
            self.scene, state, self.floor, self._stop, lambda: list(self.sweeps.waypoints.values())
        )
        state.on("clip", lambda _h: self.sweeps.apply_clip())
        state.on("layers", self._on_layer)
        state.on("reference", lambda regions: self.references.draw_reference(regions))
        state.on("selection", lambda _rid: self.references.draw_reference())
        state.on("draft", self.references.draw_draft)
        state.on("sweep", lambda sid: self.sweeps.show_sweep(sid))
        state.on("index", self._on_index)
        self.references.draw_reference()
        if state.current_sweep is not None:
            self.sweeps.show_sweep(state.current_sweep)

    def stop(self) -> None:
        self._stop.set()
        self.sweeps.stop()

    def _on_index(self, _index: Any) -> None:
        """A live source's index grew: the map, when the recording had none to draw before."""
        if self.floor.bounds is None:
            self.floor.draw_map()

    def _on_layer(self, name: str, visible: bool) -> None:
        if visible:
            self.analysis.show_layer(name)
        self.scene.roots[name].visible = visible
