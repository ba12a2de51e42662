"""The viser scene: one function per layer, each under its own root node with a visibility toggle.

Every layer lives under ``/hcviz/<layer>``; toggling a layer sets the root's ``visible`` (children
follow). Redraws replace nodes by name inside ``server.atomic()`` so a browser never shows half a
redraw. Per-sweep clouds and frusta are uploaded once and then only shown or hidden (an LRU keeps
the last few sweeps in the browsers); reading a sweep from the recording runs in a loader thread,
never in a GUI callback.
"""

from __future__ import annotations

import logging
import math
import queue
import threading
import time
from collections import OrderedDict
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import shapely
from shapely.geometry import LineString, Polygon

from hcviz.app.controls import LAYERS
from hcviz.app.references import RefRegion
from hcviz.app.state import AppAnalysis, AppState
from hcviz.app.view import (
    DEFAULT_ASPECT,
    DEFAULT_FOV_Y,
    Bounds,
    ceiling_height,
    clip_cloud,
    floor_bounds,
    floor_camera,
    union_bounds,
    visible_width,
)
from hcviz.geometry import matrix_to_quat_xyzw, xyzw_to_wxyz

log = logging.getLogger("hcviz.app")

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


# ----------------------------------------------------------------------------------------------
# Geometry helpers (pure numpy/shapely)


def polygon_triangles(polys: Sequence[Polygon], z: float | Sequence[float]) -> tuple[np.ndarray, np.ndarray]:
    """One triangle mesh (vertices (V, 3) float32, faces (F, 3) uint32) filling the polygons."""
    verts: list[np.ndarray] = []
    faces: list[np.ndarray] = []
    n = 0
    zs = [z] * len(polys) if np.isscalar(z) else list(z)  # type: ignore[arg-type]
    for poly, zi in zip(polys, zs):
        if poly is None or poly.is_empty or poly.area <= 0:
            continue
        if poly.geom_type != "Polygon":
            parts = [g for g in getattr(poly, "geoms", []) if g.geom_type == "Polygon"]
        else:
            parts = [poly]
        for part in parts:
            ring = np.asarray(part.exterior.coords)[:-1]
            if len(ring) < 3:
                continue
            if not part.interiors and abs(part.convex_hull.area - part.area) <= 1e-9 * max(1.0, part.area):
                k = len(ring)
                v = np.column_stack([ring, np.full(k, zi)])
                f = np.column_stack([np.zeros(k - 2, int), np.arange(1, k - 1), np.arange(2, k)])
            else:
                tris = shapely.get_parts(shapely.constrained_delaunay_triangles(part))
                if len(tris) == 0:
                    continue
                coords = np.stack([np.asarray(t.exterior.coords)[:3] for t in tris])
                v = np.column_stack([coords.reshape(-1, 2), np.full(coords.shape[0] * 3, zi)])
                f = np.arange(len(v)).reshape(-1, 3)
            verts.append(v)
            faces.append(f + n)
            n += len(v)
    if not verts:
        return np.zeros((0, 3), np.float32), np.zeros((0, 3), np.uint32)
    return np.concatenate(verts).astype(np.float32), np.concatenate(faces).astype(np.uint32)


def hatch_segments(polys: Sequence[Polygon], z: float, spacing: float = 0.25) -> np.ndarray:
    """Diagonal hatching (S, 2, 3) of polygons at height ``z``: 45° lines ``spacing`` apart,
    clipped to each polygon (the app draws the unused regions so)."""
    segs: list[np.ndarray] = []
    for poly in polys:
        x0, y0, x1, y1 = poly.bounds
        span = (x1 - x0) + (y1 - y0)
        for c in np.arange(x0 - (y1 - y0), x1, spacing):
            line = LineString([(c, y0), (c + span, y0 + span)]).intersection(poly)
            for part in getattr(line, "geoms", [line]):
                if isinstance(part, LineString) and not part.is_empty:
                    xy = np.asarray(part.coords)
                    segs += [np.column_stack([xy[i : i + 2], [z, z]]) for i in range(len(xy) - 1)]
    return np.array(segs, float).reshape(-1, 2, 3)


def polygon_segments(polys: Sequence[Any], z: float | Sequence[float], closed: bool = True) -> np.ndarray:
    """Line segments (S, 2, 3) along the outlines of polygons (shapely or (N, 2) arrays)."""
    segs: list[np.ndarray] = []
    zs = [z] * len(polys) if np.isscalar(z) else list(z)  # type: ignore[arg-type]
    for poly, zi in zip(polys, zs):
        if isinstance(poly, Polygon):
            rings = [np.asarray(poly.exterior.coords)[:-1]]
        elif hasattr(poly, "geoms"):
            rings = [np.asarray(g.exterior.coords)[:-1] for g in poly.geoms if g.geom_type == "Polygon"]
        else:
            rings = [np.asarray(poly, dtype=np.float64).reshape(-1, 2)]
        for ring in rings:
            if len(ring) < 2:
                continue
            a = ring
            b = np.roll(ring, -1, axis=0)
            if not closed:
                a, b = a[:-1], b[:-1]
            s = np.zeros((len(a), 2, 3))
            s[:, 0, :2], s[:, 1, :2] = a, b
            s[:, :, 2] = zi
            segs.append(s)
    return np.concatenate(segs).astype(np.float32) if segs else np.zeros((0, 2, 3), np.float32)


