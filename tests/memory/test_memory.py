"""The memory store: round trips, query correctness against brute force, replace/invalidate,
reference regions, coverage, refusing files that are not (or not yet) hcviz stores."""

from __future__ import annotations

import sqlite3
from pathlib import Path

import numpy as np
import pytest
import shapely

from hcviz.errors import GeoJSONError, StoreError
from hcviz.memory import (
    SCHEMA_VERSION,
    SQLiteStore,
    Store,
    SweepRecord,
    lattice_cells,
    open_store,
    unique_cells,
)
from hcviz.memory import sqlite as sq
from hcviz.observations import Observation
from hcviz_testkit.memory_data import T0, synthetic_sweep

# ---------------------------------------------------------------------- helpers


def _obs(sid: int, wp: str, kind: str, t: float, x: float, y: float, poly, **kw) -> Observation:
    return Observation(
        kind=kind,
        sweep_id=sid,
        waypoint=wp,
        t=t,
        x=x,
        y=y,
        z=kw.pop("z", 0.5),
        score=kw.pop("score", 0.9),
        polygon=np.asarray(poly, dtype=np.float64).reshape(-1, 2),
        **kw,
    )


def _square(cx: float, cy: float, r: float) -> np.ndarray:
    return np.array([[cx - r, cy - r], [cx + r, cy - r], [cx + r, cy + r], [cx - r, cy + r]])


@pytest.fixture
def store(tmp_path: Path):
    s = SQLiteStore(tmp_path / "rec.hcdb")
    yield s
    s.close()


def _random_store(path: Path, n_sweeps: int = 30, seed: int = 3) -> tuple[SQLiteStore, list[Observation]]:
    """Random observations, including degenerate polygons (0, 1, 2 points) and far-away rows."""
    rng = np.random.default_rng(seed)
    s = SQLiteStore(path, index_tile=3.0)
    written: list[Observation] = []
    for sid in range(n_sweeps):
        wp = f"wp{sid % 4}"
        n = int(rng.integers(0, 60))
        obs = []
        for _ in range(n):
            kind = str(rng.choice(["tabletop", "chair", "person"]))
            x, y = rng.uniform(-5, 25), rng.uniform(-5, 15)
            k = int(rng.choice([0, 1, 2, 3, 4, 6, 8], p=[0.05, 0.05, 0.05, 0.2, 0.25, 0.2, 0.2]))
            ang = np.sort(rng.uniform(0, 2 * np.pi, k))
            r = rng.uniform(0.1, 1.5)
            poly = np.stack([x + r * np.cos(ang), y + r * np.sin(ang)], axis=1) + rng.normal(0, 0.2, 2)
            obs.append(
                _obs(
                    sid,
                    wp,
                    kind,
                    T0 + sid * 3600 + rng.uniform(0, 60),
                    x,
                    y,
                    poly,
                    n_points=int(rng.integers(0, 100)),
                    area=float(r),
                    angle_deg=float(rng.uniform(0, 30)),
                    meta={"i": len(obs)} if rng.random() < 0.5 else {},
                )
            )
        rec = SweepRecord(sid, wp, T0 + sid * 3600, T0 + sid * 3600 + 60, "h1", "done")
        s.write_sweep(rec, obs)
        written += obs
    return s, written


def _brute(
    full,
    *,
    kinds=None,
    t0=None,
    t1=None,
    bbox=None,
    polygon=None,
    waypoint=None,
    sweep_ids=None,
    where="intersects",
) -> set[int]:
    """The same filters as a plain loop over every row with shapely (the reference)."""
    out = set()
    box = None if bbox is None else shapely.box(*bbox)
    for i in range(len(full)):
        if kinds is not None and full.kind[i] not in kinds:
            continue
        if t0 is not None and full.t[i] < t0 or t1 is not None and full.t[i] > t1:
            continue
        if waypoint is not None and full.waypoint[i] != waypoint:
            continue
        if sweep_ids is not None and full.sweep_id[i] not in sweep_ids:
            continue
        p = full.polygon(i)
        if where == "centroid" or len(p) < 3:
            g = shapely.Point(full.xyz[i, 0], full.xyz[i, 1])
        else:
            g = shapely.Polygon(p)
        if box is not None and not box.intersects(g):
            continue
        if polygon is not None and not polygon.intersects(g):
            continue
        out.add(int(full.id[i]))
    return out


