"""The analysis in the app's scene: final, initial and unused regions, tables, chair clusters and
detections, people, rejected detections, office objects, the density heatmap and its peaks, and
the viewpoints (computed in a worker thread). A layer is redrawn only when it is visible and its
input changed, all in one ``server.atomic()`` update; a redraw updates its nodes in place and
sends only what changed (a final region that stays as it was sends nothing)."""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import viser

from hcviz.analysis.density import DensityMap, PeakClasses
from hcviz.analysis.viewpoints import ViewpointResult
from hcviz.app.recompute import AppAnalysis
from hcviz.app.scene import (
    C_CHAIR,
    C_COVER,
    C_DRAFT,
    C_OBJECTS,
    C_PEAK,
    C_PEOPLE,
    C_REJECTED,
    C_TABLE,
    C_TOP,
    C_VIEWPOINT,
    MAX_REJECTED_LABELS,
    Scene,
    Z,
)
from hcviz.app.scene_floor import FloorLayer
from hcviz.app.scene_geometry import (
    density_rgba,
    geometry_digest,
    polygon_segments,
    same_key,
    viewpoint_segments,
)
from hcviz.app.scene_regions import FinalRegions
from hcviz.app.state import AppState
from hcviz.observations import ObservationBatch
from hcviz.reasoning.algorithm1 import ReasoningResult

log = logging.getLogger("hcviz.app")

ANALYSIS_LAYERS = (
    "regions",
    "initial",
    "tabletops",
    "clusters",
    "chairs",
    "people",
    "rejected",
    "objects",
    "heatmap",
    "peaks",
    "viewpoints",
)
"""The layers drawn from an :class:`~hcviz.app.recompute.AppAnalysis`."""


