"""The app's viser scene: the layers' root nodes, colours and heights, and the node helpers every
layer group draws with (:class:`Scene`).

Every layer lives under ``/hcviz/<layer>``; toggling a layer sets the root's ``visible`` (children
follow). A redraw updates the nodes that stay in place (viser sends only the properties that
changed; nothing is removed and added again), adds and removes the others, all inside
``server.atomic()`` so a browser never shows half a redraw.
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
from hcviz.app.viser_adapter import set_props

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
        self._labels: dict[str, dict[str, viser.LabelHandle]] = {}
        """Per label group (its root node): key → the label drawn there (:meth:`labels`)."""
        self.in_place = True
        """Update a node that stays in place (False: the old path, kept as ``bench/bench_app.py``'s
        baseline: every redraw replaces its nodes, a label group is removed and added again)."""
        self.one_message = True
        """An in-place update sends the changed properties of a node in one message
        (:func:`~hcviz.app.viser_adapter.set_props`; False: one message per property, as viser's
        setters do, the path before, kept as ``bench/bench_app.py``'s baseline)."""
        self.scene.set_up_direction("+z")
        self.shadows = False
        """Whether viser's default lights cast shadows (its default; False here: the layers draw
        with ``cast_shadow``/``receive_shadow`` off, so the lights' cascaded shadow maps, rendered
        on every frame, show nothing on the default layers, and a software renderer spends ~7–20 %
        less per frame, ``bench/bench_app.py``); :meth:`set_shadows` puts viser's default back."""
        self.scene.configure_default_lights(enabled=True, cast_shadow=self.shadows)
        for name, _label, _default in LAYERS:
            if name in visible:  # e.g. no truth layer without a truth file
                self.roots[name] = self.scene.add_frame(
                    f"{ROOT}/{name}", show_axes=False, visible=visible[name]
                )

    def set_shadows(self, on: bool) -> None:
        """Let the default lights cast shadows (viser's default) or not (the app's)."""
        self.shadows = on
        self.scene.configure_default_lights(enabled=True, cast_shadow=on)

    @staticmethod
    def node(layer: str, name: str) -> str:
        return f"{ROOT}/{layer}/{name}"

    def _existing(self, path: str, cls: type[viser.SceneNodeHandle]) -> Any:
        """The node at ``path`` when it is a ``cls`` (a node of another kind is removed)."""
        found = self.scene.get_handle_by_name(path)
        if not self.in_place:
            return None
        if found is None or isinstance(found, cls):
            return found
        found.remove()
        return None

    def lines(self, layer: str, name: str, segs: np.ndarray, color: RGB, thickness: float = 0.03) -> None:
        """Line segments (S, 2, 3) in one colour; an existing node is updated in place (only the
        properties that changed are sent), an empty input removes it."""
        path = self.node(layer, name)
        if len(segs) == 0:
            self.scene.remove_by_name(path)
            return
        old: viser.LineSegmentsHandle | None = self._existing(path, viser.LineSegmentsHandle)
        if old is None:
            self.scene.add_line_segments(path, segs, color, thickness=thickness)
            return
        self.update(
            old, points=np.asarray(segs, np.float32), colors=np.asarray(color, np.uint8), thickness=thickness
        )

    def mesh(
        self,
        layer: str,
        name: str,
        polys: Sequence[Polygon],
        z: float | Sequence[float],
        color: RGB,
        opacity: float,
    ) -> viser.MeshHandle | None:
        """A triangle mesh filling the polygons; an existing node is updated in place, an empty
        input removes it. Returns the node's handle (None when removed)."""
        path = self.node(layer, name)
        v, f = polygon_triangles(polys, z)
        if len(f) == 0:
            self.scene.remove_by_name(path)
            return None
        old: viser.MeshHandle | None = self._existing(path, viser.MeshHandle)
        if old is None:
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
        self.update(old, vertices=v, faces=f, color=color, opacity=opacity)
        return old

    def points(
        self, layer: str, name: str, xyz: np.ndarray, color: Any, size: float, shape: PointShape = "circle"
    ) -> None:
        """A point cloud (one colour or one per point); an existing node is updated in place, an
        empty input removes it."""
        path = self.node(layer, name)
        if len(xyz) == 0:
            self.scene.remove_by_name(path)
            return
        pts = np.asarray(xyz, np.float32)
        old: viser.PointCloudHandle | None = self._existing(path, viser.PointCloudHandle)
        if old is None:
            self.scene.add_point_cloud(
                path, pts, color, point_size=size, point_shape=shape, precision="float32"
            )
            return
        cols = np.asarray(color)
        if cols.dtype != np.uint8:  # as viser casts them: floats in [0, 1], integers in [0, 255]
            cols = np.clip(cols * 255.0 if np.issubdtype(cols.dtype, np.floating) else cols, 0, 255)
        # colours (3,) or (N, 3), as add_point_cloud keeps them
        self.update(old, points=pts, colors=cols.astype(np.uint8), point_size=size, point_shape=shape)

    def update(self, handle: viser.SceneNodeHandle, **props: Any) -> None:
        """Set properties of a node in place: the changed ones in one message
        (:attr:`one_message`), else one message each; an unchanged one sends nothing."""
        if self.one_message:
            set_props(handle, **props)
            return
        for name, value in props.items():
            setattr(handle, name, value)

    def labels(
        self, layer: str, group: str, items: dict[str, tuple[str, tuple[float, float, float]]]
    ) -> None:
        """The labels of one group (``key → (text, position)``) at ``<layer>/<group>/<key>``: a
        label that stays is updated in place (only a changed text or position is sent), the others
        are added or removed."""
        root = self.node(layer, group)
        with self.lock:
            if not self.in_place:  # the old path
                self.scene.remove_by_name(root)
                self._labels.pop(root, None)
                for key, (text, position) in items.items():
                    self.scene.add_label(f"{root}/{key}", text, position=position)
                return
            if root not in self._labels:  # labels drawn there before are not tracked: cleared once
                self.scene.remove_by_name(root)
            mine = self._labels.setdefault(root, {})
            for key in list(mine):
                handle = mine[key]
                if self.scene.get_handle_by_name(handle.name) is not handle:  # removed with a parent
                    del mine[key]
                elif key not in items:
                    handle.remove()
                    del mine[key]
            for key, (text, position) in items.items():
                old = mine.get(key)
                if old is None:
                    mine[key] = self.scene.add_label(f"{root}/{key}", text, position=position)
                else:
                    self.update(old, text=text)
                    old.position = position