# ---------------------------------------------------------------------- round trip


def test_round_trip_columns_and_polygons(store: SQLiteStore) -> None:
    rec, obs, cells = synthetic_sweep(5, 70)
    store.write_sweep(rec, obs, cells)
    b = store.query()
    assert len(b) == 70 == store.count()
    assert isinstance(store, Store)
    # every written observation comes back exactly (order: by t, id)
    want = sorted(obs, key=lambda o: o.t)
    assert np.array_equal(b.t, [o.t for o in want])
    assert np.array_equal(b.xyz, [[o.x, o.y, o.z] for o in want])
    assert list(b.kind) == [o.kind for o in want]
    assert set(b.waypoint) == {rec.waypoint}
    assert np.array_equal(b.sweep_id, np.full(70, 5))
    assert np.array_equal(b.n_points, [o.n_points for o in want])
    for i, o in enumerate(want):
        assert np.array_equal(b.polygon(i), o.polygon)
    assert b.poly_coords.dtype == np.float64 and b.poly_offsets[-1] == len(b.poly_coords)
    assert store.meta(b.id) == [o.meta for o in want]
    assert store.count("chair") == sum(o.kind == "chair" for o in obs)
    assert store.count("sofa") == 0


def test_beside_and_open_store(tmp_path: Path) -> None:
    rec = tmp_path / "month.mcap"
    s = SQLiteStore.beside(rec)
    assert s.path == tmp_path / "month.hcdb"
    s.close()
    t = open_store(rec)
    assert isinstance(t, SQLiteStore) and t.path == tmp_path / "month.hcdb"
    t.close()
    with pytest.raises(StoreError, match="no memory store"):
        SQLiteStore(tmp_path / "missing.hcdb", readonly=True)
    with pytest.raises(StoreError, match="no memory store"):
        SQLiteStore(tmp_path / "missing.hcdb", create=False)


def test_file_is_marked_and_versioned(store: SQLiteStore) -> None:
    c = sqlite3.connect(store.path)
    assert c.execute("PRAGMA application_id").fetchone()[0] == sq.APPLICATION_ID
    assert c.execute("PRAGMA user_version").fetchone()[0] == SCHEMA_VERSION
    assert c.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    assert c.execute("SELECT value FROM meta WHERE key='format'").fetchone()[0] == "hcviz-store"
    c.close()


def test_bad_observations_are_refused_and_nothing_written(store: SQLiteStore) -> None:
    rec = SweepRecord(1, "wp", T0, T0 + 60, "h", "done")
    good = _obs(1, "wp", "chair", T0, 1, 1, _square(1, 1, 0.2))
    with pytest.raises(ValueError, match="non-finite"):
        store.write_sweep(rec, [good, _obs(1, "wp", "chair", T0, np.nan, 1, _square(1, 1, 0.2))])
    with pytest.raises(ValueError, match="observation 1 .*non-finite"):
        store.write_sweep(rec, [good, _obs(1, "wp", "chair", T0, 1, 1, [[0, 0], [np.inf, 0], [1, 1]])])
    with pytest.raises(ValueError, match="says sweep 2"):
        store.write_sweep(rec, [good, _obs(2, "wp", "chair", T0, 1, 1, _square(1, 1, 0.2))])
    with pytest.raises(ValueError, match="waypoint 'other'"):
        store.write_sweep(rec, [_obs(1, "other", "chair", T0, 1, 1, _square(1, 1, 0.2))])
    assert store.count() == 0 and store.sweeps() == []
    ro = SQLiteStore(store.path, readonly=True)
    with pytest.raises(StoreError, match="read-only"):
        ro.write_sweep(rec, [good])
    ro.close()


