"""Lifting a 2D detection box to a 3D object in the map frame (centroid + floor footprint).

Robust to the background inside the box: only the central part of the box is used, depth beyond
``max_range`` is ignored, floor points (z < 0.05 m) are dropped, and only the points of the
*nearest dense depth mode* (a depth histogram; the object is in front of its background) are kept,
unless that mode is a flat horizontal layer — a table top in front of a chair or a seated person —
which is passed over for the next mode behind it. The camera sees the object's near surface, so
the centre is placed half a typical object depth behind the nearest seen surface along the
viewing direction. The footprint is the convex hull of the kept points' xy together with a
nominal square around the centroid (the front surface alone is a sliver).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import ConvexHull, QhullError

from hcviz.geometry import CameraIntrinsics
from hcviz.params import PerceptionParams

FLOOR_Z = 0.05
CENTRAL_FRACTION = {"chair": 0.7, "person": 0.6}
"""Fraction of the box (width and height, centred) whose depth is used."""
HALF_DEPTH = {"chair": 0.2, "person": 0.12}
"""Half the typical depth of the object: the push-back from the seen surface to the centre (m)."""
EXTENT = {"chair": 0.45, "person": 0.35}
"""Points farther than this from the depth mode (along the ray) are background (m)."""
FLAT_LAYER_Z = 0.08
"""Points of a depth mode whose heights (5th–95th percentile) lie within this are a horizontal
surface seen in front of the object (a table top), not the object (m)."""
NOMINAL_SIZE = {"chair": 0.5, "person": 0.5}
"""Side of the nominal footprint square (m)."""
BORDER_MARGIN = 2.0
"""A box within this many pixels of the left or right image border is a truncated object (pixels).

