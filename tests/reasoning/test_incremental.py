"""Incremental reasoning (hcviz.reasoning.incremental) equals the full computation, move by move."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st
from sklearn.cluster import DBSCAN

from hcviz.analysis.analyser import Analyser
from hcviz.observations import ObservationBatch
from hcviz.params import Params, ReasoningParams, TableRules
from hcviz.reasoning import run_reasoning
from hcviz.reasoning.incremental import ChairClustering, TableTracking, forest_labels, spanning_forest
from hcviz.reasoning.tables import TableRows, filter_tabletops, track_rows, track_tables
from hcviz.reasoning.track_groups import track_groups
from hcviz_testkit.reasoning_month import synthetic_month


class BatchStore:
    """A batch as the analyser's store, in memory (every sweep done, no coverage)."""

    def __init__(self, batch: ObservationBatch) -> None:
        self.batch = batch

    def done_sweep_ids(self, params_hash: str) -> set[int]:
        return set(np.unique(self.batch.sweep_id).tolist())

    def query(self, kind=None, *, sweep_ids):
        return self.batch.select(np.isin(self.batch.sweep_id, np.asarray(list(sweep_ids))))

    def coverage(self, sweep_ids=None):
        return np.zeros((0, 2), np.int32), 0.1

    def meta(self, ids):
        return [{} for _ in range(len(ids))]


@pytest.fixture(scope="module")
def month() -> ObservationBatch:
    return synthetic_month(sweeps=120, seed=3)


def assert_same_result(a, b) -> None:
    """Two reasoning results are the same: counts, warnings, tables, clusters, regions (exact)."""
    assert a.counts == b.counts
    assert list(a.warnings) == list(b.warnings)
    assert len(a.tabletops) == len(b.tabletops) and np.array_equal(a.tabletops.id, b.tabletops.id)
    assert np.array_equal(a.chairs.id, b.chairs.id)
    assert [(t.id, t.members.tolist(), t.height, t.n_obs, t.first_seen, t.last_seen) for t in a.tables] == [
        (t.id, t.members.tolist(), t.height, t.n_obs, t.first_seen, t.last_seen) for t in b.tables
    ]
    assert [t.polygon.wkb for t in a.tables] == [t.polygon.wkb for t in b.tables]
    assert [(c.id, c.centroid, c.n, c.members.tolist(), c.footprint.wkb) for c in a.clusters] == [
        (c.id, c.centroid, c.n, c.members.tolist(), c.footprint.wkb) for c in b.clusters
    ]
    assert [
        (r.id, r.source_table, r.chair_clusters, r.expanded, r.area, r.polygon.wkb) for r in a.regions
    ] == [(r.id, r.source_table, r.chair_clusters, r.expanded, r.area, r.polygon.wkb) for r in b.regions]
    assert [p.wkb for p in a.table_regions_initial] == [p.wkb for p in b.table_regions_initial]
    assert [p.wkb for p in a.chair_regions_initial] == [p.wkb for p in b.chair_regions_initial]


# -------------------------------------------------------------------- DBSCAN from the forest

coord = st.one_of(
    st.floats(-5, 5, allow_nan=False, width=64),
    st.integers(-20, 20).map(lambda k: k * 0.1),  # a lattice: distances exactly at ε
)


@settings(max_examples=150, deadline=None)
@given(
    pts=st.lists(st.tuples(coord, coord), min_size=0, max_size=60),
    eps=st.one_of(st.floats(0.01, 3.0), st.sampled_from([0.1, 0.2, 0.3, 0.5, 0.6])),
    min_samples=st.sampled_from([1, 2]),
    line=st.booleans(),
)
@example(  # found in CI: two points 1e-245 apart, which Qhull's triangulation left unjoined
    pts=[(0.0, 0.0), (0.0, 1.0), (0.0, 1.0723732657314035e-245), (-1.0, 0.0)],
    eps=0.5,
    min_samples=1,
    line=False,
)
def test_forest_labels_equal_sklearn_dbscan(pts, eps: float, min_samples: int, line: bool) -> None:
    xy = np.array(pts, float).reshape(-1, 2)
    if line:  # collinear input: no triangulation
        xy[:, 1] = 0.5 * xy[:, 0]
    i, j, w = spanning_forest(xy)
    got = forest_labels(len(xy), i, j, w, eps, min_samples)
    want = (
        DBSCAN(eps=eps, min_samples=min_samples, algorithm="ball_tree").fit(xy).labels_
        if len(xy)
        else np.zeros(0, int)
    )
    assert got.tolist() == want.tolist()


