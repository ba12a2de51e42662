"""3D verification of detections: does the depth inside a box support the detector's class?

Every backend's boxes (the built-in model, an ONNX plug-in) are checked against the depth before
they count as a person or a chair. The check has two halves, so that a threshold change re-filters
without re-running perception (like the table rules):

* :func:`measure_detection` (perception time) measures the 3D points inside the box — the object's
  points are the lifted depth mode (:mod:`hcviz.perception.lifting`) over the box's central
  columns and almost its whole height, in the map frame (z up, floor at z = 0) — and returns
  :data:`STAT_NAMES` numbers, which perception stores in each detection's ``meta["verify"]``;
* :func:`decide` / :func:`decide_many` (reasoning time) apply :class:`~hcviz.params.VerificationParams`
  to those numbers: ``(accepted, reason)``.

The rules (thresholds in ``params.verification``; their defaults and why are in docs/detector.md):

person
  within range; a body-sized group of points: height extent and width within bounds, top no higher
  than a head; standing on the floor (lowest points near it) or sitting (lowest points at seat
  height), or hidden below by something nearer whose top reaches the object's lowest points (a
  desk in front of a seated person); not a flat near-vertical patch (a picture, window, screen or
  shelf face: a plane fitted to the points, PCA, leaves a small residual and its normal is near
  horizontal).
chair
  within range; chair-sized (top no higher than a chair back, width within bounds); standing on the
  floor, or with a horizontal layer at seat height, or hidden below by something nearer; a flat
  near-vertical patch that reaches above a chair's height is a cabinet or shelf face.

A detection without measurements (an older store, a synthetic record) is accepted: no evidence
against it. Rejected detections are kept, relabelled ``person_rejected`` / ``chair_rejected`` by
:func:`apply_verification`, so that reasoning and density (which select ``kind == "person"`` and
``"chair"``) use only accepted ones and the app can show the rejected ones with their reason.

Also here: :func:`floor_pose_from_depth`, a camera pose above the floor estimated from one depth
image (for frames without a pose: the dev set's real RGB-D frames).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from hcviz.geometry import CameraIntrinsics
from hcviz.observations import ObservationBatch
from hcviz.params import VerificationParams
from hcviz.perception.lifting import EXTENT, FLOOR_Z, object_depth_mode

if TYPE_CHECKING:  # perception runs before memory: the type only
    from hcviz.memory.store import Store

STAT_NAMES: tuple[str, ...] = (
    "n",
    "range",
    "bottom",
    "top",
    "height",
    "width",
    "plane_rms",
    "plane_tilt_deg",
    "seat_fraction",
    "below_gap",
    "top_fill",
    "above_fill",
)
"""The measured numbers of a detection (``meta["verify"]``), in this order in a stats matrix:
points used, range to the seen surface (m), lowest and highest point above the floor (2nd/98th
percentile, m), height extent (top − bottom, m), width across the viewing direction (5th–95th
percentile, m), residual rms of a plane fitted to the points (m), that plane's normal angle from
horizontal (0°: a vertical surface), fraction of points in the densest 5 cm horizontal layer at
seat height (0.3–0.7 m), how much nearer (m, median) than the object is what hides the part just
below the box (pixels just below it whose height reaches the object's lowest points: a desk edge;
0 when nothing does, :data:`UNSEEN_BELOW` when the box reaches the image bottom), the fraction of the box's top quarter (all columns) at the
object's depth (a head fills little of it, a cabinet or panel all of it), and the fraction of a
strip just above the box at the object's depth (the object goes on above the box: a larger
structure)."""
N_STATS = len(STAT_NAMES)
_I = {name: i for i, name in enumerate(STAT_NAMES)}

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
NOISE_PER_M2 = 0.0025
"""Depth noise allowance added to ``plane_max_rms`` per square metre of range (m / m²): structured-
light depth noise grows with the square of the distance (Khoshelham & Elberink 2012: σ ≈ 1.4 mm·z²
plus the disparity quantisation), so a wall 4 m away is a thicker 'plane' than one 1 m away."""

UNSEEN_BELOW = 9.0
"""``below_gap`` of a box that reaches the image bottom: what is below it is not seen."""
PLANE_MIN_WIDTH = 0.25
"""The flat-surface rule needs a patch at least this wide (m): a narrow sliver (a person seen
edge-on, far away) is 'planar' whatever it is."""

REJECTED_SUFFIX = "_rejected"
REASONS: tuple[str, ...] = (
    "",
    "beyond range",
    "too few points",
    "too short",
    "too tall",
    "too narrow",
    "too wide",
    "top above head height",
    "floating (lowest points far above the floor)",
    "flat vertical surface",
    "too tall for a chair",
    "too flat for a chair",
    "top below head height",
    "standing, feet not on the floor",
    "box top filled (a panel or cabinet)",
    "goes on above the box (a larger structure)",
)
"""Reason codes of :func:`decide_many` (index 0: accepted)."""
_R = {r: i for i, r in enumerate(REASONS)}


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
    rays = np.stack(
        [(uu - intrinsics.cx) / intrinsics.fx, (vv - intrinsics.cy) / intrinsics.fy, np.ones_like(d)], 1
    )
    pts = (rays * d[:, None]) @ t[:3, :3].T + t[:3, 3]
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
    rays = np.stack(
        [
            (uu + a0 - intrinsics.cx) / intrinsics.fx,
            (vv + r0 - intrinsics.cy) / intrinsics.fy,
            np.ones_like(d),
        ],
        1,
    )
    z = ((rays * d[:, None]) @ t[:3, :3].T + t[:3, 3])[:, 2]
    high = z >= bottom - 0.2
    if high.mean() < 0.3:
        return 0.0
    return float(max(0.0, np.median(range_m - d[high])))


def stats_row(stats: dict[str, Any] | None) -> np.ndarray:
    """A stats dict (``meta["verify"]``) as a :data:`STAT_NAMES` row; NaN where missing."""
    row = np.full(N_STATS, np.nan)
    if stats:
        for k, v in stats.items():
            j = _I.get(k)
            if j is not None and isinstance(v, (int, float)) and not isinstance(v, bool):
                row[j] = float(v)
    return row


def decide_many(
    kinds: np.ndarray, stats: np.ndarray, params: VerificationParams
) -> tuple[np.ndarray, np.ndarray]:
    """Accepted mask and reason codes (indices into :data:`REASONS`) of detections.

    ``kinds`` (N,) str, ``stats`` (N, :data:`N_STATS`). A row without measurements (``n`` NaN), a
    kind other than person/chair, or ``params.enabled`` false is accepted. The first failing rule
    of the module docstring's order is the reason.
    """
    kinds = np.asarray(kinds).astype(str)
    s = np.asarray(stats, dtype=np.float64).reshape(-1, N_STATS)
    n = len(kinds)
    code = np.zeros(n, np.int64)
    if not params.enabled or n == 0:
        return np.ones(n, bool), code
    col = {k: s[:, i] for k, i in _I.items()}
    measured = np.isfinite(col["n"])
    person = measured & (kinds == "person")
    chair = measured & (kinds == "chair")
    either = person | chair
    with np.errstate(invalid="ignore"):
        planar = (
            (col["plane_rms"] <= params.plane_max_rms + NOISE_PER_M2 * col["range"] ** 2)
            & (col["plane_tilt_deg"] <= params.plane_max_tilt_deg)
            & (col["width"] >= PLANE_MIN_WIDTH)
        )
        occluded_p = col["below_gap"] >= params.person_occluder_gap
        occluded_c = col["below_gap"] >= params.chair_occluder_gap
        rules: list[tuple[np.ndarray, str]] = [
            (either & (col["n"] < params.min_points), "too few points"),
            (either & ~(col["range"] <= params.max_range), "beyond range"),
            # person
            (person & ~(col["height"] >= params.person_min_height), "too short"),
            (person & ~(col["height"] <= params.person_max_height), "too tall"),
            (person & ~(col["top"] <= params.person_max_top), "top above head height"),
            (person & ~(col["top"] >= params.person_min_top), "top below head height"),
            (person & ~(col["width"] >= params.person_min_width), "too narrow"),
            (person & ~(col["width"] <= params.person_max_width), "too wide"),
            (
                person
                & ~(
                    (col["bottom"] <= params.person_max_bottom)
                    | (occluded_p & (col["bottom"] <= params.occluded_max_bottom))
                ),
                "floating (lowest points far above the floor)",
            ),
            (
                person
                & (col["top"] > params.person_seated_max_top)
                & ~occluded_p
                & ~(col["bottom"] <= params.person_standing_max_bottom),
                "standing, feet not on the floor",
            ),
            (person & planar, "flat vertical surface"),
            (person & (col["top_fill"] > params.person_max_top_fill), "box top filled (a panel or cabinet)"),
            (
                person & (col["above_fill"] > params.person_max_above_fill),
                "goes on above the box (a larger structure)",
            ),
            # chair
            (chair & ~(col["top"] <= params.chair_max_top), "too tall for a chair"),
            (chair & ~(col["height"] >= params.chair_min_height), "too flat for a chair"),
            (chair & ~(col["width"] >= params.chair_min_width), "too narrow"),
            (chair & ~(col["width"] <= params.chair_max_width), "too wide"),
            (
                chair
                & ~(
                    (col["bottom"] <= params.chair_max_bottom)
                    | (col["seat_fraction"] >= params.chair_min_seat_fraction)
                    | (occluded_c & (col["bottom"] <= params.occluded_max_bottom))
                ),
                "floating (lowest points far above the floor)",
            ),
            (chair & planar & (col["top"] > params.chair_planar_min_top), "flat vertical surface"),
        ]
    for failed, reason in reversed(rules):  # the first failing rule wins
        code[failed] = _R[reason]
    return code == 0, code


def decide(kind: str, stats: dict[str, Any] | None, params: VerificationParams) -> tuple[bool, str]:
    """``(accepted, reason)`` for one detection's measured numbers (reason "" when accepted)."""
    ok, code = decide_many(np.array([kind]), stats_row(stats)[None], params)
    return bool(ok[0]), REASONS[int(code[0])]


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
# Reasoning time: stored numbers → relabelled batch


