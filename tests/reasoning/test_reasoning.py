"""Algorithm 1: rules, chair de-duplication and clusters, table tracking, regions."""

from __future__ import annotations

import json

import numpy as np
import pytest
import shapely
from shapely.geometry import LineString, Polygon, box

from hcviz.analysis.geojson import reasoning_to_geojson
from hcviz.observations import Observation, ObservationBatch
from hcviz.params import Params, ReasoningParams, TableRules
from hcviz.reasoning import (
    ChairCluster,
    TrackedTable,
    cluster_chairs,
    compute_regions,
    dedupe_chairs,
    filter_tabletops,
    initial_region,
    run_reasoning,
    track_tables,
)
from hcviz.reasoning._geom import take
from hcviz_testkit.reasoning_month import synthetic_month


def sq(cx: float, cy: float, w: float, d: float | None = None) -> np.ndarray:
    d = w if d is None else d
    return np.array(
        [
            [cx - w / 2, cy - d / 2],
            [cx + w / 2, cy - d / 2],
            [cx + w / 2, cy + d / 2],
            [cx - w / 2, cy + d / 2],
        ]
    )


def top(
    poly: np.ndarray,
    *,
    t: float = 0.0,
    z: float = 0.73,
    angle: float = 1.0,
    area: float | None = None,
    sweep: int = 0,
) -> Observation:
    p = np.asarray(poly, float)
    a = Polygon(p).area if area is None else area
    c = p.mean(axis=0)
    return Observation(
        "tabletop", sweep, "wp", t, c[0], c[1], z, 1.0, p, area=a, angle_deg=angle, n_points=500
    )


def chair(
    x: float, y: float, *, sweep: int = 0, score: float = 0.9, t: float = 0.0, size: float = 0.5
) -> Observation:
    return Observation("chair", sweep, "wp", t, x, y, 0.45, score, sq(x, y, size), area=size * size)


def batch(obs: list[Observation]) -> ObservationBatch:
    return ObservationBatch.from_observations(obs)


# ---------------------------------------------------------------- table rules


def test_filter_tabletops_applies_each_rule_inclusively() -> None:
    rules = TableRules()
    obs = [
        top(sq(0, 0, 1)),  # 0 ok
        top(sq(0, 0, 1), angle=17.0),  # 1 ok (boundary)
        top(sq(0, 0, 1), angle=17.5),  # 2 too tilted
        top(sq(0, 0, 1), z=0.59),  # 3 too low
        top(sq(0, 0, 1), z=0.6),  # 4 ok (boundary)
        top(sq(0, 0, 1), z=1.1),  # 5 ok (boundary)
        top(sq(0, 0, 1), z=1.11),  # 6 too high
        top(sq(0, 0, 0.5)),  # 7 too small (0.25 m²)
        top(sq(0, 0, 1), area=0.3),  # 8 ok (boundary)
        chair(0, 0),  # 9 other kind
    ]
    kept = filter_tabletops(batch(obs), rules)
    assert kept.id.tolist() == [0, 1, 4, 5, 8]
    assert np.allclose(kept.polygon(2), obs[4].polygon)
    loose = filter_tabletops(
        batch(obs), TableRules(max_normal_angle_deg=20, min_height=0.0, max_height=2, min_area=0.1)
    )
    assert loose.id.tolist() == [0, 1, 2, 3, 4, 5, 6, 7, 8]


def test_take_matches_select() -> None:
    b = synthetic_month(sweeps=20)
    idx = np.array([5, 1, 7, 7, 30])
    a, s = take(b, idx), b.select(idx)
    assert np.array_equal(a.poly_coords, s.poly_coords) and np.array_equal(a.poly_offsets, s.poly_offsets)
    assert np.array_equal(a.id, s.id)


# ---------------------------------------------------------------- chairs


def test_dedupe_keeps_best_of_close_chairs_in_one_sweep_only() -> None:
    obs = [
        chair(0.0, 0.0, sweep=1, score=0.6),
        chair(0.3, 0.0, sweep=1, score=0.9),  # duplicate of 0, better: kept
        chair(1.0, 0.0, sweep=1, score=0.5),  # 0.7 from the kept one: kept
        chair(0.1, 0.0, sweep=2, score=0.4),  # another sweep: kept
        chair(5.0, 5.0, sweep=1, score=0.8),
        chair(5.0, 5.49, sweep=1, score=0.7),  # 0.49 < 0.5: duplicate
        chair(9.0, 9.0, sweep=1, score=0.8),
        chair(9.0, 9.5, sweep=1, score=0.7),  # exactly tau_d: not "closer than", kept
    ]
    out = dedupe_chairs(batch(obs), 0.5)
    assert sorted(out.id.tolist()) == [1, 2, 3, 4, 6, 7]