def density_rgba(values: np.ndarray, observed: np.ndarray | None) -> np.ndarray:
    """Heatmap colours (rows, cols, 4) uint8: a colour map over observed cells, grey where unobserved."""
    from matplotlib import colormaps

    v = np.nan_to_num(np.asarray(values, dtype=np.float64), nan=0.0, posinf=0.0, neginf=0.0)
    top = float(v.max()) if v.size else 0.0
    norm = np.clip(v / top, 0.0, 1.0) if top > 0 else np.zeros_like(v)
    rgba = (colormaps["inferno"](norm) * 255).astype(np.uint8)
    rgba[..., 3] = (70 + 170 * np.sqrt(norm)).astype(np.uint8)
    if observed is not None:
        grey = ~np.asarray(observed, bool)
        rgba[grey] = (128, 128, 128, 150)
    return rgba


def occupancy_rgb(data: np.ndarray) -> np.ndarray:
    """Occupancy grid colours: unknown light grey, free near-white, occupied dark."""
    d = np.asarray(data)
    img = np.full(d.shape + (3,), 205, np.uint8)
    img[d == 0] = (245, 245, 242)
    img[d >= 50] = (50, 50, 55)
    return img


def voxel_downsample_colored(
    points: np.ndarray, colors: np.ndarray, voxel: float
) -> tuple[np.ndarray, np.ndarray]:
    """One point per voxel (the first) with its colour, for the all-sweeps cloud (display only;
    perception's ``hcviz.perception.fusion.voxel_downsample`` averages points, without colours)."""
    if len(points) == 0:
        return points, colors
    keys = np.floor(points / voxel).astype(np.int64)
    _, first = np.unique(keys, axis=0, return_index=True)
    return points[first], colors[first]


def viewpoint_segments(
    poses: Sequence[Sequence[float]], hfov_deg: float, z: float, length: float = 0.6
) -> np.ndarray:
    """Line segments (5 per pose, (5N, 2, 3)) drawing each pose ``[x, y, yaw, …]`` on the floor at
    height ``z``: an arrow along the yaw (shaft and two barbs) and the two edges of the camera's
    horizontal field of view (a floor frustum; a panorama draws none, only the arrow)."""
    segs = np.zeros((len(poses), 5, 2, 3), np.float32)
    half = math.radians(min(float(hfov_deg), 359.0)) / 2 if hfov_deg < 360 else 0.0
    for i, pose in enumerate(poses):
        x, y, yaw = float(pose[0]), float(pose[1]), float(pose[2])
        tip = (x + length * math.cos(yaw), y + length * math.sin(yaw))
        ends = [
            ((x, y), tip),
            (tip, (tip[0] - 0.18 * math.cos(yaw - 0.5), tip[1] - 0.18 * math.sin(yaw - 0.5))),
            (tip, (tip[0] - 0.18 * math.cos(yaw + 0.5), tip[1] - 0.18 * math.sin(yaw + 0.5))),
        ]
        edge = 1.2 * length
        for a in (yaw - half, yaw + half) if half else (yaw, yaw):
            ends.append(((x, y), (x + edge * math.cos(a), y + edge * math.sin(a))))
        for j, (a0, a1) in enumerate(ends):
            segs[i, j, 0] = (a0[0], a0[1], z)
            segs[i, j, 1] = (a1[0], a1[1], z)
    return segs.reshape(-1, 2, 3)


def _digest(polys: Sequence[Any]) -> bytes:
    """A short fingerprint of a list of shapely geometries (what a layer drew)."""
    import hashlib

    h = hashlib.blake2b(digest_size=16)
    for wkb in shapely.to_wkb(np.asarray(list(polys), dtype=object)) if len(polys) else []:
        h.update(wkb)
    return h.digest() + len(polys).to_bytes(4, "little")


def _same_key(a: tuple[Any, ...] | None, b: tuple[Any, ...]) -> bool:
    if a is None or len(a) != len(b):
        return False
    return all(x is y or (isinstance(x, (bytes, str, int, float, tuple)) and x == y) for x, y in zip(a, b))


def _wxyz(rotation: np.ndarray) -> np.ndarray:
    return xyzw_to_wxyz(matrix_to_quat_xyzw(rotation))


# ----------------------------------------------------------------------------------------------


