"""The floor of the app's scene: the occupancy map drawn as an image, the office's extent and the
camera that frames it (the initial camera and a page's "Reset camera")."""

from __future__ import annotations

import logging
from typing import Any

import numpy as np
import viser

from hcviz.app.scene import Scene, Z
from hcviz.app.scene_geometry import map_rgb
from hcviz.app.sources import DataSource
from hcviz.app.view import DEFAULT_ASPECT, DEFAULT_FOV_Y, Bounds, floor_camera, union_bounds, visible_width
from hcviz.recording.types import OccupancyMap

log = logging.getLogger("hcviz.app")


class FloorLayer:
    """The ``map`` layer and the floor's :attr:`bounds` (from the map's known cells, else grown
    from what the sweeps and the analysis saw)."""

    def __init__(self, scene: Scene, source: DataSource) -> None:
        self._scene = scene
        self.server = scene.server
        self._source = source
        self.bounds: Bounds | None = None
        self._bounds_from_map = False

    def draw_map(self) -> None:
        """The occupancy grid as a floor image (when the recording has /map)."""
        occ: OccupancyMap | None
        try:
            occ = self._source.read_map()
        except Exception as exc:
            log.warning("map: %s", exc)
            occ = None
        if occ is None:
            return
        rows, cols = occ.data.shape
        res = float(occ.resolution)
        w, h = cols * res, rows * res
        cx, cy = occ.origin_xy[0] + w / 2, occ.origin_xy[1] + h / 2
        img = map_rgb(occ.data)  # viser shows image row 0 at the node's -y edge: no flip
        self.server.scene.add_image(
            self._scene.node("map", "grid"),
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

    def set_bounds(self, bounds: Bounds) -> None:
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

    def reset_camera(self, client: viser.ClientHandle) -> None:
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

    def bounds_from_points(self, xy: list[np.ndarray]) -> None:
        """Frame what was seen (xy points, each array (N, 2)) when nothing framed the floor yet."""
        if not xy:
            return
        pts = np.concatenate([np.asarray(p, float).reshape(-1, 2) for p in xy])
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        self.set_bounds((float(lo[0]) - 0.5, float(lo[1]) - 0.5, float(hi[0]) + 0.5, float(hi[1]) + 0.5))
