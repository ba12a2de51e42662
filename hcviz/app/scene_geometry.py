"""Pure geometry of the app's scene (numpy/shapely, no viser): polygons to triangle meshes and
line segments, hatching, colour maps, the display cloud's voxel filter, viewpoint arrows, and the
fingerprints a layer keeps of what it drew."""

from __future__ import annotations

import hashlib
import math
from collections.abc import Sequence
from typing import Any

import numpy as np
import shapely
from shapely.geometry import LineString, Polygon
from shapely.geometry.base import BaseGeometry

from hcviz.geometry import matrix_to_quat_xyzw, xyzw_to_wxyz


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
    rgba: np.ndarray = (colormaps["inferno"](norm) * 255).astype(np.uint8)
    rgba[..., 3] = (70 + 170 * np.sqrt(norm)).astype(np.uint8)
    if observed is not None:
        grey = ~np.asarray(observed, bool)
        rgba[grey] = (128, 128, 128, 150)
    return rgba


def map_rgb(data: np.ndarray) -> np.ndarray:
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


def geometry_digest(polys: Sequence[BaseGeometry]) -> bytes:
    """A short fingerprint of a list of shapely geometries (what a layer drew)."""
    h = hashlib.blake2b(digest_size=16)
    for wkb in shapely.to_wkb(np.asarray(list(polys), dtype=object)) if len(polys) else []:
        h.update(wkb)
    return h.digest() + len(polys).to_bytes(4, "little")


def same_key(a: tuple[Any, ...] | None, b: tuple[Any, ...]) -> bool:
    """Whether two layer keys name the same input (the same objects, or equal plain values)."""
    if a is None or len(a) != len(b):
        return False
    return all(x is y or (isinstance(x, (bytes, str, int, float, tuple)) and x == y) for x, y in zip(a, b))


def rotation_wxyz(rotation: np.ndarray) -> np.ndarray:
    """A 3×3 rotation as viser's (w, x, y, z) quaternion."""
    return xyzw_to_wxyz(matrix_to_quat_xyzw(rotation))
