"""The sweeps in the app's scene: the current sweep's cloud and camera frusta (uploaded once, then
only shown or hidden: an LRU keeps the last few sweeps in the browsers), the waypoints with the
patrol path, and the all-sweeps cloud. Reading a sweep runs in a loader thread, never in a GUI
callback."""

from __future__ import annotations

import logging
import math
import queue
import threading
from collections import OrderedDict

import numpy as np
import viser

from hcviz.app.scene import C_WAYPOINT, ROOT, Scene, Z
from hcviz.app.scene_floor import FloorLayer
from hcviz.app.scene_geometry import polygon_segments, rotation_wxyz, voxel_downsample_colored
from hcviz.app.state import AppState
from hcviz.app.view import ceiling_height, clip_cloud, floor_bounds
from hcviz.recording.types import Sweep

log = logging.getLogger("hcviz.app")


class SweepLayers:
    """The ``cloud``, ``frusta``, ``cloud_all`` and ``waypoints`` layers."""

    def __init__(
        self,
        scene: Scene,
        state: AppState,
        floor: FloorLayer,
        stop: threading.Event,
        *,
        cloud_points: int = 60000,
        keep_sweeps: int = 12,
        thumb_width: int = 96,
    ) -> None:
        self._scene = scene
        self.scene = scene.scene
        self.server = scene.server
        self.state = state
        self._floor = floor
        self._stop = stop
        self._lock = scene.lock
        self.cloud_points = cloud_points
        self.keep_sweeps = keep_sweeps
        self.thumb_width = thumb_width
        self.nodes: OrderedDict[int, tuple[viser.PointCloudHandle, viser.FrameHandle]] = OrderedDict()
        """Per sweep in the browsers (oldest first): its cloud and its frusta's root."""
        self._clouds: dict[int, tuple[np.ndarray, np.ndarray, float, float | None]] = {}
        """Per uploaded sweep: its whole fused cloud (points, colours), the clip height it was
        uploaded with and its measured ceiling; a clip change re-uploads from here (no re-read,
        no perception)."""
        self._all_clip: float | None = None
        """The clip height the all-sweeps cloud was last drawn with."""
        self.waypoints: dict[str, np.ndarray] = {}
        """Waypoint → its xy (the mean camera position of a sweep there)."""
        self._all_points: list[tuple[np.ndarray, np.ndarray]] = []
        self._loader_q: queue.Queue[int | None] = queue.Queue()
        self._loader = threading.Thread(target=self._load_loop, name="hcviz-sweep-loader", daemon=True)
        self._loader.start()
        self.waypoint_thread = threading.Thread(
            target=self._load_waypoints, name="hcviz-waypoints", daemon=True
        )
        """Reads one sweep per waypoint once, in the background."""
        self.waypoint_thread.start()

    def stop(self) -> None:
        self._loader_q.put(None)

    def show_sweep(self, sweep_id: int) -> None:
        """Show the cloud and frusta of one sweep (uploaded once, then toggled; a cloud uploaded
        under another clip height is uploaded again from the points kept here)."""
        with self._lock:
            if sweep_id in self.nodes:
                self.state.note_ceiling(self._clouds[sweep_id][3])  # the default clip follows
                if self._clouds[sweep_id][2] != self.state.clip_height:
                    self._upload_cloud(sweep_id)
            for sid, (cloud, frusta) in self.nodes.items():
                on = sid == sweep_id
                cloud.visible = on
                frusta.visible = on
            if sweep_id in self.nodes:
                self.nodes.move_to_end(sweep_id)
                return
        self._loader_q.put(int(sweep_id))

    def _upload_cloud(self, sid: int) -> viser.PointCloudHandle:
        """(Re-)upload one sweep's cloud, clipped at the state's height; returns its handle."""
        pts, cols, _, ceiling = self._clouds[sid]
        height = self.state.clip_height
        shown, shown_cols = clip_cloud(pts, cols, height)
        cloud = self.scene.add_point_cloud(
            self._scene.node("cloud", f"s{sid}"),
            shown,
            shown_cols,
            point_size=0.025,
            precision="float16",
            point_shape="square",
            visible=sid == self.state.current_sweep,
        )
        self._clouds[sid] = (pts, cols, height, ceiling)
        if sid in self.nodes:
            self.nodes[sid] = (cloud, self.nodes[sid][1])
        return cloud

    def apply_clip(self) -> None:
        """The clip height changed: re-upload the current sweep's cloud and the all-sweeps cloud
        (the other kept sweeps follow when they are shown). Nothing is read or recomputed."""
        height = self.state.clip_height
        with self._lock, self.server.atomic():
            sid = self.state.current_sweep
            if sid is not None and sid in self.nodes and self._clouds[sid][2] != height:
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
            if sid != self.state.current_sweep or sid in self.nodes:
                continue
            try:
                self._upload_sweep(sid)
            except Exception as exc:
                log.warning("sweep %s: %s", sid, exc)

    def stride(self, sweep: Sweep) -> int:
        """The pixel stride that keeps a sweep's fused cloud near :attr:`cloud_points` points."""
        if not sweep.frames:
            return 8
        f = sweep.frames[0]
        total = f.intrinsics.width * f.intrinsics.height * len(sweep.frames)
        return max(2, int(math.ceil(math.sqrt(total / self.cloud_points))))

    def _upload_sweep(self, sid: int) -> None:
        from hcviz.workflows.sweeps import fused_cloud

        sweep = self.state.source.read_sweep(sid)
        pts, cols = fused_cloud(sweep, self.stride(sweep))
        ceiling = ceiling_height(pts)
        if sid == self.state.current_sweep:
            self.state.note_ceiling(ceiling)  # the default clip follows it
        self._floor.grow_bounds(floor_bounds(pts))
        with self._lock, self.server.atomic():
            self._clouds[sid] = (pts, cols, self.state.clip_height, ceiling)
            cloud = self._upload_cloud(sid)
            frusta = self.scene.add_frame(
                self._scene.node("frusta", f"s{sid}"),
                show_axes=False,
                visible=sid == self.state.current_sweep,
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
                    wxyz=rotation_wxyz(fr.T_map_camera[:3, :3]),
                    position=fr.T_map_camera[:3, 3],
                    color=(60, 60, 60),
                )
            self.nodes[sid] = (cloud, frusta)
            while len(self.nodes) > self.keep_sweeps:
                old, (c, fr_root) = self.nodes.popitem(last=False)
                self._clouds.pop(old, None)
                c.remove()
                fr_root.remove()
        self.show_sweep(self.state.current_sweep if self.state.current_sweep is not None else sid)
        self._note_waypoint(sweep, pts, cols)

    def _note_waypoint(self, sweep: Sweep, pts: np.ndarray, cols: np.ndarray) -> None:
        if not sweep.frames:
            return
        pos = np.mean([f.T_map_camera[:3, 3] for f in sweep.frames], axis=0)
        new = sweep.waypoint not in self.waypoints
        self.waypoints[sweep.waypoint] = pos[:2]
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
            if info.waypoint in seen or info.waypoint in self.waypoints:
                seen.add(info.waypoint)
                continue
            seen.add(info.waypoint)
            try:
                from hcviz.workflows.sweeps import fused_cloud

                sweep = self.state.source.read_sweep(int(info.sweep_id))
                pts, cols = fused_cloud(sweep, max(self.stride(sweep), 6))
                self._note_waypoint(sweep, pts, cols)
            except Exception as exc:
                log.warning("waypoint %s: %s", info.waypoint, exc)
        if self.waypoints:
            pts = np.array(list(self.waypoints.values()))
            lo, hi = pts.min(axis=0) - 2.0, pts.max(axis=0) + 2.0
            self._floor.grow_bounds((float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])))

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
            self._scene.node("cloud_all", "points"),
            pts.astype(np.float32),
            cols,
            point_size=0.04,
            precision="float16",
        )

    def draw_waypoints(self) -> None:
        """The robot's waypoints (blue) and its patrol path in sweep order."""
        wps = dict(self.waypoints)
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
            self._scene.points("waypoints", "points", xyz, C_WAYPOINT, 0.3)
            path = np.array([wps[w] for w in order])
            if len(path) >= 2:
                self._scene.lines(
                    "waypoints",
                    "path",
                    polygon_segments([path], Z["waypoints"], closed=False),
                    (120, 120, 240),
                    0.015,
                )
            for w, p in wps.items():
                self.scene.add_label(
                    self._scene.node("waypoints", f"label_{w}"),
                    w,
                    position=(p[0], p[1], 0.4),
                    font_screen_scale=0.8,
                )
