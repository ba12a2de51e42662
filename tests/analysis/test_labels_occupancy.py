"""Issue 29: a region's use over time (steady desk, bursty meeting table) as evidence for its label.

The observations are built by hand — sweeps at known hours, a person present or not — and go
through the same path as ``hcviz process``: :func:`profiles_from_matrices` bins them per (weekday,
hour), :func:`occupancy_evidence` reads them, :func:`label_regions` weighs them.
"""

from __future__ import annotations

from datetime import UTC, datetime

import numpy as np
import pytest
from shapely.geometry import box

from hcviz.analysis.geojson import reasoning_to_geojson
from hcviz.analysis.labels import label_region, label_regions
from hcviz.analysis.occupancy import MIN_ACTIVE_SLOTS, burstiness, occupancy_evidence
from hcviz.analysis.profiles import profiles_from_matrices
from hcviz.app.panel_labels import evidence_markdown
from hcviz.params import ProfileParams
from hcviz.reasoning.algorithm1 import ReasoningResult
from hcviz.reasoning.regions import Region
from hcviz.reasoning.tables import TrackedTable

MONDAY = datetime(2026, 3, 2, tzinfo=UTC).timestamp()  # a Monday, 00:00 UTC


def _at(hour: float, day: int = 0) -> float:
    return MONDAY + day * 86400.0 + hour * 3600.0


def _profiles(sweeps: list[tuple[float, dict[int, bool | None]]]):
    """Profiles of regions from (time, {region id: present, or None where the sweep did not see it})."""
    rids = sorted({rid for _t, seen in sweeps for rid in seen})
    times = np.array([t for t, _ in sweeps])
    observed = np.array([[seen.get(r) is not None for r in rids] for _t, seen in sweeps])
    present = np.array([[bool(seen.get(r)) for r in rids] for _t, seen in sweeps])
    return profiles_from_matrices(rids, times, list(range(len(sweeps))), observed, present, ProfileParams())


# Monday: a desk (1) occupied through the day but at 09:xx half the time; a meeting table (2) in use
# at 10:xx only; a store room (3) seen at night only; nobody anywhere at 02:xx and at 12:xx (lunch).
HAND_BUILT = [
    (_at(2.5), {1: False, 2: False, 3: False}),
    (_at(3.5), {3: False}),
    (_at(9.2), {1: True, 2: False}),
    (_at(9.7), {1: False}),  # a second sweep in the 09:00 slot: the desk's presence there is 1/2
    (_at(10.5), {1: True, 2: True}),
    (_at(11.5), {1: True, 2: False}),
    (_at(12.5), {1: False, 2: False}),
    (_at(13.5), {1: True, 2: False}),
    (_at(14.5), {1: True, 2: False}),
]


def test_evidence_numbers_of_hand_built_observations() -> None:
    ev = occupancy_evidence(_profiles(HAND_BUILT))
    desk, meeting, store = ev["1"], ev["2"], ev["3"]
    # observed slots: 02, 09, 10, 11, 12, 13, 14 (seven); occupied: 09, 10, 11, 13, 14
    assert desk.observed_slots == 7 and desk.occupied_share == pytest.approx(5 / 7)
    # active slots (someone present somewhere): 09, 10, 11, 13, 14 — not 02 (night), not 12 (lunch)
    assert desk.active_slots == 5
    p = np.array([0.5, 1, 1, 1, 1])
    assert desk.burstiness == pytest.approx((p.std() - p.mean()) / (p.std() + p.mean()))  # −0.636
    assert desk.burstiness == pytest.approx((0.2 - 0.9) / 1.1) and desk.use == "steady"
    assert meeting.observed_slots == 7 and meeting.occupied_share == pytest.approx(1 / 7)
    assert meeting.active_slots == 5  # presence 0, 1, 0, 0, 0: μ 0.2, σ 0.4
    assert meeting.burstiness == pytest.approx(1 / 3) and meeting.use == "bursty"
    assert (store.observed_slots, store.occupied_share, store.active_slots) == (2, 0.0, 0)
    assert store.burstiness is None and store.use == "unknown"
    assert desk.to_dict() == {
        "observed_slots": 7,
        "occupied_share": 0.714,
        "active_slots": 5,
        "burstiness": -0.636,
        "use": "steady",
    }


def test_few_active_slots_or_nobody_is_not_a_reading() -> None:
    # MIN_ACTIVE_SLOTS - 1 active slots: too few, whatever the presence
    few = [(_at(9 + h), {1: True, 2: h == 0}) for h in range(MIN_ACTIVE_SLOTS - 1)]
    ev = occupancy_evidence(_profiles(few))
    assert ev["2"].active_slots == MIN_ACTIVE_SLOTS - 1 and ev["2"].use == "unknown"
    assert ev["2"].burstiness is None
    # enough active slots, never anybody there: unused (no reading of desk against meeting)
    enough = [(_at(9 + h), {1: True, 2: False}) for h in range(MIN_ACTIVE_SLOTS)]
    ev = occupancy_evidence(_profiles(enough))
    assert ev["2"].use == "unused" and ev["2"].burstiness is None and ev["2"].occupied_share == 0.0
    assert ev["1"].use == "steady" and ev["1"].burstiness == pytest.approx(-1.0)
    # presence in exactly half the active slots: σ = μ, B = 0
    half = [(_at(9 + h), {1: True, 2: h % 2 == 0}) for h in range(4)]
    assert occupancy_evidence(_profiles(half))["2"].use == "mixed"
    assert burstiness(np.zeros(3)) is None and burstiness(np.zeros(0)) is None
    assert occupancy_evidence(None) == {}


