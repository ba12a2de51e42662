"""The app's viser scene: the layers' root nodes, colours and heights, and the node helpers every
layer group draws with (:class:`Scene`).

Every layer lives under ``/hcviz/<layer>``; toggling a layer sets the root's ``visible`` (children
follow). Redraws replace nodes by name inside ``server.atomic()`` so a browser never shows half a
redraw.
"""

from __future__ import annotations

import threading
from collections.abc import Sequence
from typing import Any, Literal

import numpy as np
import viser
from shapely.geometry import Polygon

from hcviz.app.controls import LAYERS
from hcviz.app.scene_geometry import polygon_triangles

ROOT = "/hcviz"

# Colours (RGB): the paper's figure uses green tables and red chairs for the initial regions.
C_TABLE = (40, 170, 60)
C_CHAIR = (220, 40, 40)
C_REGION = (0, 200, 220)
C_UNUSED = (150, 150, 150)
"""Unused regions (no person, no chair in many sweeps): grey hatching."""
C_REFERENCE = (255, 150, 0)
C_TRUTH = (150, 60, 255)
C_SELECTED = (255, 0, 200)
C_DRAFT = (250, 220, 0)
C_PEOPLE = (250, 120, 20)
C_PEAK = (255, 255, 255)
C_WAYPOINT = (60, 60, 230)
C_TOP = (120, 90, 50)
C_VIEWPOINT = (90, 200, 90)
C_COVER = (255, 60, 160)
C_REJECTED = {"person_rejected": (150, 150, 150), "chair_rejected": (120, 60, 160)}
C_OBJECTS = (40, 170, 90)
"""Office objects a COCO model saw (green diamonds)."""
MAX_REJECTED_LABELS = 60
"""At most this many rejected detections get a label with their reason (the nearest to the view's
centre are not chosen: the first ones of the window)."""

Z = {
    "map": -0.01,
    "heatmap": 0.005,
    "regions": 0.02,
    "initial": 0.035,
    "reference": 0.05,
    "truth": 0.06,
    "draft": 0.07,
    "clusters": 0.045,
    "chairs": 0.04,
    "peaks": 0.3,
    "waypoints": 0.05,
    "viewpoints": 0.1,
}


RGB = tuple[int, int, int]
C_KINDS: dict[str, RGB] = {
    "workstation": (0, 200, 220),
    "meeting": (70, 110, 255),
    "kitchen": (240, 170, 0),
    "lounge": (200, 90, 220),
    "other": (150, 150, 150),
}
"""The fill of a final region by its label (:data:`hcviz.analysis.labels.LABELS`); the legend's."""
PointShape = Literal["square", "diamond", "circle", "rounded", "sparkle"]


class Scene:
    """One root frame per layer (those this recording has) and the helpers that replace a named
    node of a layer with lines, a mesh or points (an empty input removes the node)."""

    def __init__(self, server: viser.ViserServer, visible: dict[str, bool]) -> None:
        self.server = server
        self.scene = server.scene
        self.lock = threading.RLock()
        """Held while a group draws (the groups share it: one redraw at a time)."""
        self.roots: dict[str, viser.FrameHandle] = {}
        self.scene.set_up_direction("+z")
        for name, _label, _default in LAYERS:
            if name in visible:  # e.g. no truth layer without a truth file
                self.roots[name] = self.scene.add_frame(
                    f"{ROOT}/{name}", show_axes=False, visible=visible[name]
                )

    @staticmethod
    def node(layer: str, name: str) -> str:
        return f"{ROOT}/{layer}/{name}"

    def lines(self, layer: str, name: str, segs: np.ndarray, color: RGB, thickness: float = 0.03) -> None:
        path = self.node(layer, name)
        if len(segs) == 0:
            self.scene.remove_by_name(path)
            return
        self.scene.add_line_segments(path, segs, color, thickness=thickness)

    def mesh(
        self,
        layer: str,
        name: str,
        polys: Sequence[Polygon],
        z: float | Sequence[float],
        color: RGB,
        opacity: float,
    ) -> viser.MeshHandle | None:
        path = self.node(layer, name)
        v, f = polygon_triangles(polys, z)
        if len(f) == 0:
            self.scene.remove_by_name(path)
            return None
        return self.scene.add_mesh_simple(
            path,
            v,
            f,
            color=color,
            opacity=opacity,
            side="double",
            cast_shadow=False,
            receive_shadow=False,
            flat_shading=True,
        )

    def points(
        self, layer: str, name: str, xyz: np.ndarray, color: Any, size: float, shape: PointShape = "circle"
    ) -> None:
        path = self.node(layer, name)
        if len(xyz) == 0:
            self.scene.remove_by_name(path)
            return
        self.scene.add_point_cloud(
            path, np.asarray(xyz, np.float32), color, point_size=size, point_shape=shape, precision="float32"
        )
