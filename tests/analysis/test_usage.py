"""Usage evidence (regions nobody uses) and the occupancy map's walls (issue 28)."""

from __future__ import annotations

import dataclasses

import numpy as np
from shapely.geometry import box

from hcviz.analysis.geojson import reasoning_to_geojson
from hcviz.analysis.usage import (
    prune_unused,
    seen_matrix,
    usage_evidence,
    walls_from_occupancy,
    walls_without_tables,
)
from hcviz.reasoning.algorithm1 import ReasoningResult
from hcviz.reasoning.regions import Region

RES = 0.1


def _cells(poly) -> np.ndarray:
    x0, y0, x1, y1 = poly.bounds
    ix, iy = np.meshgrid(
        np.arange(np.floor(x0 / RES), np.ceil(x1 / RES)), np.arange(np.floor(y0 / RES), np.ceil(y1 / RES))
    )
    return np.column_stack([ix.ravel(), iy.ravel()]).astype(np.int32)


def _region(i: int, x: float, chairs: tuple[int, ...] = ()) -> Region:
    p = box(x, 0, x + 1.5, 1.0)
    return Region(id=i, polygon=p, source_table=i, chair_clusters=chairs, expanded=bool(chairs), area=p.area)


def test_observed_often_no_person_no_chair_is_unused() -> None:
    regions = [_region(0, 0.0, (0,)), _region(1, 3.0), _region(2, 6.0), _region(3, 9.0)]
    everything = _cells(box(-1, -1, 8, 2))  # regions 0–2 observed in every sweep, region 3 in two
    late = _cells(box(8, -1, 12, 2))
    sweeps = list(range(5))
    cells = {s: np.concatenate([everything, late]) if s < 2 else everything for s in sweeps}
    people = np.array([[6.7, 0.5]])  # a person in region 2
    u = usage_evidence(regions, sweeps, seen_matrix(sweeps, cells.__getitem__), RES, people, 3, 0.3, 0.1)
    assert u.unused == (1,)
    assert u.observed_sweeps == {0: 5, 1: 5, 2: 5, 3: 2} and u.people_seen[2] == 1
    # too little evidence: nothing is pruned, and the note says why
    few = usage_evidence(
        regions, sweeps[:2], seen_matrix(sweeps[:2], cells.__getitem__), RES, people, 3, 0.3, 0.1
    )
    assert few.unused == () and "too little evidence" in few.note
    r = ReasoningResult([], [], [], [], regions, 0, {"regions": 4, "expanded_regions": 1})
    pruned = prune_unused(r, u)
    assert [g.id for g in pruned.regions] == [0, 2, 3] and [g.id for g in pruned.unused_regions] == [1]
    assert pruned.counts["regions"] == 3 and pruned.counts["unused_regions"] == 1
    props = {f["id"]: f["properties"] for f in reasoning_to_geojson(pruned)["features"]}
    assert props[1]["unused"] is True and props[1]["observed_sweeps"] == 5 and props[1]["people_seen"] == 0
    assert props[2]["unused"] is False and props[2]["people_seen"] == 1
    assert "unused" not in reasoning_to_geojson(r)["features"][0]["properties"]  # no evidence weighed


@dataclasses.dataclass
class _Map:
    data: np.ndarray
    resolution: float
    origin_xy: tuple[float, float]


def test_walls_leave_out_tables_and_small_blobs() -> None:
    data = np.zeros((60, 100), np.int8)  # 10 × 6 m at 0.1 m
    data[30, :] = 100  # a wall along y = 3 m
    data[10:18, 10:26] = 100  # a desk (1.6 × 0.8 m)
    data[45:48, 60:63] = 100  # a safebox (0.3 × 0.3 m)
    walls = walls_from_occupancy(_Map(data, 0.1, (0.0, 0.0)), [box(1.0, 1.0, 2.6, 1.8)], min_area=0.5)
    assert walls.intersects(box(5, 3.0, 5.1, 3.1))
    assert not walls.intersects(box(1.2, 1.2, 2.4, 1.6)) and not walls.intersects(box(6.0, 4.5, 6.3, 4.8))
    assert walls_from_occupancy(None) is None
    # the same walls from the map's alone, less the tables (computed once per map)
    alone = walls_from_occupancy(_Map(data, 0.1, (0.0, 0.0)), min_area=0.5)
    same = walls_without_tables(alone, [box(1.0, 1.0, 2.6, 1.8)], 0.1, min_area=0.5)
    assert same.symmetric_difference(walls).area < 0.05
