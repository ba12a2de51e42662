"""What kind of place each region is: ``workstation``, ``meeting``, ``kitchen``, ``lounge`` or
``other``, with a confidence and the evidence that decided it.

The evidence is what the robot saw of the region: its source table's shape and height, the chair
clusters associated with it, the office objects a COCO model saw in it
(:mod:`hcviz.analysis.objects`) and when people were there (its occupancy profile read as
``steady``, ``bursty``, ``mixed``, ``unused`` or ``unknown``: :mod:`hcviz.analysis.occupancy`). The
rules, first match wins:

==========  =======================================================================================
label       rule
==========  =======================================================================================
lounge      a couch in the region
kitchen     a sink, microwave or refrigerator in it, or two cups/bottles and no screen; or, without
            objects, a top at counter height (≥ 0.85 m: kitchen counters stand at 0.86–0.95 m, desks
            and dining tables at 0.70–0.76 m), or a squarish table (sides within 1.5 : 1) within
            2.5 m of a counter-height top, unless it is in steady use (then a workstation: people
            eat and take coffee in bursts, they work steadily)
meeting     a screen and ≥ 4 chair clusters at a top of ≥ 1.5 m²; without a screen ≥ 3 chair clusters
            at a top of ≥ 1.5 m², or a top of ≥ 2.0 m² (a desk is 1.2–1.6 × 0.6–0.8 m, at most ≈ 1.3 m²);
            (three or more chairs at a smaller top that is not an elongated desk: see workstation)
workstation a screen (tv, laptop, keyboard, mouse); without objects a desk (an elongated top — sides
            over 1.5 : 1, as EN 527 desks of 1.2–1.8 × 0.6–0.8 m — under 1.5 m², whatever chairs a
            neighbouring desk lends it), or a top of ≤ 2.0 m² that is not such a desk — where the
            shape does not decide — in steady use; else the chairs decide: at most two chair
            clusters a workstation, three or more a meeting (confidence 0.6 in bursty use, 0.5
            without a reading). Bursty use confirms a meeting table but does not overrule the
            chairs: a missed detection can only remove presence, so it turns a steady desk into a
            bursty-looking one, never a bursty table into a steady one — steady is the reliable
            reading (measured: docs/results.md)
other       anything else
==========  =======================================================================================

The thresholds are furniture norms (EN 527 desks, kitchen counter heights) and the occupancy
reading's argument (:mod:`hcviz.analysis.occupancy`), not fitted to any office; object evidence
weighs more than shape (confidence 0.85 against 0.6), the use of a table the shape leaves open more
than its chair count (0.6 against 0.5). ``label_evidence`` always carries ``occupancy``
(``observed_slots``, ``occupied_share``, ``active_slots``, ``burstiness``, ``use``; ``unknown``
with no profile, as in the app, which labels without one).
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, cast

import numpy as np
from shapely.geometry import Polygon

from hcviz.analysis.occupancy import UNKNOWN, OccupancyEvidence

if TYPE_CHECKING:
    from hcviz.analysis.objects import OfficeObject
    from hcviz.reasoning import ReasoningResult, Region

LABELS: tuple[str, ...] = ("workstation", "meeting", "kitchen", "lounge", "other")
COUNTER_HEIGHT = 0.85
"""A top at least this high (m) is a counter (kitchen), not a desk or a dining table."""
MEETING_AREA = 1.5
"""A top of at least this area (m²) with several chairs is a meeting table."""
LARGE_AREA = 2.0
"""A top of at least this area (m²) is a meeting table whatever its chairs (larger than any desk)."""
NEAR_COUNTER = 2.5
"""A squarish table within this distance (m) of a counter is a kitchen table."""
SQUARISH = 1.5
SCREENS = frozenset({"tv", "laptop", "keyboard", "mouse"})
KITCHEN_OBJECTS = frozenset({"sink", "microwave", "refrigerator"})
DRINKS = frozenset({"cup", "bottle"})


@dataclass(frozen=True)
class RegionLabel:
    """A region's label, how sure, and what decided it."""

    label: str
    confidence: float
    evidence: dict[str, object] = field(default_factory=dict)


def _shape(polygon: Polygon) -> tuple[float, float]:
    """(area m², long side : short side of the minimum rotated rectangle)."""
    rect = cast(Polygon, polygon.minimum_rotated_rectangle)  # of a region or table top: a polygon
    xy = np.asarray(rect.exterior.coords)[:4]
    sides = np.linalg.norm(np.diff(np.vstack([xy, xy[:1]]), axis=0), axis=1)[:2]
    short = float(max(min(sides), 1e-6))
    return float(polygon.area), float(max(sides) / short)