def test_forest_with_duplicates_and_three_samples_falls_back(month: ObservationBatch) -> None:
    from hcviz.reasoning.chairs import cluster_chairs, dedupe_chairs

    chairs = dedupe_chairs(month.select(month.kind == "chair"), 0.5)
    doubled = chairs.select(np.concatenate([np.arange(len(chairs)), np.arange(0, len(chairs), 7)]))
    cc = ChairClustering(doubled)
    for eps, m in [(0.6, 2), (0.3, 1), (0.6, 3), (0.9, 2), (0.6, 2)]:
        rp = ReasoningParams(dbscan_eps=eps, dbscan_min_samples=m)
        a, b = cc.clusters(rp), cluster_chairs(doubled, rp)
        assert [(c.id, c.members.tolist(), c.centroid, c.footprint.wkb) for c in a] == [
            (c.id, c.members.tolist(), c.centroid, c.footprint.wkb) for c in b
        ]


# -------------------------------------------------------------------- tables


rules = st.builds(
    TableRules,
    max_normal_angle_deg=st.sampled_from([10.0, 15.0, 17.0, 19.0, 22.0, 30.0]),
    min_height=st.sampled_from([0.4, 0.6, 0.7]),
    max_height=st.sampled_from([0.8, 0.92, 1.1, 2.0]),
    min_area=st.sampled_from([0.1, 0.2, 0.25, 0.3, 0.31, 0.35, 0.6]),
)


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(moves=st.lists(rules, min_size=1, max_size=6), compact=st.booleans())
def test_table_tracking_equals_full_tracking(
    month: ObservationBatch, moves: list[TableRules], compact: bool
) -> None:
    cand = month.select(month.kind == "tabletop")
    tracking = TableTracking(cand)
    if compact:  # component ids renumbered after every move (else kept, new ones appended)
        tracking.compact_slack = -(10**6)
    for r in [TableRules(), *moves]:
        tops, tables, warn = tracking.update(r)
        want_tops = filter_tabletops(cand, r)
        want_warn: list[str] = []
        want = track_tables(want_tops, warnings=want_warn)
        assert np.array_equal(tops.id, want_tops.id) and np.array_equal(
            tops.poly_coords, want_tops.poly_coords
        )
        assert warn == want_warn
        assert [(t.id, t.members.tolist(), t.height, t.polygon.wkb) for t in tables] == [
            (t.id, t.members.tolist(), t.height, t.polygon.wkb) for t in want
        ]


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    how=st.sampled_from(["by table", "tables in pairs", "random"]),
    n_groups=st.integers(1, 5),
    seed=st.integers(0, 2**16),
    min_area=st.sampled_from([0.1, 0.3, 0.45]),
)
def test_tracking_groups_side_by_side_equals_tracking_them_together(
    month: ObservationBatch, how: str, n_groups: int, seed: int, min_area: float
) -> None:
    cand = month.select(month.kind == "tabletop")
    table_rows = TableRows.of(cand)
    rows = np.flatnonzero(TableTracking(cand).accepted(TableRules(min_area=min_area)) & table_rows.ok)
    want = track_rows(table_rows, rows)
    rng = np.random.default_rng(seed)
    table_of = np.zeros(len(cand), np.int64)
    for i, t in enumerate(want):
        table_of[t.members] = i
    if how == "random":  # groups that meet: tracked together after all
        group = rng.integers(0, n_groups, len(rows))
    else:  # each table's rows (or two tables') one group, in a shuffled order of rows
        group = table_of[rows] // (2 if how == "tables in pairs" else 1)
    o = rng.permutation(len(rows))  # rows in any order (ties in time keep it, in both)
    got = track_groups(table_rows, rows[o], group[o])
    assert [(t.members.tolist(), t.height, t.first_seen, t.last_seen, t.polygon.wkb) for t in got] == [
        (t.members.tolist(), t.height, t.first_seen, t.last_seen, t.polygon.wkb)
        for t in track_rows(table_rows, rows[o])
    ]
    tables = track_tables(cand.select(rows))
    assert [t.members.tolist() for t in tables] == [np.searchsorted(rows, t.members).tolist() for t in want]