class AnalysisLayers:
    """The layers of :data:`ANALYSIS_LAYERS`; ``waypoints`` gives the robot's waypoints (xy),
    framed with the analysis when nothing framed the floor yet."""

    def __init__(
        self,
        scene: Scene,
        state: AppState,
        floor: FloorLayer,
        stop: threading.Event,
        waypoints: Callable[[], list[np.ndarray]],
    ) -> None:
        self._scene = scene
        self.scene = scene.scene
        self.server = scene.server
        self.state = state
        self._floor = floor
        self._stop = stop
        self._waypoints = waypoints
        self._lock = scene.lock
        self.redraws: list[tuple[int, float]] = []
        """(analysis version, seconds to push it to the scene), for the bench."""
        self.last: AppAnalysis | None = None
        """The analysis drawn last (a layer switched on draws from it)."""
        self._drawn: dict[str, tuple[Any, ...]] = {}
        self.regions = FinalRegions(scene)
        """The final regions' nodes (the ``regions`` layer)."""
        self._vp_pending: AppAnalysis | None = None
        self._vp_thread: threading.Thread | None = None
        self.viewpoints: ViewpointResult | None = None
        """The last ``ViewpointResult`` the viewpoints layer drew (None before)."""

    def show_layer(self, name: str) -> None:
        """Draw a layer that was just switched on from the last analysis (when it changed)."""
        if name in ANALYSIS_LAYERS and self.last is not None:
            with self._lock, self.server.atomic():
                self._draw_if_needed(name, self.last)

    def draw(self, a: AppAnalysis) -> None:
        """Every layer that depends on the reasoning/density result, in one atomic update.

        A layer is redrawn only when it is visible and its input changed (hidden layers are drawn
        when they are switched on), so a slider change sends only what it changed.
        """
        started = time.perf_counter()
        with self._lock:
            self.last = a
            with self.server.atomic():
                for layer in ANALYSIS_LAYERS:
                    self._draw_if_needed(layer, a)
        self.server.flush()
        with self._lock:
            self.redraws.append((a.version, time.perf_counter() - started))
            del self.redraws[:-200]
        if self._floor.bounds is None:
            self._bounds_from_analysis(a)

    def _draw_if_needed(self, layer: str, a: AppAnalysis) -> None:
        if not self.state.layers.get(layer, False):
            return
        key = self._layer_key(layer, a)
        if same_key(self._drawn.get(layer), key):
            return
        r = a.reasoning
        if layer == "regions":
            self.draw_regions(r, {k: v.label for k, v in a.labels.items()})
        elif layer == "initial":
            self.draw_initial(r)
        elif layer == "tabletops":
            self.draw_tabletops(r)
        elif layer == "clusters":
            self.draw_clusters(r)
        elif layer == "chairs":
            self.draw_chairs(r)
        elif layer == "people":
            self.draw_people(a.batch)
        elif layer == "rejected":
            self.draw_rejected(a.batch, a.reject_codes)
        elif layer == "objects":
            self.draw_objects(a.batch)
        elif layer == "heatmap":
            self.draw_heatmap(a.analysis.density)
        elif layer == "peaks":
            self.draw_peaks(a.analysis.peaks, a.analysis.peak_classes)
        elif layer == "viewpoints":
            self._request_viewpoints(a)
        self._drawn[layer] = key

    @staticmethod
    def _layer_key(layer: str, a: AppAnalysis) -> tuple[Any, ...]:
        r = a.reasoning
        if layer == "regions":
            unused = [g.polygon for g in r.unused_regions]
            return (
                geometry_digest([g.polygon for g in r.regions]),
                geometry_digest(unused),
                len(unused),
                tuple(sorted((k, v.label) for k, v in a.labels.items())),
            )
        if layer == "initial":
            return (
                geometry_digest(list(r.table_regions_initial) + list(r.chair_regions_initial)),
                len(r.table_regions_initial),
            )
        if layer == "tabletops":
            return (r.tables,)
        if layer in ("clusters", "chairs"):
            return (r.clusters, r.chairs)
        if layer in ("people", "rejected", "objects"):
            return (a.batch,)
        if layer == "heatmap":
            return (a.analysis.density,)
        if layer == "peaks":
            labels = tuple(getattr(a.analysis.peak_classes, "labels", ()) or ())
            return (np.asarray(a.analysis.peaks).tobytes(), labels)
        if layer == "viewpoints":
            return (
                geometry_digest([g.polygon for g in r.regions] + [t.polygon for t in r.tables]),
                a.params.viewpoints,
            )
        return (a,)

    def _bounds_from_analysis(self, a: AppAnalysis) -> None:
        xy = [a.batch.xyz[:, :2]] if len(a.batch) else []
        self._floor.bounds_from_points(xy + [np.asarray(p) for p in self._waypoints()])

    @property
    def region_click_handlers(self) -> list[Callable[[Any], None]]:
        """Called with the click event of the final regions' fill (``hcviz.app.occupancy``)."""
        return self.regions.click_handlers

    def draw_regions(self, r: ReasoningResult, labels: dict[str, str] | None = None) -> None:
        """Final regions, coloured by their label (:class:`~hcviz.app.scene_regions.FinalRegions`)."""
        self.regions.draw(r, labels)

    def set_in_place(self, in_place: bool) -> None:
        """Draw with the new path (updates in place, per region id) or the old one (every node
        replaced; ``bench/bench_app.py``'s baseline). The regions layer is cleared and every layer
        is drawn afresh at the next analysis."""
        with self._lock, self.server.atomic():
            self._scene.in_place = in_place
            self.regions.clear()
            self._drawn.clear()
        self.server.flush()

    def draw_initial(self, r: ReasoningResult) -> None:
        """Initial regions: tables green, chairs red (outlines)."""
        self._scene.lines(
            "initial", "tables", polygon_segments(r.table_regions_initial, Z["initial"]), C_TABLE, 0.03
        )
        self._scene.lines(
            "initial", "chairs", polygon_segments(r.chair_regions_initial, Z["initial"]), C_CHAIR, 0.03
        )

    def draw_tabletops(self, r: ReasoningResult) -> None:
        """Tracked tables at their height."""
        polys = [t.polygon for t in r.tables]
        heights = [float(t.height) for t in r.tables]
        self._scene.mesh("tabletops", "fill", polys, heights, C_TOP, 0.55)
        self._scene.lines(
            "tabletops", "outline", polygon_segments(polys, [h + 0.005 for h in heights]), C_TABLE, 0.02
        )

    def draw_clusters(self, r: ReasoningResult) -> None:
        """Chair clusters: footprints (red outlines) and centroids."""
        self._scene.lines(
            "clusters",
            "outline",
            polygon_segments([c.footprint for c in r.clusters], Z["clusters"]),
            C_CHAIR,
            0.025,
        )
        cen = np.array([[c.centroid[0], c.centroid[1], 0.45] for c in r.clusters]).reshape(-1, 3)
        self._scene.points("clusters", "centroids", cen, C_CHAIR, 0.18, "diamond")

    def draw_chairs(self, r: ReasoningResult) -> None:
        """Chair detections (after per-sweep de-duplication)."""
        chairs = r.chairs
        self._scene.points(
            "chairs", "points", chairs.xyz if len(chairs) else np.zeros((0, 3)), (200, 80, 80), 0.08
        )

    def draw_people(self, batch: ObservationBatch) -> None:
        """Person detections of the window."""
        mask = batch.kind == "person" if len(batch) else np.zeros(0, bool)
        self._scene.points(
            "people", "points", batch.xyz[mask] if len(batch) else np.zeros((0, 3)), C_PEOPLE, 0.1
        )

    def draw_rejected(self, batch: ObservationBatch, codes: np.ndarray) -> None:
        """Detections the 3D verification rejected (grey people, purple chairs), with their reason."""
        from hcviz.perception.relabel import REASONS

        kinds = batch.kind.astype(str) if len(batch) else np.zeros(0, str)
        for kind, colour in C_REJECTED.items():
            mask = kinds == kind
            self._scene.points(
                "rejected", kind, batch.xyz[mask] if mask.any() else np.zeros((0, 3)), colour, 0.1, "square"
            )
        rows: np.ndarray | list[int] = (
            np.flatnonzero(np.char.endswith(kinds, "_rejected"))[:MAX_REJECTED_LABELS] if len(kinds) else []
        )
        items: dict[str, tuple[str, tuple[float, float, float]]] = {}
        for i in rows:
            code = int(codes[i]) if i < len(codes) else 0
            text = f"{kinds[i].removesuffix('_rejected')}: {REASONS[code] if 0 < code < len(REASONS) else 'rejected'}"
            x, y, z = (float(v) for v in batch.xyz[i])
            items[f"r{int(batch.id[i])}"] = (text, (x, y, z + 0.3))
        self._scene.labels("rejected", "labels", items)

    def draw_objects(self, batch: ObservationBatch) -> None:
        """The office objects a COCO model saw (monitors, laptops, cups, …), one labelled point each."""
        from hcviz.analysis.objects import office_objects

        objects = office_objects(batch)
        xyz = np.array([[o.x, o.y, o.z] for o in objects], float).reshape(-1, 3)
        self._scene.points("objects", "points", xyz, C_OBJECTS, 0.09, "diamond")
        self._scene.labels(
            "objects",
            "labels",
            {
                f"o{i}": (f"{o.kind} ×{o.observations}", (o.x, o.y, o.z + 0.2))
                for i, o in enumerate(objects[:MAX_REJECTED_LABELS])
            },
        )

    def draw_heatmap(self, dmap: DensityMap) -> None:
        """People density on the floor, grey where unobserved."""
        path = self._scene.node("heatmap", "image")
        values = np.asarray(dmap.values)
        if values.size == 0:
            self.scene.remove_by_name(path)
            return
        grid = dmap.grid
        rows, cols = values.shape
        res = float(grid.resolution)
        w, h = cols * res, rows * res
        cx, cy = grid.origin[0] + w / 2, grid.origin[1] + h / 2
        img = density_rgba(values, dmap.observed)  # row 0 at the grid's y0 (-y edge)
        old = self.scene.get_handle_by_name(path)
        if isinstance(old, viser.ImageHandle):  # updated in place: only what changed is sent
            old.image = np.ascontiguousarray(img)
            old.render_width = w
            old.render_height = h
            old.position = (cx, cy, Z["heatmap"])
            return
        self.scene.add_image(
            path,
            np.ascontiguousarray(img),
            w,
            h,
            format="png",
            position=(cx, cy, Z["heatmap"]),
            cast_shadow=False,
            receive_shadow=False,
        )

    def draw_peaks(self, peaks: np.ndarray, classes: PeakClasses | None) -> None:
        """Density peaks coloured by class: within (cyan), near (yellow), outside (red)."""
        peaks = np.asarray(peaks, float).reshape(-1, 2)
        labels = list(classes.labels) if classes is not None else []
        cmap = {"within": C_PEAK, "near": C_DRAFT, "outside": C_CHAIR}
        cols = np.array(
            [cmap.get(str(lab), C_PEAK) for lab in labels]
            if len(labels) == len(peaks)
            else [C_PEAK] * len(peaks),
            np.uint8,
        ).reshape(-1, 3)
        xyz = np.column_stack([peaks, np.full(len(peaks), Z["peaks"])]) if len(peaks) else np.zeros((0, 3))
        self._scene.points("peaks", "points", xyz, cols, 0.45, "sparkle")

    # -- viewpoints ---------------------------------------------------------------------------------

    def _request_viewpoints(self, a: AppAnalysis) -> None:
        """Compute where to watch each region from in a worker thread (a second or two on a month's
        regions; never in a GUI callback), then draw it; a newer request replaces a waiting one."""
        with self._lock:
            self._vp_pending = a
            if self._vp_thread is None or not self._vp_thread.is_alive():
                self._vp_thread = threading.Thread(
                    target=self._viewpoint_loop, name="hcviz-viewpoints", daemon=True
                )
                self._vp_thread.start()

    def _viewpoint_loop(self) -> None:
        while not self._stop.is_set():
            with self._lock:
                a, self._vp_pending = self._vp_pending, None
            if a is None:
                return
            try:
                result = self.state.viewpoints(a)  # the same as regions.geojson's (cached)
            except Exception as exc:  # a bad map or parameters: say so, keep the app running
                log.warning("viewpoints: %s", exc)
                continue
            if result is None:
                log.warning("viewpoints: the recording has no occupancy map (/map), or they are off")
                return
            if self._stop.is_set():  # the app stopped while it computed
                return
            with self._lock, self.server.atomic():
                self.draw_viewpoints(result)
            self.server.flush()

    def draw_viewpoints(self, result: ViewpointResult) -> None:
        """Each region's best poses (green arrows with their field of view on the floor) and the
        greedy cover (magenta, thicker, numbered)."""
        hfov = float(result.params.hfov_deg)
        best = [v.as_list() for r in result.regions for v in r.best]
        cover = [[c.x, c.y, c.yaw] for c in result.cover]
        z = Z["viewpoints"]
        self._scene.lines("viewpoints", "best", viewpoint_segments(best, hfov, z), C_VIEWPOINT, 0.02)
        self._scene.lines(
            "viewpoints", "cover", viewpoint_segments(cover, hfov, z + 0.01, 0.9), C_COVER, 0.045
        )
        xyz = np.array([[c[0], c[1], z] for c in cover]).reshape(-1, 3)
        self._scene.points("viewpoints", "cover_points", xyz, C_COVER, 0.15)
        self._scene.labels(
            "viewpoints",
            "labels",
            {f"c{i}": (f"view {i}", (c.x, c.y, 0.35)) for i, c in enumerate(result.cover, 1)},
        )
        self.viewpoints = result  # last: what it names is in the scene

    # -- reference regions and drawing -----------------------------------------------------------