def test_dedupe_is_greedy_by_score() -> None:
    # A(0.9) - B(0.8) - C(0.7), 0.4 apart: B is suppressed by A, so C survives
    obs = [chair(0.8, 0, score=0.7), chair(0.0, 0, score=0.9), chair(0.4, 0, score=0.8)]
    out = dedupe_chairs(batch(obs), 0.5)
    assert sorted(out.id.tolist()) == [0, 1]


def test_dbscan_two_groups_and_noise() -> None:
    rng = np.random.default_rng(1)
    a = [chair(*(np.array([1.0, 1.0]) + rng.normal(0, 0.1, 2)), sweep=i) for i in range(6)]
    b = [chair(*(np.array([5.0, 2.0]) + rng.normal(0, 0.1, 2)), sweep=i) for i in range(4)]
    noise = [chair(10.0, 10.0, sweep=0)]
    chairs = batch(a + noise + b)
    clusters = cluster_chairs(chairs, ReasoningParams())
    assert len(clusters) == 2
    by_size = sorted(clusters, key=lambda c: -c.n)
    assert by_size[0].n == 6 and sorted(by_size[0].members.tolist()) == list(range(6))
    assert by_size[1].n == 4 and sorted(by_size[1].members.tolist()) == [7, 8, 9, 10]
    assert np.allclose(by_size[0].centroid, chairs.xyz[:6, :2].mean(axis=0))
    # aggregate footprint: convex hull of the member footprints
    hull = shapely.union_all([Polygon(chairs.polygon(i)) for i in range(6)]).convex_hull
    assert by_size[0].footprint.symmetric_difference(hull).area < 1e-9
    assert all(not c.footprint.contains(shapely.Point(10, 10)) for c in clusters)


def test_dbscan_min_samples_and_eps() -> None:
    chairs = batch([chair(0, 0), chair(0.55, 0), chair(3, 0), chair(3.65, 0)])
    assert len(cluster_chairs(chairs, ReasoningParams())) == 1  # 0.65 > eps = 0.6
    assert len(cluster_chairs(chairs, ReasoningParams(dbscan_eps=0.7))) == 2
    assert len(cluster_chairs(chairs, ReasoningParams(dbscan_min_samples=3))) == 0


def test_cluster_of_points_without_footprint_gets_a_polygon() -> None:
    obs = [
        Observation("chair", 0, "wp", 0, 1.0, 1.0, 0.4, 0.9, np.zeros((0, 2))),
        Observation("chair", 1, "wp", 0, 1.2, 1.0, 0.4, 0.9, np.zeros((0, 2))),
    ]
    warnings: list[str] = []
    cl = cluster_chairs(batch(obs), ReasoningParams(), warnings=warnings)
    assert len(cl) == 1 and isinstance(cl[0].footprint, Polygon) and cl[0].footprint.area > 0
    assert warnings and "degenerate" in warnings[0]


# ---------------------------------------------------------------- table tracking


def test_overlapping_observations_merge_separate_do_not() -> None:
    obs = [top(sq(0, 0, 1.0), t=0, z=0.72), top(sq(0.2, 0.1, 1.0), t=1, z=0.74), top(sq(3, 0, 1.0), t=2)]
    tables = track_tables(batch(obs))
    assert len(tables) == 2
    t0 = tables[0]
    assert t0.members.tolist() == [0, 1] and t0.n_obs == 2
    assert t0.height == pytest.approx(0.73)
    union_hull = shapely.union_all([Polygon(sq(0, 0, 1)), Polygon(sq(0.2, 0.1, 1))]).convex_hull
    assert t0.polygon.symmetric_difference(union_hull).area < 1e-9
    assert (t0.first_seen, t0.last_seen) == (0, 1)
    assert tables[1].members.tolist() == [2]