# ---------------------------------------------------------------------- query correctness


def test_query_matches_brute_force(tmp_path: Path) -> None:
    s, written = _random_store(tmp_path / "r.hcdb")
    full = s.query()
    assert len(full) == len(written) == s.count()
    # the unfiltered query is exactly what was written
    assert sorted(zip(full.t.tolist(), full.xyz[:, 0].tolist())) == sorted((o.t, o.x) for o in written)
    rng = np.random.default_rng(11)
    tq = lambda a, b: (T0 + a * 3600, T0 + b * 3600)  # noqa: E731
    cases: list[dict] = [
        {},
        {"kinds": ["chair"]},
        {"kinds": ["chair", "person"]},
        {"kinds": ["sofa"]},
        {"waypoint": "wp2"},
        {"waypoint": "nowhere"},
        {"sweep_ids": [3, 4, 17]},
        {"sweep_ids": []},
        {"sweep_ids": [3, 4, 17], "kinds": ["tabletop"]},
        {"waypoint": "wp1", "kinds": ["person"]},
    ]
    for _ in range(25):
        x0, y0 = rng.uniform(-6, 22), rng.uniform(-6, 12)
        bbox = (x0, y0, x0 + rng.uniform(0, 8), y0 + rng.uniform(0, 8))
        a = rng.uniform(-2, 30)
        t0, t1 = tq(a, a + rng.uniform(0, 10))
        c = {"bbox": bbox}
        if rng.random() < 0.6:
            c.update(t0=t0, t1=t1)
        if rng.random() < 0.5:
            c["kinds"] = ["chair"] if rng.random() < 0.5 else ["person", "tabletop"]
        if rng.random() < 0.2:
            c["waypoint"] = "wp3"
        cases.append(c)
        cases.append({"t0": t0, "t1": t1} | ({"kinds": ["chair"]} if rng.random() < 0.5 else {}))
        cases.append({"t0": t0} if rng.random() < 0.5 else {"t1": t1})
        poly = shapely.Point(rng.uniform(0, 20), rng.uniform(0, 10)).buffer(rng.uniform(0.5, 5), quad_segs=3)
        cases.append(
            {"polygon": poly, "sweep_ids": list(range(0, 30, 2))} if rng.random() < 0.3 else {"polygon": poly}
        )
        cases.append({"polygon": poly, "bbox": bbox})
    n_nonempty = 0
    for c in cases:
        for where in ("intersects", "centroid"):
            kw = {k: v for k, v in c.items() if k != "kinds"}
            got = s.query(c.get("kinds"), where=where, **kw)
            expect = _brute(full, where=where, **c)
            assert set(got.id.tolist()) == expect, (c, where)
            assert len(got.id) == len(expect)
            assert np.all(np.diff(got.t) >= 0)  # ordered by time
            n_nonempty += bool(expect)
            if len(got):  # the rows carry their own columns and polygons
                j = np.searchsorted(full.id, got.id, sorter=np.argsort(full.id))
                idx = np.argsort(full.id)[j]
                assert np.array_equal(full.xyz[idx], got.xyz)
                assert all(np.array_equal(full.polygon(int(a)), got.polygon(i)) for i, a in enumerate(idx))
    assert n_nonempty > len(cases) // 2  # the cases are not all trivially empty
    s.close()


