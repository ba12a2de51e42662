"""The final regions in the app's scene: one fill, outline and label per region, updated in place
(a region that stays as it was sends nothing, a changed one at most :data:`MAX_PER_REGION`
messages where the nodes allow it); the earlier in-place drawing (one message per property, the
label on the region's representative point) and the old drawing (every node replaced) are kept as
``bench/bench_app.py``'s baselines."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import viser
from scipy.optimize import linear_sum_assignment
from shapely.geometry import Polygon

from hcviz.app.scene import C_KINDS, C_REGION, C_UNUSED, RGB, ROOT, Scene, Z
from hcviz.app.scene_geometry import geometry_digest, hatch_segments, polygon_segments, polygon_triangles
from hcviz.reasoning.algorithm1 import ReasoningResult

MAX_PER_REGION = 4
"""The scene messages a changed final region may cost (tests/app/test_scene_messages.py)."""
LABEL_Z = 0.3
NEW_SLOT = 9
"""What drawing a region on nodes added for it costs, in messages (frame, fill, outline and label,
their visibility and the label's position), as :func:`_cost` counts them."""
OVER = 1000
"""Added to the cost of a region on a slot that would take more than :data:`MAX_PER_REGION`
messages: the assignment avoids it wherever any other assignment can."""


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
    """The id of the region they showed last (kept while hidden: the same region coming back
    finds them)."""
    handlers: int = 0
    """How many of the layer's click handlers the fill has."""
    colour: RGB = C_REGION
    text: str = ""
    """The label's text (shown or not)."""
    anchor: tuple[float, float, float] | None = None
    """The label's position."""
    shown: bool = True
    """Whether the frame is visible."""
    label_shown: bool = False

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
        return cls(frame, fill, outline, colour=colour)

    def set_label(self, scene: viser.SceneApi, text: str, position: tuple[float, float, float]) -> None:
        """Its label's text and position (updated in place; added the first time)."""
        if self.label is None:
            self.label = scene.add_label(f"{self.frame.name}/label", text, position=position)
            return
        self.label.text = text
        self.label.position = position
        self.label.visible = True


@dataclass
class _Wanted:
    """One final region as it is to be drawn."""

    rid: str
    polygon: Polygon
    digest: bytes
    colour: RGB
    text: str | None
    """The label's text (None: no labels yet, the label hidden)."""
    anchor: tuple[float, float, float]


def _cost(w: _Wanted, s: RegionNodes) -> int:
    """The scene messages drawing ``w`` on the nodes of ``s`` sends (one per node whose properties
    change, one per visibility or position change)."""
    n = 0 if s.shown else 1
    if s.digest != w.digest:
        n += 2  # the fill's geometry and colour in one message, the outline
    elif s.colour != w.colour:
        n += 1
    if w.text is None:
        return n + (1 if s.label is not None and s.label_shown else 0)
    if s.label is None:
        return n + 3  # added: the label, its position, its visibility
    n += (s.text != w.text) + (s.anchor != w.anchor) + (not s.label_shown)
    return n


def _assign(want: list[_Wanted], slots: list[RegionNodes]) -> list[int]:
    """The slot each region is drawn on (``len(slots)`` and above: nodes added for it), chosen
    to send the fewest messages in all, no region over :data:`MAX_PER_REGION` where avoidable
    (a slot left over costs its hiding when shown)."""
    if not want:
        return []
    n_s = len(slots)
    cost = np.full((len(want), n_s + len(want)), float(NEW_SLOT + (OVER if NEW_SLOT > MAX_PER_REGION else 0)))
    for j, s in enumerate(slots):
        left = 1 if s.shown else 0  # what leaving it unused costs
        for i, w in enumerate(want):
            c = _cost(w, s)
            cost[i, j] = c + (OVER if c > MAX_PER_REGION else 0) - left
    rows, cols = linear_sum_assignment(cost)
    out = [0] * len(want)
    extra = n_s
    for i, j in zip(rows, cols):
        if j >= n_s:
            j, extra = extra, extra + 1
        out[int(i)] = int(j)
    return out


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

        One fill, one outline and one label per region. Each region's label sits on its source
        table (inside the region, where the table is: it stays put while τp, τe, ε or the table
        rules reshape the region). The regions are drawn on the nodes that send the fewest
        messages (:func:`_assign`: an unchanged region on the nodes that show it sends nothing, a
        reshaped one on the nodes of its id its fill (geometry and colour in one message) and its
        outline, a relabelled one its label's text); nodes no region needs are hidden (their
        region kept for when it comes back), never removed, and nodes are added only when more
        regions are shown than ever."""
        labels = labels or {}
        if not self._scene.in_place:
            self._draw_rebuild(r, labels)
            return
        if not self._scene.one_message:
            self._draw_per_property(r, labels)
            return
        z = Z["regions"]
        tables = {t.id: t.polygon for t in r.tables}
        want = []
        for reg in r.regions:
            rid = str(reg.id)
            table = tables.get(reg.source_table)
            c = table.representative_point() if table is not None else None
            if c is None or not reg.polygon.covers(c):
                c = reg.polygon.representative_point()
            want.append(
                _Wanted(
                    rid,
                    reg.polygon,
                    geometry_digest([reg.polygon]),
                    C_KINDS.get(labels.get(rid, "workstation"), C_REGION),
                    f"{rid}: {labels.get(rid, '?')}" if labels else None,
                    (float(c.x), float(c.y), LABEL_Z),
                )
            )
        slots = self.slots
        chosen = _assign(want, slots)
        update = self._scene.update
        handlers = self.click_handlers
        for w, k in zip(want, chosen):
            if k >= len(slots) or slots[k].digest != w.digest:
                v, f = polygon_triangles([w.polygon], z)
                segs = polygon_segments([w.polygon], z + 0.005)
                if k >= len(slots):
                    k = len(slots)
                    slots.append(RegionNodes.add(self.scene, k, v, f, segs, w.colour))
                else:
                    update(slots[k].fill, vertices=v, faces=f, color=w.colour)
                    update(slots[k].outline, points=segs)
            nodes = slots[k]
            if nodes.colour != w.colour:
                update(nodes.fill, color=w.colour)
            nodes.digest, nodes.rid, nodes.colour = w.digest, w.rid, w.colour
            for handler in handlers[nodes.handlers :]:
                nodes.fill.on_click(handler)
            nodes.handlers = len(handlers)
            nodes.frame.visible = nodes.shown = True
            if w.text is not None:
                if nodes.label is None:
                    nodes.label = self.scene.add_label(f"{nodes.frame.name}/label", w.text, position=w.anchor)
                else:
                    update(nodes.label, text=w.text)
                    nodes.label.position = w.anchor
                    nodes.label.visible = True
                nodes.text, nodes.anchor, nodes.label_shown = w.text, w.anchor, True
            elif nodes.label is not None:
                nodes.label.visible = nodes.label_shown = False
        for k in set(range(len(slots))) - set(chosen):  # the nodes no region needs wait, hidden
            slots[k].frame.visible = slots[k].shown = False
        self._draw_unused(r)

    def _draw_unused(self, r: ReasoningResult) -> None:
        z = Z["regions"]
        unused = [reg.polygon for reg in r.unused_regions]
        segs_u = [polygon_segments(unused, z + 0.005), hatch_segments(unused, z + 0.005)] if unused else []
        self._scene.lines(
            "regions", "unused", np.concatenate(segs_u) if segs_u else np.zeros((0, 2, 3)), C_UNUSED, 0.02
        )

    def _draw_per_property(self, r: ReasoningResult, labels: dict[str, str]) -> None:
        """The earlier in-place path (a baseline of ``bench/bench_app.py``): the nodes chosen by
        digest, then by id, then spare ones; one message per changed property; the label on the
        region's representative point."""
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
            nodes.fill.color = nodes.colour = C_KINDS.get(kind, C_REGION)
            for handler in handlers[nodes.handlers :]:
                nodes.fill.on_click(handler)
            nodes.handlers = len(handlers)
            nodes.frame.visible = nodes.shown = True
            if labels:
                c = reg.polygon.representative_point()
                nodes.text, nodes.anchor = f"{rid}: {labels.get(rid, '?')}", (float(c.x), float(c.y), LABEL_Z)
                nodes.set_label(self.scene, nodes.text, nodes.anchor)
                nodes.label_shown = True
            elif nodes.label is not None:
                nodes.label.visible = nodes.label_shown = False
        for k in spare:  # nodes no region needs now wait, hidden, for the next move
            slots[k].frame.visible = slots[k].shown = False
            slots[k].rid = ""
        self._draw_unused(r)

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
            self.scene.add_label(f"{labels_root}/r{reg.id}", text, position=(float(c.x), float(c.y), LABEL_Z))

    def clear(self) -> None:
        """Remove every node of the layer (the next draw starts afresh)."""
        for nodes in self.slots:
            nodes.frame.remove()
        self.slots.clear()
        for name in [f"fill-{kind}" for kind in C_KINDS] + ["outline", "labels", "unused"]:
            self.scene.remove_by_name(self._scene.node("regions", name))