def test_merge_when_table_centroid_inside_a_big_observation() -> None:
    # the small observation's centroid is inside the big one, and the reverse case
    small, big = sq(0, 0, 0.6), sq(0.8, 0, 2.4, 1.0)
    assert len(track_tables(batch([top(small, t=0), top(big, t=1)]))) == 1
    assert len(track_tables(batch([top(big, t=0), top(small, t=1)]))) == 1


def test_chained_merge_bridges_two_tables() -> None:
    a = top(box(0, 0, 1, 1).exterior.coords[:-1], t=0)
    c = top(box(2, 0, 3, 1).exterior.coords[:-1], t=1)
    b = top(box(0.4, 0, 2.6, 1).exterior.coords[:-1], t=2)  # contains both centroids
    assert len(track_tables(batch([a, c]))) == 2
    tables = track_tables(batch([a, c, b]))
    assert len(tables) == 1 and tables[0].n_obs == 3
    assert tables[0].polygon.bounds == pytest.approx((0, 0, 3, 1))


def test_merge_recheck_after_growth() -> None:
    # C's centroid lies in neither A nor B, only in the hull of A ∪ B: it joins once B has merged
    a = top(box(0, 0, 1, 1).exterior.coords[:-1], t=0)
    c = top(box(1.05, 0.15, 1.15, 0.25).exterior.coords[:-1], t=1, area=0.5)
    b = top(box(0.4, 0.4, 1.4, 1.4).exterior.coords[:-1], t=2)
    assert len(track_tables(batch([a, c]))) == 2
    tables = track_tables(batch([a, c, b]))
    assert len(tables) == 1 and tables[0].members.tolist() == [0, 1, 2]


def _sequential_reference(tops: ObservationBatch) -> list[set[int]]:
    """The literal rule, one observation at a time in time order, re-checking tracks after merges."""
    tracks: list[tuple[Polygon, set[int]]] = []

    def rule(p: Polygon, q: Polygon) -> bool:
        return p.intersects(q.centroid) or q.intersects(p.centroid)

    for i in np.argsort(tops.t, kind="stable"):
        poly = Polygon(tops.polygon(i))
        hit = [k for k, (tp, _) in enumerate(tracks) if rule(tp, poly)]
        if not hit:
            tracks.append((poly, {int(i)}))
            continue
        members = {int(i)}.union(*(tracks[k][1] for k in hit))
        merged = shapely.union_all([poly, *(tracks[k][0] for k in hit)]).convex_hull
        tracks = [tr for k, tr in enumerate(tracks) if k not in hit] + [(merged, members)]
        changed = True
        while changed:
            changed = False
            for x in range(len(tracks)):
                for y in range(x + 1, len(tracks)):
                    if rule(tracks[x][0], tracks[y][0]):
                        m = (
                            shapely.union_all([tracks[x][0], tracks[y][0]]).convex_hull,
                            tracks[x][1] | tracks[y][1],
                        )
                        tracks = [tr for k, tr in enumerate(tracks) if k not in (x, y)] + [m]
                        changed = True
                        break
                if changed:
                    break
    return [tr[1] for tr in tracks]


def test_tracking_agrees_with_the_literal_sequential_rule() -> None:
    tops = filter_tabletops(synthetic_month(sweeps=60, seed=3), TableRules())
    ours = sorted(sorted(t.members.tolist()) for t in track_tables(tops))
    ref = sorted(sorted(s) for s in _sequential_reference(tops))
    assert ours == ref


def test_tracking_ignores_order_of_equal_data() -> None:
    tops = filter_tabletops(synthetic_month(sweeps=40, seed=5), TableRules())
    rng = np.random.default_rng(0)
    shuffled = take(tops, np.arange(len(tops)))
    shuffled.t = rng.permutation(tops.t)
    a = sorted(len(t.members) for t in track_tables(tops))
    b = sorted(len(t.members) for t in track_tables(shuffled))
    assert a == b


def test_degenerate_tabletop_polygons_are_skipped() -> None:
    collinear = top(np.array([[0, 0], [1, 0], [2, 0]]), area=0.5)
    two = top(np.array([[0, 0], [1, 1]]), area=0.5)
    good = top(sq(5, 5, 1))
    warnings: list[str] = []
    tables = track_tables(batch([collinear, two, good]), warnings=warnings)
    assert len(tables) == 1 and tables[0].members.tolist() == [2]
    assert warnings == ["2 tabletop observation(s) with a degenerate polygon skipped"]
    assert track_tables(batch([collinear])) == []
    assert track_tables(ObservationBatch.empty()) == []