def test_query_boundaries_are_closed(store: SQLiteStore) -> None:
    rec = SweepRecord(1, "wp", T0, T0 + 60, "h", "done")
    obs = [
        _obs(
            1, "wp", "chair", T0 + 10, 0.0, 0.0, _square(-1, 0, 0.5)
        ),  # polygon touches x = -0.5 from the left
        _obs(1, "wp", "chair", T0 + 20, 3.0, 3.0, _square(3, 3, 0.1)),
        _obs(1, "wp", "person", T0 + 30, 2.0, 1.0, []),  # no polygon: its point counts
    ]
    store.write_sweep(rec, obs)
    # a footprint touching the box edge counts (intersects); its centroid is outside the box
    assert len(store.query(bbox=(-0.5, -5, -0.2, 5))) == 1
    assert len(store.query(bbox=(-0.4, -5, -0.2, 5))) == 0
    assert len(store.query(bbox=(-0.5, -5, -0.2, 5), where="centroid")) == 0
    # a centroid exactly on the edge / corner is inside
    assert len(store.query(bbox=(3.0, 3.0, 4.0, 4.0), where="centroid")) == 1
    assert len(store.query(bbox=(2.0, 1.0, 2.0, 1.0))) == 1  # degenerate box on the point
    # time bounds are inclusive at both ends, exactly
    assert store.query(t0=T0 + 20, t1=T0 + 20).t.tolist() == [T0 + 20]
    assert len(store.query(t0=T0 + 20.000001, t1=T0 + 29.999999)) == 0
    assert len(store.query(t0=T0 + 20, t1=T0 + 30, bbox=(-10, -10, 10, 10))) == 2
    # a polygon touching the query polygon's edge counts
    tri = shapely.Polygon([(3.1, 3.0), (5, 2), (5, 5)])  # its vertex on the square's edge
    assert len(store.query(polygon=tri, where="intersects")) == 1
    assert len(store.query(polygon=np.array([(3.1, 3.0), (5, 2), (5, 5)]))) == 1
    # empty results come back as empty, well-formed batches
    for b in (
        store.query(t0=T0 + 100),
        store.query("sofa"),
        store.query(bbox=(50, 50, 60, 60)),
        store.query(t0=T0 + 40, t1=T0 + 30),
        store.query(polygon=shapely.Polygon()),
    ):
        assert len(b) == 0 and b.poly_offsets.tolist() == [0] and b.xyz.shape == (0, 3)
    with pytest.raises(ValueError, match="bbox"):
        store.query(bbox=(1, 1, 0, 0))
    with pytest.raises(ValueError, match="where"):
        store.query(where="nearby")  # type: ignore[arg-type]


def test_empty_store_queries(store: SQLiteStore) -> None:
    assert len(store.query()) == 0
    assert len(store.query("chair", bbox=(0, 0, 1, 1), t0=0, t1=1)) == 0
    cells, res = store.coverage()
    assert cells.shape == (0, 2) and res == store.coverage_res
    assert store.reference_regions() is None and store.reference_history() == []


# ---------------------------------------------------------------------- replace / invalidate


def test_rewriting_a_sweep_replaces_its_rows(store: SQLiteStore) -> None:
    for sid in range(4):
        rec, obs, cells = synthetic_sweep(sid, 30)
        store.write_sweep(rec, obs, cells)
    before = store.query(sweep_ids=[0, 1, 3])
    rec, obs, _ = synthetic_sweep(2, 30)
    new = [_obs(2, rec.waypoint, "chair", rec.start_t, 1, 1, _square(1, 1, 0.3)) for _ in range(7)]
    store.write_sweep(rec, new, np.array([[5, 5]], np.int32))
    assert store.sweep_counts() == {0: 30, 1: 30, 2: 7, 3: 30}
    assert store.count() == 97
    after = store.query(sweep_ids=[0, 1, 3])
    assert np.array_equal(before.id, after.id)  # other sweeps untouched
    assert store.coverage(sweep_ids=[2])[0].tolist() == [[5, 5]]
    store.write_sweep(rec, [])  # a sweep that found nothing
    assert store.sweep_counts()[2] == 0 and len(store.query(sweep_ids=[2])) == 0
    assert store.coverage(sweep_ids=[2])[0].shape == (0, 2)
    assert store.delete_sweep(2) and not store.delete_sweep(2)
    assert store.sweep(2) is None and store.sweep(1) is not None