@pytest.mark.parametrize("compact", [False, True])
def test_a_long_walk_of_small_rule_moves_equals_full_tracking(month: ObservationBatch, compact: bool) -> None:
    """The slider walked up and down in app steps: kept components, new ones, their ids."""
    cand = month.select(month.kind == "tabletop")
    tracking = TableTracking(cand)
    if compact:
        tracking.compact_slack = -(10**6)
    walk = [0, 1, 2, 3, 2, 1, 0, -1, -2, -3, -4, -3, -1, 0, 2, 5, 1, -2, 0]
    for k, step in enumerate(walk):
        r = TableRules(min_area=round(0.3 + 0.05 * step, 6), max_normal_angle_deg=17.0 if k < 12 else 21.0)
        tops, tables, _ = tracking.update(r)
        want = track_tables(filter_tabletops(cand, r))
        assert [
            (t.id, t.members.tolist(), t.height, t.first_seen, t.last_seen, t.polygon.wkb) for t in tables
        ] == [(t.id, t.members.tolist(), t.height, t.first_seen, t.last_seen, t.polygon.wkb) for t in want]
        assert 0 <= tracking.retracked <= len(cand)


def test_a_small_rule_move_retracks_only_part(month: ObservationBatch) -> None:
    tracking = TableTracking(month.select(month.kind == "tabletop"))
    _, tables, _ = tracking.update(TableRules())
    everything = tracking.retracked
    tracking.update(TableRules(min_area=0.34))
    assert 0 < tracking.retracked < everything


# -------------------------------------------------------------------- the analyser, slider by slider


def _move(p: Params, which: str, value: float) -> Params:
    section, name = which.split(".")
    return dataclasses.replace(p, **{section: dataclasses.replace(getattr(p, section), **{name: value})})


slider = st.one_of(
    st.tuples(st.just("reasoning.tau_e"), st.sampled_from([0.0, 0.05, 0.1, 0.2, 0.5])),
    st.tuples(st.just("reasoning.tau_p"), st.sampled_from([0.0, 0.3, 0.5, 1.0, 1.2, 2.5])),
    st.tuples(st.just("reasoning.dbscan_eps"), st.sampled_from([0.1, 0.3, 0.55, 0.6, 0.8, 1.5])),
    st.tuples(st.just("reasoning.dbscan_min_samples"), st.sampled_from([1, 2, 3])),
    st.tuples(st.just("reasoning.tau_d"), st.sampled_from([0.0, 0.3, 0.5])),
    st.tuples(st.just("reasoning.tau_e_mode"), st.sampled_from(["scale", "buffer"])),
    st.tuples(st.just("reasoning.association"), st.sampled_from(["all", "nearest"])),
    st.tuples(st.just("table_rules.min_area"), st.sampled_from([0.2, 0.3, 0.33, 0.5])),
    st.tuples(st.just("table_rules.max_normal_angle_deg"), st.sampled_from([12.0, 17.0, 20.0])),
    st.tuples(st.just("table_rules.max_height"), st.sampled_from([0.85, 1.1])),
)


@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(moves=st.lists(slider, min_size=1, max_size=8))
def test_incremental_analyser_equals_full_recompute(month: ObservationBatch, moves) -> None:
    inc = Analyser(BatchStore(month))
    full = Analyser(BatchStore(month), incremental=False)
    p = Params()
    ids = np.unique(month.sweep_id).tolist()
    for which, value in [("reasoning.tau_p", 1.0), *moves]:
        p = _move(p, which, value)
        a, b = inc.analyse(p, ids), full.analyse(p, ids)
        assert_same_result(a.reasoning, b.reasoning)
        assert a.summary == b.summary
    assert_same_result(inc.analyse(p, ids).reasoning, run_reasoning(month, p))


# -------------------------------------------------------------------- pieces the moves reuse


def _reference_scale(geoms: np.ndarray, factor: float) -> list[bytes]:
    """Each geometry's coordinates set to ``c + (xy - c) * factor`` on a copy (c: its centroid)."""
    import shapely

    out = []
    for g in geoms:
        c = shapely.get_coordinates(shapely.centroid(g))
        xy = shapely.get_coordinates(g)
        out.append(shapely.set_coordinates(shapely.transform(g, lambda x: x), c + (xy - c) * factor).wkb)
    return out


