"""Reasoning-time half of the 3D verification: stored numbers → accepted or relabelled detections.

Perception measures each lifted detection (:func:`hcviz.perception.verify.measure_detection`) and
stores the :data:`STAT_NAMES` numbers in ``meta["verify"]``; here :func:`decide_many` applies
:class:`~hcviz.params.VerificationParams` to them and :func:`apply_verification` relabels the
rejected ones, so that a threshold change re-filters without re-running perception (like the
table rules). Nothing here looks at depth or geometry.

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

"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import replace
from typing import TYPE_CHECKING, cast

import numpy as np

from hcviz.observations import ObservationBatch
from hcviz.params import VerificationParams

if TYPE_CHECKING:  # the store is passed in: the type only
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

NOISE_PER_M2 = 0.0025
"""Depth noise allowance added to ``plane_max_rms`` per square metre of range (m / m²): structured-
light depth noise grows with the square of the distance (Khoshelham & Elberink 2012: σ ≈ 1.4 mm·z²
plus the disparity quantisation), so a wall 4 m away is a thicker 'plane' than one 1 m away."""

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


def stats_row(stats: Mapping[str, object] | None) -> np.ndarray:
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


def decide(kind: str, stats: Mapping[str, object] | None, params: VerificationParams) -> tuple[bool, str]:
    """``(accepted, reason)`` for one detection's measured numbers (reason "" when accepted)."""
    ok, code = decide_many(np.array([kind]), stats_row(stats)[None], params)
    return bool(ok[0]), REASONS[int(code[0])]


# ----------------------------------------------------------------------------------------------
# Stored numbers → relabelled batch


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
                out[j] = stats_row(cast("Mapping[str, object]", v))  # meta["verify"]: the stats dict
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
    return replace(batch, kind=new), code


def verified_batch(store: Store, batch: ObservationBatch, params: VerificationParams) -> ObservationBatch:
    """:func:`apply_verification` with the numbers read from ``store`` (the CLI's one-shot path)."""
    if not params.enabled or not len(batch):
        return batch
    return apply_verification(batch, stats_for_batch(store, batch), params)[0]


def verification_counts(batch: ObservationBatch) -> dict[str, int]:
    """Accepted and rejected detections of a relabelled batch (the summary's ``verification``)."""
    kinds = batch.kind.astype(str) if len(batch) else np.zeros(0, str)
    return {k: int((kinds == k).sum()) for k in ("person", "person_rejected", "chair", "chair_rejected")}