def test_invalidate_removes_exactly_other_hashes(store: SQLiteStore) -> None:
    for sid in range(10):
        rec, obs, cells = synthetic_sweep(sid, 20 + sid, params_hash="old" if sid % 3 == 0 else "new")
        store.write_sweep(rec, obs, cells)
    failed = SweepRecord(99, "WayPoint1", T0, T0 + 1, "new", "failed")
    store.write_sweep(failed, [])
    keep = {sid: 20 + sid for sid in range(10) if sid % 3}
    assert store.done_sweep_ids("new") == set(keep)  # the failed sweep is not done
    assert store.done_sweep_ids("old") == {0, 3, 6, 9}
    ids_new = store.query(sweep_ids=list(keep)).id
    assert store.invalidate("new") == 4
    assert store.done_sweep_ids("old") == set()
    assert {r.sweep_id for r in store.sweeps()} == set(keep) | {99}
    assert store.sweep_counts() == keep | {99: 0}
    assert np.array_equal(np.sort(store.query().id), np.sort(ids_new))
    assert set(store.query(t0=0).sweep_id.tolist()) == set(keep)
    assert store.coverage(sweep_ids=[0, 3])[0].shape == (0, 2)
    assert [r.params_hash for r in store.sweeps("new")] == ["new"] * 7
    assert store.invalidate("new") == 0


def test_sweep_records_round_trip(store: SQLiteStore) -> None:
    recs = [
        SweepRecord(i, f"wp{i % 2}", T0 + 100 * (5 - i), T0 + 100 * (5 - i) + 50, "h", "done")
        for i in range(5)
    ]
    for r in recs:
        store.write_sweep(r, [])
    assert store.sweeps() == sorted(recs, key=lambda r: r.start_t)
    assert store.sweep(3) == recs[3]


# ---------------------------------------------------------------------- coverage


def test_coverage_union_by_sweeps_and_time(store: SQLiteStore) -> None:
    res = store.coverage_res
    a = lattice_cells(np.array([[0.05, 0.05], [0.3, 0.1], [-0.1, -0.1], [0.31, 0.12]]), res)
    assert a.tolist() == [[-1, -1], [0, 0], [1, 0]]
    b = np.array([[1, 0], [7, -3], [7, -3]], np.int32)
    store.write_sweep(SweepRecord(1, "w", T0, T0 + 60, "h"), [], a)
    store.write_sweep(SweepRecord(2, "w", T0 + 1000, T0 + 1060, "h"), [], b)
    store.write_sweep(SweepRecord(3, "w", T0 + 2000, T0 + 2060, "h"), [])  # no coverage given
    cells, r = store.coverage()
    assert r == res and cells.dtype == np.int32
    assert cells.tolist() == [[-1, -1], [0, 0], [1, 0], [7, -3]]
    assert store.coverage(sweep_ids=[2])[0].tolist() == [[1, 0], [7, -3]]
    assert store.coverage(t0=T0 + 60, t1=T0 + 999)[0].tolist() == a.tolist()  # end_t == t0 overlaps
    assert store.coverage(t0=T0 + 61, t1=T0 + 999)[0].shape == (0, 2)
    assert store.coverage(sweep_ids=[1, 2], t0=T0 + 500)[0].tolist() == [[1, 0], [7, -3]]
    with pytest.raises(ValueError, match="coverage cells"):
        store.write_sweep(SweepRecord(4, "w", T0, T0, "h"), [], np.zeros((3, 3), np.int32))
    with pytest.raises(ValueError, match="coverage cells"):
        store.write_sweep(SweepRecord(4, "w", T0, T0, "h"), [], np.zeros((3, 2), np.float64))


def test_unique_cells_sorted_with_negatives() -> None:
    rng = np.random.default_rng(0)
    c = rng.integers(-50, 50, (500, 2)).astype(np.int32)
    u = unique_cells(c)
    assert list(map(tuple, u.tolist())) == sorted(set(map(tuple, c.tolist())))


def test_coverage_resolution_is_fixed_per_store(tmp_path: Path) -> None:
    s = SQLiteStore(tmp_path / "a.hcdb", coverage_res=0.5)
    s.close()
    s = SQLiteStore(tmp_path / "a.hcdb", coverage_res=0.1)  # an existing store keeps its own
    assert s.coverage_res == 0.5
    s.close()