# ---------------------------------------------------------------- regions


def test_tau_e_scale_reading() -> None:
    square = box(0, 0, 2, 2)
    r = initial_region(square, 0.1, "scale")
    assert r.area == pytest.approx(4 * 1.1**2)
    assert r.centroid.equals_exact(square.centroid, 1e-12)
    assert r.bounds == pytest.approx((-0.1, -0.1, 2.1, 2.1))


def test_tau_e_buffer_reading() -> None:
    square = box(0, 0, 2, 2)
    r = initial_region(square, 0.1, "buffer")
    assert r.bounds == pytest.approx((-0.1, -0.1, 2.1, 2.1))
    assert r.area == pytest.approx(4 + 4 * 2 * 0.1 + np.pi * 0.01, rel=1e-3)
    assert r.equals(r.convex_hull)
    with pytest.raises(ValueError, match="tau_e mode"):
        initial_region(square, 0.1, "grow")  # type: ignore[arg-type]


def test_initial_region_of_degenerate_footprint_is_a_polygon() -> None:
    r = initial_region(LineString([(0, 0), (1, 0)]), 0.1, "scale")
    assert isinstance(r, Polygon) and r.area > 0
    r = initial_region(Polygon([(0, 0), (1, 0), (2, 0)]), 0.1, "buffer")
    assert isinstance(r, Polygon) and r.area > 0


def _table(i: int, poly: Polygon) -> TrackedTable:
    return TrackedTable(id=i, polygon=poly, height=0.73, n_obs=1, first_seen=0, last_seen=0, members=(i,))


def _cluster(i: int, cx: float, cy: float, size: float = 0.5) -> ChairCluster:
    fp = box(cx - size / 2, cy - size / 2, cx + size / 2, cy + size / 2)
    return ChairCluster(id=i, centroid=(cx, cy), footprint=fp, members=np.array([i]), n=1)


@pytest.mark.parametrize(("gap", "expanded"), [(0.99, True), (1.0, True), (1.01, False)])
def test_tau_p_just_inside_and_outside(gap: float, expanded: bool) -> None:
    params = ReasoningParams()  # tau_e 0.1 scale, tau_p 1.0
    table = _table(0, box(0, 0, 1, 1))  # initial region [-0.05, 1.05]²
    # chair initial region half-size 0.25 * 1.1 = 0.275; its left edge at 1.05 + gap
    cx = 1.05 + gap + 0.275
    regions = compute_regions([table], [_cluster(0, cx, 0.5)], params)
    assert len(regions) == 1
    r = regions[0]
    assert r.expanded is expanded
    assert r.chair_clusters == ((0,) if expanded else ())
    if expanded:
        assert r.polygon.bounds[2] == pytest.approx(cx + 0.275)
        assert r.area == pytest.approx(r.polygon.area) and r.area > 1.1**2
    else:
        assert r.polygon.area == pytest.approx(1.1**2)


def test_chair_region_expands_every_table_in_reach_or_only_the_nearest() -> None:
    params = ReasoningParams()
    tables = [_table(0, box(0, 0, 1, 1)), _table(1, box(3, 0, 4, 1))]
    clusters = [_cluster(0, 2.2, 0.5)]  # nearer table 1
    all_ = compute_regions(tables, clusters, params)
    assert [r.expanded for r in all_] == [True, True]
    nearest = compute_regions(tables, clusters, params, association="nearest")
    assert [r.expanded for r in nearest] == [False, True]
    assert nearest[1].chair_clusters == (0,)


def test_final_regions_are_table_regions_only() -> None:
    params = ReasoningParams()
    regions = compute_regions(
        [_table(0, box(0, 0, 1, 1))], [_cluster(0, 1.5, 0.5), _cluster(1, 20, 20)], params
    )
    assert len(regions) == 1 and regions[0].chair_clusters == (0,)
    assert not regions[0].polygon.intersects(box(19, 19, 21, 21))
    assert compute_regions([], [_cluster(0, 1, 1)], params) == []


# ---------------------------------------------------------------- the whole algorithm


