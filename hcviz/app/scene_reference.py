"""The reference regions in the app's scene: the user's (orange, the selected one with its
vertices and a gizmo to move one), the polygon being drawn (yellow) and the truth file's (purple)."""

from __future__ import annotations

import numpy as np
import viser

from hcviz.app.references import RefRegion
from hcviz.app.scene import C_DRAFT, C_REFERENCE, C_SELECTED, C_TRUTH, ROOT, Scene, Z
from hcviz.app.scene_geometry import polygon_segments
from hcviz.app.state import AppState


class ReferenceLayers:
    """The ``reference`` and ``truth`` layers and the vertex gizmo."""

    def __init__(self, scene: Scene, state: AppState) -> None:
        self._scene = scene
        self.scene = scene.scene
        self.server = scene.server
        self.state = state
        self.gizmo: viser.TransformControlsHandle | None = None
        self._gizmo_target: tuple[str, int] | None = None

    def draw_reference(self, regions: list[RefRegion] | None = None) -> None:
        """Reference regions (orange), the selected one highlighted with its vertices."""
        regions = self.state.book.snapshot() if regions is None else regions
        sel = self.state.selected
        polys = [r.polygon() for r in regions if len(r.coords) >= 3]
        with self.server.atomic():
            self._scene.mesh("reference", "fill", polys, Z["reference"], C_REFERENCE, 0.25)
            self._scene.lines(
                "reference", "outline", polygon_segments(polys, Z["reference"] + 0.005), C_REFERENCE, 0.05
            )
            chosen = [r for r in regions if r.id == sel]
            if chosen:
                ring = np.asarray(chosen[0].coords)
                self._scene.lines(
                    "reference", "selected", polygon_segments([ring], Z["reference"] + 0.01), C_SELECTED, 0.07
                )
                self._scene.points(
                    "reference",
                    "vertices",
                    np.column_stack([ring, np.full(len(ring), 0.08)]),
                    C_SELECTED,
                    0.15,
                )
            else:
                self._scene.lines("reference", "selected", np.zeros((0, 2, 3)), C_SELECTED)
                self._scene.points("reference", "vertices", np.zeros((0, 3)), C_SELECTED, 0.15)
            items: dict[str, tuple[str, tuple[float, float, float]]] = {}
            for r in regions:
                if len(r.coords) >= 3:
                    c = r.polygon().representative_point()
                    items[str(r.id)] = (r.label, (float(c.x), float(c.y), 0.3))
            self._scene.labels("reference", "labels", items)

    def draw_truth(self) -> None:
        """The truth file's reference regions (purple outlines, over the cyan final regions they
        score): what the simulator's annotator drew; only for a recording with a truth file."""
        refs = self.state.truth_references
        if "truth" not in self._scene.roots or not refs:
            return
        segs = polygon_segments([r.polygon for r in refs], Z["truth"])
        self._scene.lines("truth", "outline", segs, C_TRUTH, 0.035)

    def draw_draft(self, pts: list[tuple[float, float]]) -> None:
        """The polygon being drawn: its points and open outline (yellow)."""
        ring = np.asarray(pts, float).reshape(-1, 2)
        with self.server.atomic():
            self._scene.points(
                "reference",
                "draft_points",
                np.column_stack([ring, np.full(len(ring), Z["draft"])]),
                C_DRAFT,
                0.15,
            )
            self._scene.lines(
                "reference",
                "draft_lines",
                polygon_segments([ring], Z["draft"], closed=False) if len(ring) >= 2 else np.zeros((0, 2, 3)),
                C_DRAFT,
                0.04,
            )

    def show_vertex_gizmo(self, rid: str | None, index: int | None) -> None:
        """Transform controls on one vertex of a reference region (drag moves it, saved on release)."""
        path = f"{ROOT}/reference_gizmo"
        if rid is None or index is None:
            if self.gizmo is not None:
                self.gizmo.remove()
                self.gizmo = None
            self._gizmo_target = None
            return
        region = self.state.book.get(rid)
        index = int(index) % len(region.coords)
        x, y = region.coords[index]
        self._gizmo_target = (rid, index)
        if self.gizmo is not None:
            self.gizmo.remove()
        self.gizmo = self.scene.add_transform_controls(
            path,
            scale=0.6,
            active_axes=(True, True, False),
            disable_rotations=True,
            depth_test=False,
            position=(x, y, Z["reference"] + 0.02),
        )

        @self.gizmo.on_update
        def _(event: viser.TransformControlsEvent) -> None:
            if self._gizmo_target is None or self.gizmo is None:
                return
            rid_, idx_ = self._gizmo_target
            px, py, _pz = event.target.position
            if event.phase == "end":  # saved on release
                self.state.move_vertex(rid_, idx_, float(px), float(py))
            else:  # live preview of the outline while dragging
                ring = np.asarray(self.state.book.get(rid_).coords, float)
                ring[idx_] = (px, py)
                self._scene.lines(
                    "reference", "selected", polygon_segments([ring], Z["reference"] + 0.01), C_SELECTED, 0.07
                )