# ---------------------------------------------------------------------- reference regions


def test_reference_regions_history(store: SQLiteStore) -> None:
    fc = lambda n: {  # noqa: E731
        "type": "FeatureCollection",
        "features": [
            {
                "type": "Feature",
                "properties": {"id": i},
                "geometry": {"type": "Polygon", "coordinates": [[[0, 0], [1, 0], [1, 1], [0, 0]]]},
            }
            for i in range(n)
        ],
    }
    assert store.save_reference_regions(fc(1), note="first") == 1
    assert store.save_reference_regions(fc(3), note="three tables") == 2
    assert store.reference_regions() == fc(3)
    assert store.reference_regions(version=1) == fc(1)
    hist = store.reference_history()
    assert [(v, n) for v, _, n in hist] == [(1, "first"), (2, "three tables")]
    assert hist[0][1] <= hist[1][1]
    with pytest.raises(GeoJSONError, match="FeatureCollection"):
        store.save_reference_regions({"type": "Polygon"})
    assert len(store.reference_history()) == 2
    ro = SQLiteStore(store.path, readonly=True)
    assert ro.reference_regions() == fc(3)
    ro.close()


# ---------------------------------------------------------------------- refusing files


def _bytes(p: Path) -> bytes:
    return p.read_bytes()


def test_random_bytes_are_refused_untouched(tmp_path: Path) -> None:
    p = tmp_path / "junk.hcdb"
    data = np.random.default_rng(0).bytes(8192)
    p.write_bytes(data)
    for kw in ({}, {"readonly": True}):
        with pytest.raises(StoreError, match=r"junk\.hcdb: not an hcviz memory store"):
            SQLiteStore(p, **kw)
    assert _bytes(p) == data
    empty = tmp_path / "empty.hcdb"
    empty.write_bytes(b"")
    with pytest.raises(StoreError, match="not an hcviz memory store"):
        SQLiteStore(empty)
    assert _bytes(empty) == b"" and sorted(x.name for x in tmp_path.iterdir()) == ["empty.hcdb", "junk.hcdb"]


def test_other_sqlite_database_is_refused_untouched(tmp_path: Path) -> None:
    p = tmp_path / "other.hcdb"
    c = sqlite3.connect(p)
    c.execute("CREATE TABLE t(a)")
    c.execute("INSERT INTO t VALUES (1)")
    c.commit()
    c.close()
    data = _bytes(p)
    with pytest.raises(StoreError, match="another application"):
        SQLiteStore(p)
    assert _bytes(p) == data
    # same application id but no hcviz meta (a hand-made imitation)
    c = sqlite3.connect(p)
    c.execute(f"PRAGMA application_id={sq.APPLICATION_ID}")
    c.commit()
    c.close()
    data = _bytes(p)
    with pytest.raises(StoreError, match="no hcviz meta"):
        SQLiteStore(p)
    assert _bytes(p) == data


def test_newer_schema_is_refused_untouched(tmp_path: Path) -> None:
    p = tmp_path / "new.hcdb"
    SQLiteStore(p).close()
    c = sqlite3.connect(p)
    c.execute(f"PRAGMA user_version={SCHEMA_VERSION + 3}")
    c.commit()
    c.close()
    data = _bytes(p)
    msg = (
        rf"new\.hcdb: written by schema version {SCHEMA_VERSION + 3}; this hcviz reads up to "
        rf"{SCHEMA_VERSION}; upgrade hcviz"
    )
    for kw in ({}, {"readonly": True}):
        with pytest.raises(StoreError, match=msg):
            SQLiteStore(p, **kw)
    assert _bytes(p) == data


def test_corrupt_store_is_refused_untouched(tmp_path: Path) -> None:
    p = tmp_path / "c.hcdb"
    with SQLiteStore(p) as s:
        for sid in range(20):
            rec, obs, cells = synthetic_sweep(sid, 60)
            s.write_sweep(rec, obs, cells)
    raw = bytearray(_bytes(p))
    assert len(raw) > 40 * 4096
    raw[20 * 4096 : 24 * 4096] = np.random.default_rng(1).bytes(4 * 4096)  # garble pages in the middle
    p.write_bytes(bytes(raw))
    with pytest.raises(StoreError, match=r"c\.hcdb: corrupt"):
        SQLiteStore(p)
    assert _bytes(p) == bytes(raw)