def label_region(
    area: float,
    height: float,
    aspect: float,
    chairs: int,
    objects: Mapping[str, int],
    near_counter: bool,
    occupancy: OccupancyEvidence | None = None,
) -> RegionLabel:
    """The label of one region from its evidence (the table above, first match wins);
    ``occupancy``: its use over time (None: unknown)."""
    occ = occupancy if occupancy is not None else UNKNOWN
    ev: dict[str, object] = {
        "table_area": round(area, 3),
        "table_height": round(height, 3),
        "table_aspect": round(aspect, 2),
        "chair_clusters": int(chairs),
        "objects": dict(sorted(objects.items())),
        "near_counter": bool(near_counter),
        "occupancy": occ.to_dict(),
    }
    screens = sum(objects.get(k, 0) for k in SCREENS)
    drinks = sum(objects.get(k, 0) for k in DRINKS)

    def out(label: str, confidence: float, rule: str) -> RegionLabel:
        return RegionLabel(label, confidence, {**ev, "rule": rule})

    if objects.get("couch", 0):
        return out("lounge", 0.8, "a couch")
    if any(objects.get(k, 0) for k in KITCHEN_OBJECTS):
        return out("kitchen", 0.85, "a sink, microwave or refrigerator")
    if drinks >= 2 and not screens:
        return out("kitchen", 0.7, "cups or bottles and no screen")
    if screens:
        if chairs >= 4 and area >= MEETING_AREA:
            return out("meeting", 0.8, "a screen at a large table with many chairs")
        return out("workstation", 0.85, "a screen, keyboard or mouse")
    if height >= COUNTER_HEIGHT:
        return out("kitchen", 0.6, "a top at counter height")
    if (chairs >= 3 and area >= MEETING_AREA) or area >= LARGE_AREA:
        return out("meeting", 0.65, "a large table" + (" with many chairs" if chairs >= 3 else ""))
    if near_counter and aspect <= SQUARISH:
        if occ.use == "steady":
            return out("workstation", 0.55, "a squarish table beside a counter, in steady use")
        return out("kitchen", 0.55, "a squarish table beside a counter")
    if area < MEETING_AREA and aspect > SQUARISH:
        return out("workstation", 0.6, "a desk: an elongated top under 1.5 m²")
    if area <= LARGE_AREA and occ.use == "steady":
        return out("workstation", 0.6, "a table of at most 2 m² in steady use")
    if area <= LARGE_AREA and chairs >= 3 and occ.use == "bursty":
        return out("meeting", 0.6, "a table of at most 2 m² with three or more chairs, in bursty use")
    if area <= LARGE_AREA and chairs <= 2:
        return out("workstation", 0.5, "a small table with one or two chairs")
    if chairs >= 3:
        return out("meeting", 0.5, "a small squarish table with three or more chairs")
    return out("other", 0.3, "no rule matched")


def label_regions(
    result: ReasoningResult,
    objects: Mapping[str, Sequence[OfficeObject]] | None = None,
    regions: Sequence[Region] | None = None,
    occupancy: Mapping[str, OccupancyEvidence] | None = None,
) -> dict[str, RegionLabel]:
    """Region id → :class:`RegionLabel` of the final regions of a reasoning result (or of
    ``regions``); ``objects``: region id → its office objects
    (:func:`hcviz.analysis.objects.objects_by_region`); ``occupancy``: region id → its use over
    time (:func:`hcviz.analysis.occupancy.occupancy_evidence` of the regions' profiles; a region
    without one is ``unknown``)."""
    tables = {t.id: t for t in result.tables}
    counters = [t.polygon for t in result.tables if float(t.height) >= COUNTER_HEIGHT]
    out: dict[str, RegionLabel] = {}
    for r in result.regions if regions is None else regions:
        table = tables.get(r.source_table)
        poly = table.polygon if table is not None else r.polygon
        height = float(table.height) if table is not None else float("nan")
        area, aspect = _shape(poly)
        near = any(c is not poly and c.distance(poly) <= NEAR_COUNTER for c in counters)
        counts = Counter(o.kind for o in (objects or {}).get(str(r.id), []))
        occ = (occupancy or {}).get(str(r.id))
        out[str(r.id)] = label_region(area, height, aspect, len(r.chair_clusters), counts, near, occ)
    return out


def label_scores(pairs: Sequence[tuple[str, str | None]]) -> dict[str, object]:
    """``labels`` of ``hcviz evaluate --json``: accuracy over the (label, true kind) pairs of the
    generated regions that cover a reference region with a known kind, and the confusion matrix
    (true kind → label → count)."""
    scored = [(lab, kind) for lab, kind in pairs if kind]
    confusion: dict[str, dict[str, int]] = {}
    for lab, kind in scored:
        row = confusion.setdefault(str(kind), {})
        row[lab] = row.get(lab, 0) + 1
    right = sum(1 for lab, kind in scored if lab == kind)
    return {
        "accuracy": (right / len(scored)) if scored else None,
        "regions_scored": len(scored),
        "confusion": {k: dict(sorted(v.items())) for k, v in sorted(confusion.items())},
    }


def matched_label_scores(
    labels: Mapping[str, RegionLabel],
    regions: Sequence[Region],
    matches: Sequence[tuple[int, int, float]],
    kinds: Sequence[str | None],
) -> dict[str, object]:
    """:func:`label_scores` of the one-to-one matches (generated index, reference index, IoU) of the
    region scores: each matched region's label against its reference region's kind (None: not scored)."""
    return label_scores(
        [(labels[str(regions[g].id)].label, kinds[r] if r < len(kinds) else None) for g, r, _iou in matches]
    )