def test_run_reasoning_empty_window_and_empty_batch() -> None:
    p = Params()
    r = run_reasoning(ObservationBatch.empty(), p)
    assert r.regions == [] and r.tables == [] and r.clusters == []
    assert r.counts["regions"] == 0 and r.counts["chair_detections"] == 0
    b = synthetic_month(sweeps=10)
    r = run_reasoning(b, p, t0=0.0, t1=1.0)  # before the data
    assert r.counts["tabletop_candidates"] == 0 and r.regions == []
    assert reasoning_to_geojson(r) == {
        "type": "FeatureCollection",
        "features": [],
        "hcviz": {"frame": "map", "units": "m", "kind": "regions"},
    }


def test_run_reasoning_chairs_but_no_tables() -> None:
    obs = [chair(1, 1, sweep=i) for i in range(3)] + [chair(4, 4, sweep=i) for i in range(3)]
    r = run_reasoning(batch(obs), Params())
    assert len(r.clusters) == 2 and r.regions == [] and r.counts["initial_regions"] == 2
    assert any("no table" in w for w in r.warnings)


def test_run_reasoning_end_to_end_on_constructed_office() -> None:
    obs = []
    for s in range(4):
        obs.append(top(sq(0, 0, 1.6, 0.8) + 0.01 * s, t=s, sweep=s))
        obs.append(top(sq(6, 0, 1.2, 0.8), t=s, sweep=s))
        obs.append(top(sq(3, 3, 2.0, 2.0), t=s, sweep=s, z=0.02))  # floor: rejected
        obs.append(chair(0, -0.9, sweep=s, t=s))
        obs.append(chair(0.1, -0.9, sweep=s, t=s, score=0.5))  # duplicate in the sweep
    r = run_reasoning(batch(obs), Params())
    c = r.counts
    assert c["tabletop_candidates"] == 12 and c["tabletop_observations"] == 8 and c["tabletops"] == 2
    assert c["chair_detections_raw"] == 8 and c["chair_detections"] == 4 and c["chair_clusters"] == 1
    assert c["expanded_regions"] == 1 and c["regions"] == 2 and c["initial_regions"] == 3
    assert r.regions[0].expanded and r.regions[0].chair_clusters == (0,)
    # the window keeps the first two sweeps only
    w = run_reasoning(batch(obs), Params(), t0=0, t1=1)
    assert w.counts["tabletop_observations"] == 4 and w.tables[0].n_obs == 2
    fc = reasoning_to_geojson(r)
    assert len(fc["features"]) == 2
    f0 = fc["features"][0]
    ring = f0["geometry"]["coordinates"][0]
    assert f0["geometry"]["type"] == "Polygon" and ring[0] == ring[-1]
    assert Polygon(ring).exterior.is_ccw
    assert set(f0["properties"]) == {
        "id", "source_table", "chair_clusters", "area", "expanded", "height",
        "label", "label_confidence", "label_evidence",
    }  # fmt: skip
    assert f0["properties"]["height"] == pytest.approx(0.73)
    json.dumps(fc)  # plain JSON types only
    from hcviz.analysis import parse_regions

    back = parse_regions(fc)
    assert [i for i, _ in back] == ["0", "1"]
    assert back[0][1].symmetric_difference(r.regions[0].polygon).area < 1e-9


def test_run_reasoning_synthetic_month_finds_the_tables() -> None:
    r = run_reasoning(synthetic_month(sweeps=200, seed=2), Params())
    assert r.counts["tabletops"] == 16  # 15 tables + the safebox
    assert 15 <= r.counts["chair_clusters"] <= 20
    assert r.counts["expanded_regions"] >= 12
    assert all(isinstance(reg.polygon, Polygon) and reg.polygon.is_valid for reg in r.regions)


def test_chairs_without_finite_position_are_ignored() -> None:
    obs = [chair(1, 1, sweep=0), chair(1.1, 1, sweep=1), chair(float("nan"), 1, sweep=2)]
    d = dedupe_chairs(batch(obs), 0.5)
    assert d.id.tolist() == [0, 1]
    warnings: list[str] = []
    cl = cluster_chairs(batch(obs), ReasoningParams(), warnings=warnings)
    assert len(cl) == 1 and cl[0].n == 2 and warnings