def test_migrates_a_version_1_store(tmp_path: Path) -> None:
    """A store written by schema version 1 (no coverage table) is migrated on open, data kept."""
    from hcviz.memory.schema import MIGRATIONS

    p = tmp_path / "v1.hcdb"
    c = sqlite3.connect(p, isolation_level=None)
    c.execute("PRAGMA journal_mode=WAL")
    c.execute(f"PRAGMA application_id={sq.APPLICATION_ID}")
    for stmt in MIGRATIONS[1]:
        c.execute(stmt)
    c.execute("PRAGMA user_version=1")
    c.close()
    with pytest.raises(StoreError, match="must be migrated"):
        SQLiteStore(p, readonly=True)
    s = SQLiteStore(p)
    rec, obs, cells = synthetic_sweep(1, 10)
    s.write_sweep(rec, obs, cells)
    assert s.count() == 10 and len(s.coverage()[0]) == len(cells)
    s.close()
    c = sqlite3.connect(p)
    assert c.execute("PRAGMA user_version").fetchone()[0] == SCHEMA_VERSION
    c.close()


def test_reader_sees_writer_commits(tmp_path: Path) -> None:
    p = tmp_path / "rw.hcdb"
    w = SQLiteStore(p)
    r = SQLiteStore(p, readonly=True)
    assert r.count() == 0
    rec, obs, cells = synthetic_sweep(1, 25)
    w.write_sweep(rec, obs, cells)
    assert r.count() == 25 and len(r.query("chair", t0=0)) == sum(o.kind == "chair" for o in obs)
    assert r.done_sweep_ids("p0") == {1}
    w.close()
    r.close()
    with pytest.raises(StoreError, match="closed"):
        r.count()


def test_fetch_falls_back_to_rows_when_the_concatenation_is_off(store: SQLiteStore, monkeypatch) -> None:
    for sid in range(3):
        rec, obs, cells = synthetic_sweep(sid, 40)
        store.write_sweep(rec, obs, cells)
    want = store.query("chair", bbox=(0, 0, 30, 30), t0=0)
    monkeypatch.setattr(
        sq, "COLUMNS", "count(*), sum(length(o.poly)), x'00', CAST(group_concat(o.poly, '') AS BLOB)"
    )
    got = store.query("chair", bbox=(0, 0, 30, 30), t0=0)
    assert (
        len(want) > 10
        and np.array_equal(got.id, want.id)
        and np.array_equal(got.poly_coords, want.poly_coords)
    )


def test_threads_share_one_store(store: SQLiteStore) -> None:
    """The app queries from viser's callback threads while one thread writes."""
    import threading

    errors: list[BaseException] = []
    stop = threading.Event()

    def reader() -> None:
        try:
            while not stop.is_set():
                b = store.query(None, t0=0)
                assert len(b) % 30 == 0  # whole sweeps only
        except BaseException as exc:
            errors.append(exc)

    threads = [threading.Thread(target=reader) for _ in range(3)]
    for th in threads:
        th.start()
    for sid in range(20):
        rec, obs, cells = synthetic_sweep(sid, 30)
        store.write_sweep(rec, obs, cells)
    stop.set()
    for th in threads:
        th.join()
    assert errors == [] and store.count() == 600


def test_unusable_paths_give_one_line_errors(tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(StoreError, match=r"cannot create the memory store"):
        SQLiteStore(blocker / "x.hcdb")
    with pytest.raises(StoreError, match=r"cannot read the memory store"):
        SQLiteStore(tmp_path)
    with pytest.raises(StoreError, match="must be > 0"):
        SQLiteStore(tmp_path / "r.hcdb", coverage_res=0.0)
    assert not (tmp_path / "r.hcdb").exists()