def _two_tables(chairs: int) -> ReasoningResult:
    """Two identical squarish 1.1 × 1.0 m tables at desk height, each with ``chairs`` chair clusters:
    a shape the table rules leave open between a workstation and a meeting table."""
    tables, regions = [], []
    for i in (1, 2):
        top = box(4.0 * i, 0.0, 4.0 * i + 1.1, 1.0)
        tables.append(TrackedTable(i, top, 0.74, 5, 0.0, 1.0, (i,)))
        cl = tuple(range(10 * i, 10 * i + chairs))
        regions.append(Region(i, top.buffer(0.6, join_style="mitre"), i, cl, bool(chairs), top.area))
    return ReasoningResult(tables, [], [], [], regions, 0, {})


# region 1 steady (a person there all day long), region 2 bursty (one meeting), on two workdays
STEADY_BURSTY = [
    (_at(h + 0.3, day), {1: True, 2: h in (10, 15) and day == 0 or h == 14 and day == 1})
    for day in (0, 1)
    for h in range(9, 17)
]


def test_bursty_and_steady_decide_an_otherwise_ambiguous_table() -> None:
    result = _two_tables(3)
    occupancy = occupancy_evidence(_profiles(STEADY_BURSTY))
    assert occupancy["1"].use == "steady" and occupancy["2"].use == "bursty"
    without = label_regions(result)
    # the shape alone: a small squarish table with three chair clusters, a meeting table, weakly
    assert without["1"].label == without["2"].label == "meeting"
    assert without["1"].confidence == without["2"].confidence == 0.5
    assert without["1"].evidence["occupancy"] == {
        "observed_slots": 0,
        "occupied_share": None,
        "active_slots": 0,
        "burstiness": None,
        "use": "unknown",
    }
    labels = label_regions(result, occupancy=occupancy)
    assert labels["1"].label == "workstation" and labels["2"].label == "meeting"
    assert labels["1"].confidence > 0.5 and labels["2"].confidence > without["2"].confidence
    assert labels["2"].evidence["occupancy"] == occupancy["2"].to_dict()
    assert "bursty" in str(labels["2"].evidence["rule"]) and "steady" in str(labels["1"].evidence["rule"])
    # the regions' GeoJSON carries the same labels and evidence
    props = {f["id"]: f["properties"] for f in reasoning_to_geojson(result, occupancy=occupancy)["features"]}
    assert props[1]["label"] == "workstation" and props[2]["label"] == "meeting"
    assert props[2]["label_evidence"]["occupancy"]["use"] == "bursty"
    # the app's "Region labels" folder shows it on click as one readable line, not a dict
    md = evidence_markdown("2", labels["2"])
    b = occupancy["2"].burstiness
    assert b is not None
    assert (
        f"occupancy use bursty, observed_slots 16, occupied_share 0.188, active_slots 16, burstiness {b:.3f}"
        in md
    )
    assert "occupancy use unknown, observed_slots 0, occupied_share –" in evidence_markdown("1", without["1"])


def test_steady_use_makes_a_desk_of_a_table_two_chairs_leave_open_and_bursty_does_not_overrule() -> None:
    result = _two_tables(2)
    occupancy = occupancy_evidence(_profiles(STEADY_BURSTY))
    labels = label_regions(result, occupancy=occupancy)
    assert labels["1"].label == "workstation" and labels["1"].confidence == 0.6  # steady: 0.6, not 0.5
    # bursty use alone is not a meeting table: missed detections make a steady desk look bursty
    assert labels["2"].label == "workstation" and labels["2"].confidence == 0.5


def test_occupancy_does_not_overrule_stronger_evidence() -> None:
    bursty = occupancy_evidence(_profiles(STEADY_BURSTY))["2"]
    steady = occupancy_evidence(_profiles(STEADY_BURSTY))["1"]
    desk = {"area": 1.0, "height": 0.74, "aspect": 2.0, "chairs": 1, "objects": {}, "near_counter": False}
    assert label_region(**desk, occupancy=bursty).label == "workstation"  # an elongated desk stays one
    assert label_region(**{**desk, "objects": {"keyboard": 1}}, occupancy=bursty).label == "workstation"
    big = {**desk, "area": 3.0, "aspect": 1.3, "chairs": 6}
    assert label_region(**big, occupancy=steady).label == "meeting"  # larger than any desk
    assert label_region(**{**desk, "height": 0.9}, occupancy=steady).label == "kitchen"  # counter height
    # a squarish table beside a counter: a kitchen table in bursts, a desk when in steady use
    beside = {**desk, "aspect": 1.1, "near_counter": True}
    assert label_region(**beside, occupancy=bursty).label == "kitchen"
    assert label_region(**beside).label == "kitchen"
    assert label_region(**beside, occupancy=steady).label == "workstation"