@settings(max_examples=60, deadline=None)
@given(
    rings=st.lists(st.lists(st.tuples(coord, coord), min_size=3, max_size=12), min_size=1, max_size=8),
    factor=st.sampled_from([1.0, 1.05, 1.1, 1.5, 3.0]),
    odd=st.sampled_from([None, "line", "hole", "empty"]),
)
def test_scale_about_centroids_equals_setting_the_scaled_coordinates(rings, factor: float, odd) -> None:
    import shapely

    from hcviz.reasoning._geom import scale_about_centroids

    geoms = [shapely.convex_hull(shapely.multipoints(np.array(r, float))) for r in rings]
    geoms = [g for g in geoms if isinstance(g, shapely.Polygon) and g.area > 0]
    if odd == "line":  # anything but plain polygons takes the general path
        geoms.append(shapely.LineString([(0, 0), (1, 2)]))
    elif odd == "hole":
        geoms.append(shapely.box(0, 0, 4, 4).difference(shapely.box(1, 1, 2, 2)))
    elif odd == "empty":
        geoms.append(shapely.Polygon())
    arr = np.array(geoms, dtype=object)
    if odd == "empty":  # an empty geometry has no centroid to scale about: the caller's NaN
        cen = shapely.get_coordinates(shapely.centroid(arr[:-1]))
        got = scale_about_centroids(arr[:-1], factor, cen)
        assert [g.wkb for g in got] == _reference_scale(arr[:-1], factor)
        return
    got = scale_about_centroids(arr, factor)
    assert [g.wkb for g in got] == _reference_scale(arr, factor)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(eps=st.lists(st.sampled_from([0.1, 0.3, 0.45, 0.55, 0.6, 0.65, 0.8, 1.5]), min_size=2, max_size=5))
def test_clusters_rebuilt_in_part_equal_clusters_built_whole(month: ObservationBatch, eps) -> None:
    from hcviz.reasoning.chairs import clusters_from_labels, dedupe_chairs

    chairs = dedupe_chairs(month.select(month.kind == "chair"), 0.3)
    cc = ChairClustering(chairs)
    for e in eps:
        rp = ReasoningParams(dbscan_eps=e)
        got = cc.clusters(rp)  # reuses the clusters of the previous ε whose members stayed
        want, _ = clusters_from_labels(cc.chairs, cc.labels(rp))
        assert [(c.id, c.members.tolist(), c.centroid, c.n, c.footprint.wkb) for c in got] == [
            (c.id, c.members.tolist(), c.centroid, c.n, c.footprint.wkb) for c in want
        ]


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    moves=st.lists(
        st.tuples(st.sampled_from([0.3, 0.55, 0.6, 0.9]), st.sampled_from([0.2, 0.3, 0.35, 0.5])),
        min_size=1,
        max_size=5,
    ),
    tau_e=st.sampled_from([0.0, 0.1, 0.2]),
)
def test_region_builder_reuse_across_cluster_and_table_moves(month: ObservationBatch, moves, tau_e) -> None:
    from hcviz.reasoning.chairs import dedupe_chairs
    from hcviz.reasoning.incremental import RegionBuilder
    from hcviz.reasoning.regions import regions_and_initial

    cc = ChairClustering(dedupe_chairs(month.select(month.kind == "chair"), 0.3))
    tt = TableTracking(month.select(month.kind == "tabletop"))
    builder = RegionBuilder()
    for eps, area in [(0.6, 0.3), *moves]:  # one τe: regions reused when their initial regions stay
        rp = ReasoningParams(dbscan_eps=eps, tau_e=tau_e)
        clusters = cc.clusters(rp)
        _, tables, _ = tt.update(TableRules(min_area=area))
        got = builder.regions(tables, clusters, rp, "all")
        want = regions_and_initial(tables, clusters, rp, "all")
        for g, w in zip(got[:2], want[:2]):
            assert [p.wkb for p in g] == [p.wkb for p in w]
        assert [
            (r.id, r.source_table, r.chair_clusters, r.expanded, r.area, r.polygon.wkb) for r in got[2]
        ] == [(r.id, r.source_table, r.chair_clusters, r.expanded, r.area, r.polygon.wkb) for r in want[2]]
