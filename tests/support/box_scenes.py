"""Tiny synthetic RGB-D scenes of axis-aligned boxes (tests of perception).

Independent of the office simulator: boxes are raycast with Open3D so that the depth has the same
geometry a real camera would see (occlusion, grazing floor), without textures.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import open3d as o3d

from hcviz.geometry import CameraIntrinsics, pan_tilt_camera_pose
from hcviz.recording.types import Frame, Sweep

Box = tuple[float, float, float, float, float, float]
"""(xmin, ymin, zmin, xmax, ymax, zmax) in the map frame."""


def _scene(boxes: Sequence[Box]) -> o3d.t.geometry.RaycastingScene:
    scene = o3d.t.geometry.RaycastingScene()
    for b in boxes:
        mesh = o3d.geometry.TriangleMesh.create_box(b[3] - b[0], b[4] - b[1], b[5] - b[2])
        mesh.translate((b[0], b[1], b[2]))
        scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))
    return scene


def render_depth(
    boxes: Sequence[Box],
    intr: CameraIntrinsics,
    t_map_camera: np.ndarray,
    scene: o3d.t.geometry.RaycastingScene | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """(depth float32 metres with NaN for no hit, box index int32 per pixel, −1 for none)."""
    scene = scene or _scene(boxes)
    rays_cam = intr.ray_directions(1).reshape(-1, 3)
    d = rays_cam @ t_map_camera[:3, :3].T
    o = np.broadcast_to(t_map_camera[:3, 3], d.shape)
    rays = o3d.core.Tensor(np.concatenate([o, d], axis=1).astype(np.float32))
    ans = scene.cast_rays(rays)
    t_hit = ans["t_hit"].numpy().reshape(intr.height, intr.width)  # z-depth: rays have z = 1
    geom = ans["geometry_ids"].numpy().reshape(intr.height, intr.width).astype(np.int64)
    miss = ~np.isfinite(t_hit)
    depth = np.where(miss, np.nan, t_hit).astype(np.float32)
    ids = np.where(miss | (geom > len(boxes)), -1, geom).astype(np.int32)
    return depth, ids


def office_boxes() -> list[Box]:
    """A 6 × 5 m room: floor, 4 walls, two desks at the same height (gap 0.6 m), a meeting table,
    a safebox (0.5 m), a chair-sized box."""
    return [
        (-3.0, -2.5, -0.05, 3.0, 2.5, 0.0),  # floor
        (-3.1, -2.6, 0.0, 3.1, -2.5, 2.5),
        (-3.1, 2.5, 0.0, 3.1, 2.6, 2.5),  # walls
        (-3.1, -2.5, 0.0, -3.0, 2.5, 2.5),
        (3.0, -2.5, 0.0, 3.1, 2.5, 2.5),
        (1.0, 1.0, 0.69, 2.2, 1.8, 0.72),
        (1.0, -0.4, 0.69, 2.2, 0.4, 0.72),  # two desks, same height
        (-2.2, -1.8, 0.72, -0.8, -0.8, 0.75),  # meeting table
        (-2.5, 1.6, 0.0, -1.9, 2.2, 0.5),  # safebox (solid)
        (0.2, -1.9, 0.0, 0.65, -1.45, 0.9),  # chair-sized block
    ]


def synthetic_sweep(
    boxes: Sequence[Box] | None = None,
    position: tuple[float, float] = (0.0, 0.0),
    height: float = 1.7,
    pans_deg: Sequence[float] = tuple(range(-160, 161, 20)),
    tilts_deg: Sequence[float] = (30.0, 0.0, -30.0),
    intr: CameraIntrinsics | None = None,
    sweep_id: int = 1,
    waypoint: str = "WP1",
    t0: float = 1.7e9,
) -> Sweep:
    """A pan-tilt sweep (default: the "complete" 51-frame pattern) of a box scene."""
    boxes = list(office_boxes() if boxes is None else boxes)
    intr = intr or CameraIntrinsics.xtion()
    scene = _scene(boxes)
    frames: list[Frame] = []
    i = 0
    for tilt in tilts_deg:
        for pan in pans_deg:
            t = pan_tilt_camera_pose(position[0], position[1], height, np.radians(pan), np.radians(tilt))
            depth, ids = render_depth(boxes, intr, t, scene)
            shade = (60 + (ids % 7) * 25).clip(0, 255).astype(np.uint8)
            color = np.repeat(shade[:, :, None], 3, axis=2)
            frames.append(
                Frame(
                    stamp_ns=int((t0 + 0.5 * i) * 1e9),
                    color=color,
                    depth=depth,
                    intrinsics=intr,
                    T_map_camera=t,
                    index=i,
                )
            )
            i += 1
    return Sweep(
        sweep_id=sweep_id,
        waypoint=waypoint,
        start_ns=int(t0 * 1e9),
        end_ns=int((t0 + 0.5 * i) * 1e9),
        frames=frames,
    )