def stats_for_batch(store: Store, batch: ObservationBatch) -> np.ndarray:
    """(N, :data:`N_STATS`) measured numbers of a batch's chair and person rows from the store's
    ``meta`` (NaN rows for other kinds and for detections stored without them)."""
    out = np.full((len(batch), N_STATS), np.nan)
    if not len(batch):
        return out
    kinds = batch.kind.astype(str)
    idx = np.flatnonzero(np.isin(kinds, ("person", "chair")))
    if len(idx):
        for j, m in zip(idx.tolist(), store.meta(batch.id[idx])):
            v = m.get("verify") if isinstance(m, dict) else None
            if v:
                out[j] = stats_row(v)
    return out


def apply_verification(
    batch: ObservationBatch, stats: np.ndarray, params: VerificationParams
) -> tuple[ObservationBatch, np.ndarray]:
    """The batch with rejected detections relabelled ``<kind>_rejected``, and the reason code of
    every row (0 for accepted rows and other kinds). Cheap (vectorised): a slider change re-filters."""
    if not len(batch):
        return batch, np.zeros(0, np.int64)
    kinds = batch.kind.astype(str)
    ok, code = decide_many(kinds, stats, params)
    if ok.all():
        return batch, code
    new = np.array(batch.kind, dtype=object)
    new[~ok] = np.char.add(kinds[~ok], REJECTED_SUFFIX).astype(object)
    from dataclasses import replace

    return replace(batch, kind=new), code


def verified_batch(store: Store, batch: ObservationBatch, params: VerificationParams) -> ObservationBatch:
    """:func:`apply_verification` with the numbers read from ``store`` (the CLI's one-shot path)."""
    if not params.enabled or not len(batch):
        return batch
    return apply_verification(batch, stats_for_batch(store, batch), params)[0]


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


def verification_counts(batch: ObservationBatch) -> dict[str, int]:
    """Accepted and rejected detections of a relabelled batch (the summary's ``verification``)."""
    kinds = batch.kind.astype(str) if len(batch) else np.zeros(0, str)
    return {k: int((kinds == k).sum()) for k in ("person", "person_rejected", "chair", "chair_rejected")}