class Layers:
    """Draws the app state into a viser server's scene (shared by every client)."""

    def __init__(
        self,
        server: Any,
        state: AppState,
        *,
        cloud_points: int = 60000,
        keep_sweeps: int = 12,
        thumb_width: int = 96,
    ) -> None:
        self.server = server
        self.scene = server.scene
        self.state = state
        self.cloud_points = cloud_points
        self.keep_sweeps = keep_sweeps
        self.thumb_width = thumb_width
        self.roots: dict[str, Any] = {}
        self._lock = threading.RLock()
        self._sweep_nodes: OrderedDict[int, tuple[Any, Any]] = OrderedDict()
        self._sweep_clouds: dict[int, tuple[np.ndarray, np.ndarray, float, float | None]] = {}
        """Per uploaded sweep: its whole fused cloud (points, colours), the clip height it was
        uploaded with and its measured ceiling; a clip change re-uploads from here (no re-read,
        no perception)."""
        self._bounds_from_map = False
        self._all_clip: float | None = None
        """The clip height the all-sweeps cloud was last drawn with."""
        self._waypoints: dict[str, np.ndarray] = {}
        self._all_points: list[tuple[np.ndarray, np.ndarray]] = []
        self._loader_q: queue.Queue[int | None] = queue.Queue()
        self._stop = threading.Event()
        self.bounds: tuple[float, float, float, float] | None = None
        self.redraws: list[tuple[int, float]] = []
        """(analysis version, seconds to push it to the scene), for the bench."""
        self.gizmo: Any = None
        self._last: AppAnalysis | None = None
        self._drawn: dict[str, tuple[Any, ...]] = {}
        self._analysis_layers = (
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
        self._gizmo_target: tuple[str, int] | None = None
        self._occupancy: Any = None
        self._vp_pending: AppAnalysis | None = None
        self._vp_thread: threading.Thread | None = None
        self.viewpoints: Any = None
        """The last ``ViewpointResult`` the viewpoints layer drew (None before)."""
        self.region_click_handlers: list[Callable[[Any], None]] = []
        """Called with the click event of the final regions' fill (``hcviz.app.occupancy``)."""

        self.scene.set_up_direction("+z")
        for name, _label, _default in LAYERS:
            if name in state.layers:  # e.g. no truth layer without a truth file
                self.roots[name] = self.scene.add_frame(
                    f"{ROOT}/{name}", show_axes=False, visible=state.layers[name]
                )
        self.draw_map()
        self.draw_truth()
        state.on("clip", lambda _h: self.apply_clip())
        state.on("layers", self._on_layer)
        state.on("reference", lambda regions: self.draw_reference(regions))
        state.on("selection", lambda _rid: self.draw_reference())
        state.on("draft", self.draw_draft)
        state.on("sweep", lambda sid: self.show_sweep(sid))
        state.on("index", self._on_index)
        self.draw_reference()
        self._loader = threading.Thread(target=self._load_loop, name="hcviz-sweep-loader", daemon=True)
        self._loader.start()
        self._wp_thread = threading.Thread(target=self._load_waypoints, name="hcviz-waypoints", daemon=True)
        self._wp_thread.start()
        if state.current_sweep is not None:
            self.show_sweep(state.current_sweep)

    def stop(self) -> None:
        self._stop.set()
        self._loader_q.put(None)

    def _on_index(self, _index: Any) -> None:
        """A live source's index grew: the map, when the recording had none to draw before."""
        if self.bounds is None:
            self.draw_map()

    # -- visibility -----------------------------------------------------------------------------

    def _on_layer(self, name: str, visible: bool) -> None:
        if visible and name in self._analysis_layers and self._last is not None:
            with self._lock, self.server.atomic():
                self._draw_if_needed(name, self._last)
        self.roots[name].visible = visible

    def _node(self, layer: str, name: str) -> str:
        return f"{ROOT}/{layer}/{name}"

    def _lines(
        self, layer: str, name: str, segs: np.ndarray, color: tuple[int, int, int], thickness: float = 0.03
    ) -> None:
        path = self._node(layer, name)
        if len(segs) == 0:
            self.scene.remove_by_name(path)
            return
        self.scene.add_line_segments(path, segs, color, thickness=thickness)

    def _mesh(
        self,
        layer: str,
        name: str,
        polys: Sequence[Polygon],
        z: float | Sequence[float],
        color: tuple[int, int, int],
        opacity: float,
    ) -> Any:
        path = self._node(layer, name)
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

    def _points(
        self, layer: str, name: str, xyz: np.ndarray, color: Any, size: float, shape: str = "circle"
    ) -> None:
        path = self._node(layer, name)
        if len(xyz) == 0:
            self.scene.remove_by_name(path)
            return
        self.scene.add_point_cloud(
            path, np.asarray(xyz, np.float32), color, point_size=size, point_shape=shape, precision="float32"
        )

    # -- static layers --------------------------------------------------------------------------

    def draw_map(self) -> None:
        """The occupancy grid as a floor image (when the recording has /map)."""
        try:
            occ = self.state.source.read_map()
        except Exception as exc:
            log.warning("map: %s", exc)
            occ = None
        if occ is None:
            return
        self._occupancy = occ
        rows, cols = occ.data.shape
        res = float(occ.resolution)
        w, h = cols * res, rows * res
        cx, cy = occ.origin_xy[0] + w / 2, occ.origin_xy[1] + h / 2
        img = occupancy_rgb(occ.data)  # viser shows image row 0 at the node's -y edge: no flip
        self.scene.add_image(
            self._node("map", "grid"),
            img,
            w,
            h,
            format="png",
            position=(cx, cy, Z["map"]),
            cast_shadow=False,
            receive_shadow=False,
        )
        known = np.argwhere(occ.data != -1)
        if len(known):
            (r0, c0), (r1, c1) = known.min(axis=0), known.max(axis=0)
            ox, oy = occ.origin_xy
            self._bounds_from_map = True
            self.set_bounds((ox + c0 * res, oy + r0 * res, ox + (c1 + 1) * res, oy + (r1 + 1) * res))

    def set_bounds(self, bounds: tuple[float, float, float, float]) -> None:
        """The office's floor extent: sets the initial camera (looking down at it); the first
        extent known also frames every page already open."""
        first = self.bounds is None
        self.bounds = bounds
        pos, look = self.camera_pose()
        cam = self.server.initial_camera
        cam.position = pos
        cam.look_at = look
        cam.up = (0.0, 0.0, 1.0)
        if first:
            for client in self.server.get_clients().values():
                self.reset_camera(client)

    def grow_bounds(self, bounds: Bounds | None) -> None:
        """Add an observed extent (a cloud's floor, the waypoints) where the map gives none."""
        if bounds is None or self._bounds_from_map:
            return
        self.set_bounds(union_bounds(self.bounds, bounds))

    def camera_pose(
        self, fov_y: float | None = None, aspect: float | None = None, width_share: float | None = None
    ) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
        """Looking down from the south at the whole floor (:func:`hcviz.app.view.floor_camera`),
        which sits left of the GUI panel; a page's own field of view and aspect when given."""
        return floor_camera(
            self.bounds or (-5.0, -5.0, 5.0, 5.0),
            fov_y or DEFAULT_FOV_Y,
            aspect or DEFAULT_ASPECT,
            width_share or visible_width(None),
        )

    def reset_camera(self, client: Any) -> None:
        """Frame the floor in one page's camera (its own field of view and size). A page that has
        not reported its camera yet is framed with the defaults now and framed again, once, with
        its own field of view and size when its first camera report arrives."""
        cam = client.camera
        try:
            fov, aspect, width = float(cam.fov), float(cam.aspect), int(cam.image_width)
        except (AssertionError, ZeroDivisionError, TypeError, ValueError):  # no camera state yet
            fov, aspect, width = 0.0, 0.0, 0
            pending = {"framed": False}

            def first_report(_cam: Any) -> None:
                if not pending["framed"]:
                    pending["framed"] = True
                    self.reset_camera(client)

            try:
                cam.on_update(first_report)
            except Exception:  # noqa: BLE001 - a camera without updates: the defaults stay
                pass
        pos, look = self.camera_pose(fov or None, aspect or None, visible_width(width))
        with client.atomic():
            cam.up_direction = (0.0, 0.0, 1.0)
            cam.position = pos
            cam.look_at = look

    # -- analysis layers ------------------------------------------------------------------------

    def draw_analysis(self, a: AppAnalysis) -> None:
        """Every layer that depends on the reasoning/density result, in one atomic update.

        A layer is redrawn only when it is visible and its input changed (hidden layers are drawn
        when they are switched on), so a slider change sends only what it changed.
        """
        started = time.perf_counter()
        with self._lock:
            self._last = a
            with self.server.atomic():
                for layer in self._analysis_layers:
                    self._draw_if_needed(layer, a)
        self.server.flush()
        with self._lock:
            self.redraws.append((a.version, time.perf_counter() - started))
            del self.redraws[:-200]
        if self.bounds is None:
            self._bounds_from_analysis(a)

    def _draw_if_needed(self, layer: str, a: AppAnalysis) -> None:
        if not self.state.layers.get(layer, False):
            return
        key = self._layer_key(layer, a)
        if _same_key(self._drawn.get(layer), key):
            return
        r = a.reasoning
        if layer == "regions":
            self.draw_regions(r)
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
            unused = [g.polygon for g in getattr(r, "unused_regions", ())]
            return (_digest([g.polygon for g in r.regions]), _digest(unused), len(unused))
        if layer == "initial":
            return (
                _digest(list(r.table_regions_initial) + list(r.chair_regions_initial)),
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
                _digest([g.polygon for g in r.regions] + [t.polygon for t in r.tables]),
                a.params.viewpoints,
            )
        return (a,)

    def _bounds_from_analysis(self, a: AppAnalysis) -> None:
        xy = [a.batch.xyz[:, :2]] if len(a.batch) else []
        xy += [np.asarray(p) for p in self._waypoints.values()]
        if not xy:
            return
        pts = np.concatenate([np.asarray(p, float).reshape(-1, 2) for p in xy])
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        self.set_bounds((float(lo[0]) - 0.5, float(lo[1]) - 0.5, float(hi[0]) + 0.5, float(hi[1]) + 0.5))

    def draw_regions(self, r: Any) -> None:
        """Final regions: cyan, translucent, with outlines."""
        polys = [reg.polygon for reg in r.regions]
        fill = self._mesh("regions", "fill", polys, Z["regions"], C_REGION, 0.35)
        for handler in self.region_click_handlers if fill is not None else ():
            fill.on_click(handler)
        self._lines("regions", "outline", polygon_segments(polys, Z["regions"] + 0.005), C_REGION, 0.05)
        unused = [reg.polygon for reg in getattr(r, "unused_regions", ())]
        z = Z["regions"] + 0.005
        segs = [polygon_segments(unused, z), hatch_segments(unused, z)] if unused else []
        self._lines(
            "regions", "unused", np.concatenate(segs) if segs else np.zeros((0, 2, 3)), C_UNUSED, 0.02
        )

    def draw_initial(self, r: Any) -> None:
        """Initial regions: tables green, chairs red (outlines)."""
        self._lines(
            "initial", "tables", polygon_segments(r.table_regions_initial, Z["initial"]), C_TABLE, 0.03
        )
        self._lines(
            "initial", "chairs", polygon_segments(r.chair_regions_initial, Z["initial"]), C_CHAIR, 0.03
        )

    def draw_tabletops(self, r: Any) -> None:
        """Tracked tables at their height."""
        polys = [t.polygon for t in r.tables]
        heights = [float(t.height) for t in r.tables]
        self._mesh("tabletops", "fill", polys, heights, C_TOP, 0.55)
        self._lines(
            "tabletops", "outline", polygon_segments(polys, [h + 0.005 for h in heights]), C_TABLE, 0.02
        )

    def draw_clusters(self, r: Any) -> None:
        """Chair clusters: footprints (red outlines) and centroids."""
        self._lines(
            "clusters",
            "outline",
            polygon_segments([c.footprint for c in r.clusters], Z["clusters"]),
            C_CHAIR,
            0.025,
        )
        cen = np.array([[c.centroid[0], c.centroid[1], 0.45] for c in r.clusters]).reshape(-1, 3)
        self._points("clusters", "centroids", cen, C_CHAIR, 0.18, "diamond")

    def draw_chairs(self, r: Any) -> None:
        """Chair detections (after per-sweep de-duplication)."""
        chairs = r.chairs
        self._points("chairs", "points", chairs.xyz if len(chairs) else np.zeros((0, 3)), (200, 80, 80), 0.08)

    def draw_people(self, batch: Any) -> None:
        """Person detections of the window."""
        mask = batch.kind == "person" if len(batch) else np.zeros(0, bool)
        self._points("people", "points", batch.xyz[mask] if len(batch) else np.zeros((0, 3)), C_PEOPLE, 0.1)

    def draw_rejected(self, batch: Any, codes: np.ndarray) -> None:
        """Detections the 3D verification rejected (grey people, purple chairs), with their reason."""
        from hcviz.perception.verify import REASONS

        kinds = batch.kind.astype(str) if len(batch) else np.zeros(0, str)
        for kind, colour in C_REJECTED.items():
            mask = kinds == kind
            self._points(
                "rejected", kind, batch.xyz[mask] if mask.any() else np.zeros((0, 3)), colour, 0.1, "square"
            )
        labels_root = self._node("rejected", "labels")
        self.scene.remove_by_name(labels_root)
        rows: np.ndarray | list[int] = (
            np.flatnonzero(np.char.endswith(kinds, "_rejected"))[:MAX_REJECTED_LABELS] if len(kinds) else []
        )
        for i in rows:
            code = int(codes[i]) if i < len(codes) else 0
            text = f"{kinds[i].removesuffix('_rejected')}: {REASONS[code] if 0 < code < len(REASONS) else 'rejected'}"
            x, y, z = (float(v) for v in batch.xyz[i])
            self.scene.add_label(f"{labels_root}/r{int(batch.id[i])}", text, position=(x, y, z + 0.3))

    def draw_objects(self, batch: Any) -> None:
        """The office objects a COCO model saw (monitors, laptops, cups, …), one labelled point each."""
        from hcviz.analysis.objects import office_objects

        objects = office_objects(batch)
        xyz = np.array([[o.x, o.y, o.z] for o in objects], float).reshape(-1, 3)
        self._points("objects", "points", xyz, C_OBJECTS, 0.09, "diamond")
        labels_root = self._node("objects", "labels")
        self.scene.remove_by_name(labels_root)
        for i, o in enumerate(objects[:MAX_REJECTED_LABELS]):
            self.scene.add_label(
                f"{labels_root}/o{i}", f"{o.kind} ×{o.observations}", position=(o.x, o.y, o.z + 0.2)
            )

    def draw_heatmap(self, dmap: Any) -> None:
        """People density on the floor, grey where unobserved."""
        path = self._node("heatmap", "image")
        values = np.asarray(dmap.values)
        if values.size == 0:
            self.scene.remove_by_name(path)
            return
        grid = dmap.grid
        rows, cols = values.shape
        res = float(grid.resolution)
        w, h = cols * res, rows * res
        cx, cy = grid.origin[0] + w / 2, grid.origin[1] + h / 2
        img = density_rgba(values, getattr(dmap, "observed", None))  # row 0 at the grid's y0 (-y edge)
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

    def draw_peaks(self, peaks: np.ndarray, classes: Any) -> None:
        """Density peaks coloured by class: within (cyan), near (yellow), outside (red)."""
        peaks = np.asarray(peaks, float).reshape(-1, 2)
        labels = list(getattr(classes, "labels", []) or [])
        cmap = {"within": C_PEAK, "near": C_DRAFT, "outside": C_CHAIR}
        cols = np.array(
            [cmap.get(str(lab), C_PEAK) for lab in labels]
            if len(labels) == len(peaks)
            else [C_PEAK] * len(peaks),
            np.uint8,
        ).reshape(-1, 3)
        xyz = np.column_stack([peaks, np.full(len(peaks), Z["peaks"])]) if len(peaks) else np.zeros((0, 3))
        self._points("peaks", "points", xyz, cols, 0.45, "sparkle")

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

    def draw_viewpoints(self, result: Any) -> None:
        """Each region's best poses (green arrows with their field of view on the floor) and the
        greedy cover (magenta, thicker, numbered)."""
        hfov = float(result.params.hfov_deg)
        best = [v.as_list() for r in result.regions for v in r.best]
        cover = [[c.x, c.y, c.yaw] for c in result.cover]
        z = Z["viewpoints"]
        self._lines("viewpoints", "best", viewpoint_segments(best, hfov, z), C_VIEWPOINT, 0.02)
        self._lines("viewpoints", "cover", viewpoint_segments(cover, hfov, z + 0.01, 0.9), C_COVER, 0.045)
        xyz = np.array([[c[0], c[1], z] for c in cover]).reshape(-1, 3)
        self._points("viewpoints", "cover_points", xyz, C_COVER, 0.15)
        labels_root = self._node("viewpoints", "labels")
        self.scene.remove_by_name(labels_root)
        for i, c in enumerate(result.cover, 1):
            self.scene.add_label(f"{labels_root}/c{i}", f"view {i}", position=(c.x, c.y, 0.35))
        self.viewpoints = result  # last: what it names is in the scene

    # -- reference regions and drawing -----------------------------------------------------------

    def draw_reference(self, regions: list[RefRegion] | None = None) -> None:
        """Reference regions (orange), the selected one highlighted with its vertices."""
        regions = self.state.book.snapshot() if regions is None else regions
        sel = self.state.selected
        polys = [r.polygon() for r in regions if len(r.coords) >= 3]
        with self.server.atomic():
            self._mesh("reference", "fill", polys, Z["reference"], C_REFERENCE, 0.25)
            self._lines(
                "reference", "outline", polygon_segments(polys, Z["reference"] + 0.005), C_REFERENCE, 0.05
            )
            chosen = [r for r in regions if r.id == sel]
            if chosen:
                ring = np.asarray(chosen[0].coords)
                self._lines(
                    "reference", "selected", polygon_segments([ring], Z["reference"] + 0.01), C_SELECTED, 0.07
                )
                self._points(
                    "reference",
                    "vertices",
                    np.column_stack([ring, np.full(len(ring), 0.08)]),
                    C_SELECTED,
                    0.15,
                )
            else:
                self._lines("reference", "selected", np.zeros((0, 2, 3)), C_SELECTED)
                self._points("reference", "vertices", np.zeros((0, 3)), C_SELECTED, 0.15)
            labels_root = self._node("reference", "labels")
            self.scene.remove_by_name(labels_root)
            for r in regions:
                if len(r.coords) >= 3:
                    c = r.polygon().representative_point()
                    self.scene.add_label(f"{labels_root}/{r.id}", r.label, position=(c.x, c.y, 0.3))

    def draw_truth(self) -> None:
        """The truth file's reference regions (purple outlines, over the cyan final regions they
        score): what the simulator's annotator drew; only for a recording with a truth file."""
        refs = self.state.truth_references
        if "truth" not in self.roots or not refs:
            return
        segs = polygon_segments([r.polygon for r in refs], Z["truth"])
        self._lines("truth", "outline", segs, C_TRUTH, 0.035)

    def draw_draft(self, pts: list[tuple[float, float]]) -> None:
        """The polygon being drawn: its points and open outline (yellow)."""
        ring = np.asarray(pts, float).reshape(-1, 2)
        with self.server.atomic():
            self._points(
                "reference",
                "draft_points",
                np.column_stack([ring, np.full(len(ring), Z["draft"])]),
                C_DRAFT,
                0.15,
            )
            self._lines(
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
        def _(event: Any) -> None:
            if self._gizmo_target is None or self.gizmo is None:
                return
            rid_, idx_ = self._gizmo_target
            px, py, _pz = event.target.position
            if event.phase == "end":  # saved on release
                self.state.move_vertex(rid_, idx_, float(px), float(py))
            else:  # live preview of the outline while dragging
                ring = np.asarray(self.state.book.get(rid_).coords, float)
                ring[idx_] = (px, py)
                self._lines(
                    "reference", "selected", polygon_segments([ring], Z["reference"] + 0.01), C_SELECTED, 0.07
                )

    # -- sweeps: clouds, frusta, waypoints -------------------------------------------------------

    def show_sweep(self, sweep_id: int) -> None:
        """Show the cloud and frusta of one sweep (uploaded once, then toggled; a cloud uploaded
        under another clip height is uploaded again from the points kept here)."""
        with self._lock:
            if sweep_id in self._sweep_nodes:
                self.state.note_ceiling(self._sweep_clouds[sweep_id][3])  # the default clip follows
                if self._sweep_clouds[sweep_id][2] != self.state.clip_height:
                    self._upload_cloud(sweep_id)
            for sid, (cloud, frusta) in self._sweep_nodes.items():
                on = sid == sweep_id
                cloud.visible = on
                frusta.visible = on
            if sweep_id in self._sweep_nodes:
                self._sweep_nodes.move_to_end(sweep_id)
                return
        self._loader_q.put(int(sweep_id))

    def _upload_cloud(self, sid: int) -> Any:
        """(Re-)upload one sweep's cloud, clipped at the state's height; returns its handle."""
        pts, cols, _, ceiling = self._sweep_clouds[sid]
        height = self.state.clip_height
        shown, shown_cols = clip_cloud(pts, cols, height)
        cloud = self.scene.add_point_cloud(
            self._node("cloud", f"s{sid}"),
            shown,
            shown_cols,
            point_size=0.025,
            precision="float16",
            point_shape="square",
            visible=sid == self.state.current_sweep,
        )
        self._sweep_clouds[sid] = (pts, cols, height, ceiling)
        if sid in self._sweep_nodes:
            self._sweep_nodes[sid] = (cloud, self._sweep_nodes[sid][1])
        return cloud

    def apply_clip(self) -> None:
        """The clip height changed: re-upload the current sweep's cloud and the all-sweeps cloud
        (the other kept sweeps follow when they are shown). Nothing is read or recomputed."""
        height = self.state.clip_height
        with self._lock, self.server.atomic():
            sid = self.state.current_sweep
            if sid is not None and sid in self._sweep_nodes and self._sweep_clouds[sid][2] != height:
                self._upload_cloud(sid)
            if self._all_clip != height:
                self.draw_all_cloud()
        self.server.flush()

    def _load_loop(self) -> None:
        while not self._stop.is_set():
            sid = self._loader_q.get()
            while True:  # only the newest request matters
                try:
                    nxt = self._loader_q.get_nowait()
                except queue.Empty:
                    break
                sid = nxt
            if sid is None or self._stop.is_set():
                return
            if sid != self.state.current_sweep or sid in self._sweep_nodes:
                continue
            try:
                self._upload_sweep(sid)
            except Exception as exc:
                log.warning("sweep %s: %s", sid, exc)

    def _stride(self, sweep: Any) -> int:
        if not sweep.frames:
            return 8
        f = sweep.frames[0]
        total = f.intrinsics.width * f.intrinsics.height * len(sweep.frames)
        return max(2, int(math.ceil(math.sqrt(total / self.cloud_points))))

    def _upload_sweep(self, sid: int) -> None:
        from hcviz.workflows.sweeps import fused_cloud

        sweep = self.state.source.read_sweep(sid)
        pts, cols = fused_cloud(sweep, self._stride(sweep))
        ceiling = ceiling_height(pts)
        if sid == self.state.current_sweep:
            self.state.note_ceiling(ceiling)  # the default clip follows it
        self.grow_bounds(floor_bounds(pts))
        with self._lock, self.server.atomic():
            self._sweep_clouds[sid] = (pts, cols, self.state.clip_height, ceiling)
            cloud = self._upload_cloud(sid)
            frusta = self.scene.add_frame(
                self._node("frusta", f"s{sid}"), show_axes=False, visible=sid == self.state.current_sweep
            )
            for i, fr in enumerate(sweep.frames):
                k = fr.intrinsics
                step = max(1, k.width // self.thumb_width)
                thumb = np.ascontiguousarray(fr.color[::step, ::step])
                fov = 2 * math.atan(k.height / (2 * k.fy))
                self.scene.add_camera_frustum(
                    f"{ROOT}/frusta/s{sid}/f{i}",
                    fov=fov,
                    aspect=k.width / k.height,
                    scale=0.12,
                    thickness=0.006,
                    image=thumb,
                    format="jpeg",
                    jpeg_quality=70,
                    wxyz=_wxyz(fr.T_map_camera[:3, :3]),
                    position=fr.T_map_camera[:3, 3],
                    color=(60, 60, 60),
                )
            self._sweep_nodes[sid] = (cloud, frusta)
            while len(self._sweep_nodes) > self.keep_sweeps:
                old, (c, fr_root) = self._sweep_nodes.popitem(last=False)
                self._sweep_clouds.pop(old, None)
                c.remove()
                fr_root.remove()
        self.show_sweep(self.state.current_sweep if self.state.current_sweep is not None else sid)
        self._note_waypoint(sweep, pts, cols)

    def _note_waypoint(self, sweep: Any, pts: np.ndarray, cols: np.ndarray) -> None:
        if not sweep.frames:
            return
        pos = np.mean([f.T_map_camera[:3, 3] for f in sweep.frames], axis=0)
        new = sweep.waypoint not in self._waypoints
        self._waypoints[sweep.waypoint] = pos[:2]
        if new:
            p, c = voxel_downsample_colored(pts, cols, 0.06)
            self._all_points.append((p, c))
            self.draw_all_cloud()
            self.draw_waypoints()

    def _load_waypoints(self) -> None:
        """Read one sweep per waypoint (background): waypoint positions and the all-sweeps cloud."""
        seen: set[str] = set()
        for info in self.state.index:
            if self._stop.is_set():
                return
            if info.waypoint in seen or info.waypoint in self._waypoints:
                seen.add(info.waypoint)
                continue
            seen.add(info.waypoint)
            try:
                from hcviz.workflows.sweeps import fused_cloud

                sweep = self.state.source.read_sweep(int(info.sweep_id))
                pts, cols = fused_cloud(sweep, max(self._stride(sweep), 6))
                self._note_waypoint(sweep, pts, cols)
            except Exception as exc:
                log.warning("waypoint %s: %s", info.waypoint, exc)
        if self._waypoints:
            pts = np.array(list(self._waypoints.values()))
            lo, hi = pts.min(axis=0) - 2.0, pts.max(axis=0) + 2.0
            self.grow_bounds((float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])))

    def draw_all_cloud(self) -> None:
        """The fused cloud of all waypoints' sweeps, voxel-downsampled (6 cm), clipped as the
        current sweep's."""
        if not self._all_points:
            return
        pts = np.concatenate([p for p, _ in self._all_points])
        cols = np.concatenate([c for _, c in self._all_points])
        self._all_clip = self.state.clip_height
        pts, cols = clip_cloud(*voxel_downsample_colored(pts, cols, 0.06), self._all_clip)
        self.scene.add_point_cloud(
            self._node("cloud_all", "points"),
            pts.astype(np.float32),
            cols,
            point_size=0.04,
            precision="float16",
        )

    def draw_waypoints(self) -> None:
        """The robot's waypoints (blue) and its patrol path in sweep order."""
        wps = dict(self._waypoints)
        if not wps:
            return
        order: list[str] = []
        for info in self.state.index:
            if info.waypoint in wps and (not order or order[-1] != info.waypoint):
                order.append(info.waypoint)
            if len(order) > 4 * len(wps):
                break
        with self.server.atomic():
            xyz = np.array([[*wps[w], Z["waypoints"]] for w in wps])
            self._points("waypoints", "points", xyz, C_WAYPOINT, 0.3)
            path = np.array([wps[w] for w in order])
            if len(path) >= 2:
                self._lines(
                    "waypoints",
                    "path",
                    polygon_segments([path], Z["waypoints"], closed=False),
                    (120, 120, 240),
                    0.015,
                )
            for w, p in wps.items():
                self.scene.add_label(
                    self._node("waypoints", f"label_{w}"),
                    w,
                    position=(p[0], p[1], 0.4),
                    font_screen_scale=0.8,
                )
