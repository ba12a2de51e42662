"""3D verification of detections: does the depth inside a box support the detector's class?

Every backend's boxes (the built-in model, an ONNX plug-in) are checked against the depth before
they count as a person or a chair. The check has two halves, so that a threshold change re-filters
without re-running perception (like the table rules):

* :func:`measure_detection` (perception time) measures the 3D points inside the box — the object's
  points are the lifted depth mode (:mod:`hcviz.perception.lifting`) over the box's central
  columns and almost its whole height, in the map frame (z up, floor at z = 0) — and returns
  :data:`STAT_NAMES` numbers, which perception stores in each detection's ``meta["verify"]``;
* :mod:`hcviz.perception.relabel` (reasoning time) applies :class:`~hcviz.params.VerificationParams`
  to those numbers (``decide``, ``decide_many``) and relabels the rejected detections
  (``apply_verification``); the rules are described there.

Also here: :func:`floor_pose_from_depth`, a camera pose above the floor estimated from one depth
image (for frames without a pose: the dev set's real RGB-D frames).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hcviz.geometry import CameraIntrinsics
from hcviz.params import VerificationParams
from hcviz.perception.lifting import EXTENT, FLOOR_Z, object_depth_mode, pixels_to_map
from hcviz.perception.relabel import STAT_NAMES, decide

__all__ = [
    "STAT_NAMES",
    "Verification",
    "floor_pose_from_depth",
    "measure_detection",
    "rounded",
    "verify_detection",
]

VERTICAL_FRACTION = 0.96
"""Fraction of the box height used (its top and bottom 2 % are the box's slack)."""
CENTRAL_COLUMNS = {"chair": 0.7, "person": 0.6}
"""Fraction of the box width used (centred), as in the lifting."""
STRIDE = 2
"""Pixel stride of the points measured."""
MAX_POINTS = 4000
"""At most this many points enter the plane fit (evenly subsampled)."""
SEAT_BAND = (0.3, 0.7)
"""Heights (m) where a seat's horizontal layer is looked for."""
UNSEEN_BELOW = 9.0
"""``below_gap`` of a box that reaches the image bottom: what is below it is not seen."""


@dataclass(frozen=True)
class Verification:
    """The decision on one detection: accepted, the reason ("" when accepted), the numbers."""

    accepted: bool
    reason: str
    stats: dict[str, float]


def _nan_stats() -> dict[str, float]:
    return {k: float("nan") for k in STAT_NAMES}


def measure_detection(
    box: tuple[float, float, float, float],
    depth: np.ndarray,
    intrinsics: CameraIntrinsics,
    T_map_camera: np.ndarray,
    kind: str,  # noqa: N803 - the project's pose naming
    range_m: float | None = None,
    max_depth: float = 10.0,
) -> dict[str, float]:
    """The :data:`STAT_NAMES` numbers of the points inside ``box`` (u0, v0, u1, v1 pixels).

    ``depth`` is (H, W) metres (NaN/0 missing) in the camera of ``intrinsics`` at ``T_map_camera``
    (map frame z up, floor at z = 0). ``range_m`` is the object's depth mode from the lifting (found
    again here when None). Every number is NaN (``n`` 0) when the box holds no usable depth.
    """
    out = _nan_stats()
    out["n"] = 0.0
    h, w = depth.shape[:2]
    u0, v0, u1, v1 = (float(c) for c in box)
    if not all(np.isfinite([u0, v0, u1, v1])) or u1 - u0 < 2 or v1 - v0 < 2:
        return out
    frac = CENTRAL_COLUMNS.get(kind, 0.6)
    cu, cv = 0.5 * (u0 + u1), 0.5 * (v0 + v1)
    hw, hh = 0.5 * frac * (u1 - u0), 0.5 * VERTICAL_FRACTION * (v1 - v0)
    a0, a1 = int(max(0, np.floor(cu - hw))), int(min(w, np.ceil(cu + hw)))
    b0, b1 = int(max(0, np.floor(cv - hh))), int(min(h, np.ceil(cv + hh)))
    if a1 <= a0 or b1 <= b0:
        return out
    patch = np.asarray(depth[b0:b1:STRIDE, a0:a1:STRIDE], dtype=np.float64)
    with np.errstate(invalid="ignore"):
        ok = np.isfinite(patch) & (patch > 0) & (patch <= max_depth)
    if ok.sum() < 3:
        return out
    vv, uu = np.nonzero(ok)
    d = patch[vv, uu]
    uu = uu * STRIDE + a0
    vv = vv * STRIDE + b0
    t = np.asarray(T_map_camera, dtype=np.float64)
    pts = pixels_to_map(uu, vv, d, intrinsics, t)
    above = pts[:, 2] >= FLOOR_Z
    pts, d = pts[above], d[above]
    if len(d) < 3:
        return out
    ext = EXTENT.get(kind, 0.4)
    if range_m is None or not np.isfinite(range_m):
        range_m, _ = object_depth_mode(d, pts[:, 2], ext, max(3, len(d) // 50))
    keep = (d >= range_m - 0.5 * ext) & (d <= range_m + ext)
    pts = pts[keep]
    n = len(pts)
    out["n"] = float(n)
    out["range"] = float(range_m)
    if n < 3:
        return out
    z = pts[:, 2]
    bottom, top = np.percentile(z, [2.0, 98.0])
    out["bottom"], out["top"], out["height"] = float(bottom), float(top), float(top - bottom)
    ray = pts[:, :2].mean(axis=0) - t[:2, 3]
    nr = np.linalg.norm(ray)
    across = np.array([-ray[1], ray[0]]) / nr if nr > 1e-6 else np.array([1.0, 0.0])
    s = pts[:, :2] @ across
    lo, hi = np.percentile(s, [5.0, 95.0])
    out["width"] = float((hi - lo) / 0.9)  # the 5–95 % spread of a uniform extent, scaled to the whole
    sub = pts[:: max(1, n // MAX_POINTS)]
    centred = sub - sub.mean(axis=0)
    evals, evecs = np.linalg.eigh(centred.T @ centred / len(sub))
    normal = evecs[:, 0]
    out["plane_rms"] = float(np.sqrt(max(evals[0], 0.0)))
    out["plane_tilt_deg"] = float(np.degrees(np.arcsin(min(1.0, abs(normal[2])))))
    band = (z >= SEAT_BAND[0]) & (z <= SEAT_BAND[1])
    if band.any():
        hist, _ = np.histogram(z[band], bins=np.arange(SEAT_BAND[0], SEAT_BAND[1] + 0.05, 0.025))
        out["seat_fraction"] = (
            float((hist[:-1] + hist[1:]).max() / n) if len(hist) > 1 else float(hist.sum() / n)
        )
    else:
        out["seat_fraction"] = 0.0
    out["top_fill"], out["above_fill"] = _fill_top_above(depth, (u0, u1), v0, v1, float(range_m), ext)
    out["below_gap"] = _below_gap(depth, intrinsics, t, (a0, a1), v0, v1, float(range_m), float(bottom))
    return out


def _fill_top_above(
    depth: np.ndarray, cols: tuple[float, float], v0: float, v1: float, range_m: float, ext: float
) -> tuple[float, float]:
    """Fractions of valid pixels at the object's depth band in the box's top quarter (full width)
    and in a strip above the box (central half of the columns; NaN when the box reaches the image
    top)."""
    h, w = depth.shape[:2]
    a0, a1 = int(max(0, np.floor(cols[0]))), int(min(w, np.ceil(cols[1])))
    bh = v1 - v0

    def band(rows: tuple[int, int], c0: int, c1: int) -> float:
        patch = np.asarray(depth[rows[0] : rows[1] : STRIDE, c0:c1:STRIDE], dtype=np.float64)
        with np.errstate(invalid="ignore"):
            ok = np.isfinite(patch) & (patch > 0)
            if ok.sum() < 3:
                return float("nan")
            d = patch[ok]
        return float(((d >= range_m - 0.5 * ext) & (d <= range_m + ext)).mean())

    top = band((int(max(0, np.floor(v0))), int(min(h, np.ceil(v0 + 0.25 * bh)))), a0, a1)
    if v0 < 3:
        return top, float("nan")
    q = 0.25 * (a1 - a0)
    above = band(
        (int(max(0, np.floor(v0 - max(4.0, 0.1 * bh)))), int(np.floor(v0))), int(a0 + q), int(a1 - q)
    )
    return top, above


def _below_gap(
    depth: np.ndarray,
    intrinsics: CameraIntrinsics,
    t: np.ndarray,
    cols: tuple[int, int],
    v0: float,
    v1: float,
    range_m: float,
    bottom: float,
) -> float:
    """How much nearer than the object (m, median) the rows just below the box are where their
    height reaches the object's lowest points (a desk in front of a seated person) and at least
    30 % of them do; :data:`UNSEEN_BELOW` when the box reaches the image bottom; else 0."""
    h = depth.shape[0]
    if v1 >= h - 3:
        return UNSEEN_BELOW
    r0 = int(np.ceil(v1))
    r1 = int(min(h, r0 + max(4, np.ceil(0.15 * (v1 - v0)))))
    a0, a1 = cols
    strip = np.asarray(depth[r0:r1, a0:a1], dtype=np.float64)
    with np.errstate(invalid="ignore"):
        ok = np.isfinite(strip) & (strip > 0)
    if ok.sum() < 3:
        return 0.0
    vv, uu = np.nonzero(ok)
    d = strip[vv, uu]
    z = pixels_to_map(uu + a0, vv + r0, d, intrinsics, t)[:, 2]
    high = z >= bottom - 0.2
    if high.mean() < 0.3:
        return 0.0
    return float(max(0.0, np.median(range_m - d[high])))


def verify_detection(
    box: tuple[float, float, float, float],
    depth: np.ndarray,
    intrinsics: CameraIntrinsics,
    T_map_camera: np.ndarray,
    kind: str,
    params: VerificationParams | None = None,  # noqa: N803
    range_m: float | None = None,
) -> Verification:
    """Measure and decide one detection box (see the module docstring)."""
    stats = measure_detection(box, depth, intrinsics, T_map_camera, kind, range_m=range_m)
    ok, why = decide(kind, stats, params if params is not None else VerificationParams())
    return Verification(ok, why, stats)


def rounded(stats: dict[str, float]) -> dict[str, float]:
    """The numbers as stored in ``meta["verify"]`` (mm / 0.1° / 0.001 precision; NaN left out)."""
    return {k: round(float(v), 3) for k, v in stats.items() if np.isfinite(v)}


# ----------------------------------------------------------------------------------------------
# Frames without a pose


def floor_pose_from_depth(
    depth: np.ndarray,
    intrinsics: CameraIntrinsics,
    *,
    stride: int = 4,
    iterations: int = 400,
    inlier: float = 0.03,
    max_tilt_deg: float = 60.0,
    min_fraction: float = 0.04,
    seed: int = 0,
) -> tuple[np.ndarray, dict[str, float]]:
    """A ``T_map_camera`` (map z up, floor at z = 0, the camera above the origin, map x along the
    camera's view projected on the floor) from one depth image, and what was found (``height``,
    ``tilt_deg`` below horizontal, ``fraction`` of points on the floor).

    The floor is the large plane farthest below the camera along the image's up direction: planes
    are found by RANSAC among planes whose normal is within ``max_tilt_deg`` of the camera's up
    (−y of the optical frame), one after another (inliers removed), and of those holding at least
    ``min_fraction`` of the points, the one lowest below the camera. ValueError when none is found.
    """
    d = np.asarray(depth, dtype=np.float64)[::stride, ::stride]
    rays = intrinsics.ray_directions(stride)[: d.shape[0], : d.shape[1]]
    with np.errstate(invalid="ignore"):
        ok = np.isfinite(d) & (d > 0.2) & (d < 10.0)
    pts = rays[ok] * d[ok][:, None]
    if len(pts) < 100:
        raise ValueError("too little depth to find the floor")
    rng = np.random.default_rng(seed)
    up = np.array([0.0, -1.0, 0.0])
    cos_max = np.cos(np.radians(max_tilt_deg))
    remaining = pts
    best: tuple[float, np.ndarray, float, float] | None = None  # (height, normal, offset, fraction)
    for _ in range(6):
        if len(remaining) < max(100, min_fraction * len(pts)):
            break
        top: tuple[int, np.ndarray, float] | None = None
        for _ in range(iterations):
            p = remaining[rng.choice(len(remaining), 3, replace=False)]
            nrm = np.cross(p[1] - p[0], p[2] - p[0])
            nn = np.linalg.norm(nrm)
            if nn < 1e-9:
                continue
            nrm /= nn
            if nrm @ up < 0:
                nrm = -nrm
            if nrm @ up < cos_max:
                continue
            off = -nrm @ p[0]  # plane: nrm·x + off = 0; the camera (origin) is at height off
            cnt = int((np.abs(remaining @ nrm + off) < inlier).sum())
            if top is None or cnt > top[0]:
                top = (cnt, nrm, off)
        if top is None:
            break
        cnt, nrm, off = top
        inl = np.abs(remaining @ nrm + off) < inlier
        q = remaining[inl]  # refine by least squares (PCA) on the inliers
        c = q.mean(axis=0)
        _, vecs = np.linalg.eigh((q - c).T @ (q - c))
        nrm = vecs[:, 0] * (1.0 if vecs[:, 0] @ up >= 0 else -1.0)
        off = -nrm @ c
        frac = cnt / len(pts)
        if frac >= min_fraction and off > 0 and (best is None or off > best[0]):
            best = (float(off), nrm, float(off), float(frac))
        remaining = remaining[~inl]
    if best is None:
        raise ValueError("no floor plane found in the depth")
    height, nrm, _, frac = best
    z_map = nrm  # in camera coordinates, pointing from the floor to the camera
    fwd = np.array([0.0, 0.0, 1.0])
    x_map = fwd - (fwd @ z_map) * z_map
    x_map /= np.linalg.norm(x_map)
    y_map = np.cross(z_map, x_map)
    t = np.eye(4)
    t[:3, :3] = np.stack([x_map, y_map, z_map])  # rows: map axes in camera coordinates
    t[2, 3] = height
    tilt = float(np.degrees(np.arcsin(np.clip(-(fwd @ z_map), -1.0, 1.0))))
    return t, {"height": height, "tilt_deg": tilt, "fraction": frac}