Only the left and right borders count: the pan steps of a sweep overlap a lot (20° steps, 58°
field of view), so a neighbouring frame sees the object whole, while the tilt steps barely overlap
and chairs near the robot always touch the bottom border of the downward frames: a box at the
top or bottom border is lifted unless it is a flat sliver (height < 0.6 width)."""


@dataclass(frozen=True)
class LiftedObject:
    """A detection lifted to the map frame."""

    kind: str
    centroid: np.ndarray
    """(3,) map-frame centre (m)."""
    footprint: np.ndarray
    """(N, 2) convex floor footprint, counter-clockwise (m)."""
    n_points: int
    """Depth pixels that support it."""
    range_m: float
    """Distance from the camera to the seen surface (m)."""


def _hull_ccw(xy: np.ndarray) -> np.ndarray:
    try:
        h = ConvexHull(xy)
    except (QhullError, ValueError):
        return xy[:0]
    typed: np.ndarray = xy[h.vertices]
    return typed


def pixels_to_map(
    u: np.ndarray,
    v: np.ndarray,
    d: np.ndarray,
    intrinsics: CameraIntrinsics,
    T_map_camera: np.ndarray,  # noqa: N803 - the project's pose naming
) -> np.ndarray:
    """(N, 3) float64 map-frame points of the pixels (``u``, ``v``: integer columns and rows) at
    depths ``d`` (m, > 0) of the camera ``intrinsics`` at optical-frame pose ``T_map_camera``: the
    pinhole ray ``((u - cx) / fx, (v - cy) / fy, 1)`` times the depth, then the pose."""
    rays = np.stack(
        [(u - intrinsics.cx) / intrinsics.fx, (v - intrinsics.cy) / intrinsics.fy, np.ones_like(d)], axis=1
    )
    t = np.asarray(T_map_camera, dtype=np.float64)
    pts: np.ndarray = (rays * d[:, None]) @ t[:3, :3].T + t[:3, 3]
    return pts


def object_depth_mode(
    d: np.ndarray, z: np.ndarray, extent: float, min_points: int
) -> tuple[float, np.ndarray]:
    """The object's depth (m) among the box's depths ``d`` and the mask of its points.

    The nearest dense mode of a 0.1 m depth histogram, its points within −extent/2 … +extent of it.
    A mode whose points form a flat horizontal layer (heights ``z`` within FLAT_LAYER_Z: a table
    top in front of a chair or of a seated person) is not the object: the points of that layer
    are dropped from the whole box and the next dense mode behind it is taken. When every mode is
    flat, the nearest one.
    """
    bin_w = 0.1
    edges = np.arange(d.min(), d.max() + bin_w, bin_w)
    if len(edges) < 2:
        edges = np.array([d.min(), d.min() + bin_w])
    hist, edges = np.histogram(d, bins=edges)
    dense = np.flatnonzero(hist >= max(min_points * 0.5, 0.25 * hist.max()))
    layer = np.zeros(len(d), bool)
    nearest: tuple[float, np.ndarray] | None = None
    for first in dense.tolist():  # bin indices as ints
        lo, hi = edges[max(0, first - 1)], edges[min(len(edges) - 1, first + 2)]
        sel = (d >= lo) & (d <= hi) & ~layer
        if sel.sum() < max(1, min_points // 2):
            continue  # this bin was the layer passed over
        mode = float(np.median(d[sel]))
        keep = (d >= mode - 0.5 * extent) & (d <= mode + extent) & ~layer
        if nearest is None:
            nearest = (mode, keep)
        if keep.sum() < min_points:
            continue
        zk = z[keep]
        if np.percentile(zk, 95) - np.percentile(zk, 5) >= FLAT_LAYER_Z:
            return mode, keep
        layer |= np.abs(z - float(np.median(zk))) <= 0.5 * FLAT_LAYER_Z
    if nearest is None:  # unreachable: the fullest bin is dense and nothing was dropped before it
        return float(np.median(d)), np.ones(len(d), bool)
    return nearest


def lift_box_explain(
    box: tuple[float, float, float, float],
    depth: np.ndarray,
    intrinsics: CameraIntrinsics,
    T_map_camera: np.ndarray,
    kind: str,  # noqa: N803 - the project's pose naming
    params: PerceptionParams,
) -> tuple[LiftedObject | None, str]:
    """Like :func:`lift_box`, and the reason when the result is None ("" otherwise)."""
    h, w = depth.shape[:2]
    u0, v0, u1, v1 = (float(c) for c in box)
    if not all(np.isfinite([u0, v0, u1, v1])) or u1 - u0 < 2 or v1 - v0 < 2:
        return None, f"degenerate box {box}"
    if u0 <= BORDER_MARGIN or u1 >= w - 1 - BORDER_MARGIN:
        return None, "box at the left/right image border (object truncated; a neighbouring frame sees it)"
    if (v0 <= BORDER_MARGIN or v1 >= h - 1 - BORDER_MARGIN) and (v1 - v0) < 0.6 * (u1 - u0):
        return None, "box at the top/bottom image border (object mostly outside the frame)"
    frac = CENTRAL_FRACTION.get(kind, 0.6)
    cu, cv = 0.5 * (u0 + u1), 0.5 * (v0 + v1)
    hw, hh = 0.5 * frac * (u1 - u0), 0.5 * frac * (v1 - v0)
    a0, a1 = int(max(0, np.floor(cu - hw))), int(min(w, np.ceil(cu + hw)))
    b0, b1 = int(max(0, np.floor(cv - hh))), int(min(h, np.ceil(cv + hh)))
    patch = np.asarray(depth[b0:b1, a0:a1], dtype=np.float64)
    with np.errstate(invalid="ignore"):
        ok = np.isfinite(patch) & (patch > 0) & (patch <= params.max_range)
    if ok.sum() < params.lift_min_points:
        return (
            None,
            f"no usable depth in the box ({int(ok.sum())} pixels: depth hole or beyond {params.max_range} m)",
        )
    vv, uu = np.nonzero(ok)
    d = patch[vv, uu]
    t = np.asarray(T_map_camera, dtype=np.float64)
    pts = pixels_to_map(uu + a0, vv + b0, d, intrinsics, t)
    above = pts[:, 2] >= FLOOR_Z
    pts, d = pts[above], d[above]
    if len(d) < params.lift_min_points:
        return None, "only floor inside the box"
    mode, keep = object_depth_mode(d, pts[:, 2], EXTENT.get(kind, 0.4), params.lift_min_points)
    pts = pts[keep]
    if len(pts) < params.lift_min_points:
        return None, "no dense depth mode in the box"
    centre = pts.mean(axis=0)
    ray_xy = centre[:2] - t[:2, 3]
    n = np.linalg.norm(ray_xy)
    if n > 1e-6:
        # the centre lies half an object depth behind the nearest seen surface (robust 5th
        # percentile of the horizontal distance), whether only the front or also the top is seen
        radial = np.linalg.norm(pts[:, :2] - t[:2, 3], axis=1)
        r_front = float(np.percentile(radial, 5))
        centre[:2] = t[:2, 3] + ray_xy / n * (r_front + HALF_DEPTH.get(kind, 0.15))
    s = 0.5 * NOMINAL_SIZE.get(kind, 0.5)
    square = centre[:2] + np.array([[-s, -s], [s, -s], [s, s], [-s, s]])
    step = max(1, len(pts) // 500)
    footprint = _hull_ccw(np.concatenate([pts[::step, :2], square]))
    if len(footprint) < 3:
        footprint = square
    return LiftedObject(
        kind=kind, centroid=centre, footprint=footprint, n_points=int(len(pts)), range_m=mode
    ), ""


def lift_box(
    box: tuple[float, float, float, float],
    depth: np.ndarray,
    intrinsics: CameraIntrinsics,
    T_map_camera: np.ndarray,
    kind: str,
    params: PerceptionParams,  # noqa: N803
    reasons: list[str] | None = None,
) -> LiftedObject | None:
    """The map-frame centroid and floor footprint of the object in ``box`` (u0, v0, u1, v1 pixels).

    None when the box has no usable depth (depth hole, beyond ``max_range``, only floor) or touches
    the left or right image border (a truncated object would be placed wrongly; see
    :data:`BORDER_MARGIN`); the reason is appended to
    ``reasons`` when given. ``depth`` is (H, W) metres, NaN/0 where missing, in the camera of
    ``intrinsics`` whose optical-frame pose is ``T_map_camera``.
    """
    obj, why = lift_box_explain(box, depth, intrinsics, T_map_camera, kind, params)
    if obj is None and reasons is not None:
        reasons.append(why)
    return obj
