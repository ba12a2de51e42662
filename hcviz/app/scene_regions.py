"""The final regions in the app's scene: one fill, outline and label per region, updated in place
(a region that stays as it was sends nothing); the old drawing (every node replaced) is kept as
``bench/bench_app.py``'s baseline."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import viser

from hcviz.app.scene import C_KINDS, C_REGION, C_UNUSED, RGB, ROOT, Scene, Z
from hcviz.app.scene_geometry import geometry_digest, hatch_segments, polygon_segments, polygon_triangles
from hcviz.reasoning.algorithm1 import ReasoningResult


@dataclass
class RegionNodes:
    """The nodes that draw one final region, under their own frame ``/hcviz/regions/n<slot>``
    (``fill``, ``outline``, ``label``), and what was last sent to them."""

    frame: viser.FrameHandle
    fill: viser.MeshHandle
    outline: viser.LineSegmentsHandle
    label: viser.LabelHandle | None = None
    digest: bytes = b""
    """The digest of the region geometry the fill and outline show."""
    rid: str = ""
    """The id of the region they showed last."""
    handlers: int = 0
    """How many of the layer's click handlers the fill has."""

    @classmethod
    def add(
        cls, scene: viser.SceneApi, slot: int, v: np.ndarray, f: np.ndarray, segs: np.ndarray, colour: RGB
    ) -> RegionNodes:
        root = f"{ROOT}/regions/n{slot}"
        frame = scene.add_frame(root, show_axes=False)
        fill = scene.add_mesh_simple(
            f"{root}/fill",
            v,
            f,
            color=colour,
            opacity=0.35,
            side="double",
            cast_shadow=False,
            receive_shadow=False,
            flat_shading=True,
        )
        outline = scene.add_line_segments(
            f"{root}/outline", segs, np.asarray(C_REGION, np.uint8), thickness=0.05
        )
        return cls(frame, fill, outline)

    def set_label(self, scene: viser.SceneApi, text: str, position: tuple[float, float, float]) -> None:
        """Its label's text and position (updated in place; added the first time)."""
        if self.label is None:
            self.label = scene.add_label(f"{self.frame.name}/label", text, position=position)
            return
        self.label.text = text
        self.label.position = position
        self.label.visible = True


class FinalRegions:
    """The ``regions`` layer's final regions (and its hatched unused regions) on ``scene``."""

    def __init__(self, scene: Scene) -> None:
        self._scene = scene
        self.scene = scene.scene
        self.slots: list[RegionNodes] = []
        """The nodes the final regions are drawn with (as many as the most regions drawn at once)."""
        self.click_handlers: list[Callable[[Any], None]] = []
        """Called with the click event of the final regions' fill (``hcviz.app.occupancy``)."""

    def draw(self, r: ReasoningResult, labels: dict[str, str] | None = None) -> None:
        """Final regions: translucent, coloured by their label (:data:`C_KINDS`; cyan without
        labels), with outlines and the label written on each.

        One fill, one outline and one label per region, each region drawn by the nodes that last
        drew its geometry (compared by digest: an unchanged region sends nothing, or its label's
        new text when its id or kind changed), else by those that last drew its id (a reshaped
        region: its geometry is updated in place), else by spare ones; nodes no region needs are
        hidden, never removed, and nodes are added only when more regions are shown than ever."""
        labels = labels or {}
        if not self._scene.in_place:
            self._draw_rebuild(r, labels)
            return
        z = Z["regions"]
        want = [(str(reg.id), reg, geometry_digest([reg.polygon])) for reg in r.regions]
        slots = self.slots
        free = set(range(len(slots)))
        chosen: dict[int, int] = {}  # region (index in want) -> slot
        by_digest: dict[bytes, list[int]] = {}
        for k in free:
            by_digest.setdefault(slots[k].digest, []).append(k)
        for i, (_rid, _reg, digest) in enumerate(want):  # the same geometry: the same nodes
            if by_digest.get(digest):
                chosen[i] = by_digest[digest].pop()
                free.discard(chosen[i])
        by_rid = {slots[k].rid: k for k in free}
        for i, (rid, _reg, _digest) in enumerate(want):  # a reshaped region: the nodes of its id
            if i not in chosen and by_rid.get(rid) in free:
                chosen[i] = by_rid[rid]
                free.discard(chosen[i])
        spare = sorted(free)
        handlers = self.click_handlers
        for i, (rid, reg, digest) in enumerate(want):
            kind = labels.get(rid, "workstation")
            if i in chosen:
                k = chosen[i]
            else:
                k = spare.pop(0) if spare else len(slots)
            if k == len(slots) or slots[k].digest != digest:
                v, f = polygon_triangles([reg.polygon], z)
                segs = polygon_segments([reg.polygon], z + 0.005)
                if k == len(slots):
                    slots.append(RegionNodes.add(self.scene, k, v, f, segs, C_KINDS.get(kind, C_REGION)))
                else:
                    slots[k].fill.vertices = v
                    slots[k].fill.faces = f
                    slots[k].outline.points = segs
            nodes = slots[k]
            nodes.digest, nodes.rid = digest, rid
            nodes.fill.color = C_KINDS.get(kind, C_REGION)
            for handler in handlers[nodes.handlers :]:
                nodes.fill.on_click(handler)
            nodes.handlers = len(handlers)
            nodes.frame.visible = True
            if labels:
                c = reg.polygon.representative_point()
                nodes.set_label(self.scene, f"{rid}: {labels.get(rid, '?')}", (float(c.x), float(c.y), 0.3))
            elif nodes.label is not None:
                nodes.label.visible = False
        for k in spare:  # nodes no region needs now wait, hidden, for the next move
            slots[k].frame.visible = False
            slots[k].rid = ""
        unused = [reg.polygon for reg in r.unused_regions]
        segs_u = [polygon_segments(unused, z + 0.005), hatch_segments(unused, z + 0.005)] if unused else []
        self._scene.lines(
            "regions", "unused", np.concatenate(segs_u) if segs_u else np.zeros((0, 2, 3)), C_UNUSED, 0.02
        )

    def _draw_rebuild(self, r: ReasoningResult, labels: dict[str, str]) -> None:
        """The old path (``bench/bench_app.py``'s baseline): one fill per kind, every node of the
        layer replaced, the labels removed and added again, on every redraw."""
        polys = [reg.polygon for reg in r.regions]
        for kind, colour in C_KINDS.items():
            mine = [reg.polygon for reg in r.regions if labels.get(str(reg.id), "workstation") == kind]
            fill = self._scene.mesh("regions", f"fill-{kind}", mine, Z["regions"], colour, 0.35)
            if fill is not None:
                for handler in self.click_handlers:
                    fill.on_click(handler)
        self._scene.lines("regions", "outline", polygon_segments(polys, Z["regions"] + 0.005), C_REGION, 0.05)
        labels_root = self._scene.node("regions", "labels")
        self.scene.remove_by_name(labels_root)
        for reg in r.regions if labels else []:
            c = reg.polygon.representative_point()
            text = f"{reg.id}: {labels.get(str(reg.id), '?')}"
            self.scene.add_label(f"{labels_root}/r{reg.id}", text, position=(float(c.x), float(c.y), 0.3))

    def clear(self) -> None:
        """Remove every node of the layer (the next draw starts afresh)."""
        for nodes in self.slots:
            nodes.frame.remove()
        self.slots.clear()
        for name in [f"fill-{kind}" for kind in C_KINDS] + ["outline", "labels", "unused"]:
            self.scene.remove_by_name(self._scene.node("regions", name))
