"""The PostGIS memory against a real PostgreSQL server the tests start (tests/support/postgres.py):
the Store contract on both backends, versioning, several writers and a reader at once."""

from __future__ import annotations

import multiprocessing as mp
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from hcviz.errors import StoreError
from hcviz.memory import SQLiteStore, Store, SweepRecord
from hcviz.memory.open import open_store
from hcviz.memory.postgis import PostGISStore
from hcviz_testkit.memory_data import DAY, T0, expected_count, synthetic_sweep
from hcviz_testkit.postgres import pg_read_worker, pg_write_worker

QUERIES = [
    {},
    {"kind": "chair"},
    {"kind": ["tabletop", "person"]},
    {"kind": "nothing"},
    {"bbox": (10.0, 5.0, 30.0, 25.0)},
    {"bbox": (10.0, 5.0, 30.0, 25.0), "where": "centroid"},
    {"polygon": [(5.0, 5.0), (40.0, 8.0), (20.0, 30.0)]},
    {"polygon": [(5.0, 5.0), (40.0, 8.0), (20.0, 30.0)], "where": "centroid", "kind": "chair"},
    {"bbox": (0.0, 0.0, 25.0, 40.0), "polygon": [(5.0, 5.0), (40.0, 8.0), (20.0, 30.0)]},
    {"t0": T0 + 3 * DAY, "t1": T0 + 12 * DAY},
    {"t0": T0 + 12 * DAY},
    {"t1": T0 + 3 * DAY, "kind": "person"},
    {"sweep_ids": [1, 3, 17]},
    {"waypoint": "WayPoint3"},
    {"waypoint": "WayPoint3", "kind": "chair", "bbox": (0.0, 0.0, 60.0, 40.0)},
]


def _fill(store: Store, n_sweeps: int = 24, per_sweep: int = 40) -> None:
    for sid in range(n_sweeps):
        rec, obs, cells = synthetic_sweep(sid, per_sweep, n_sweeps=n_sweeps, with_meta=sid % 2 == 0)
        store.write_sweep(rec, obs, cells)


@pytest.fixture(params=["sqlite", "postgis"])
def backend(request: pytest.FixtureRequest, tmp_path: Path) -> str:
    """A fresh store location of each backend: an .hcdb path or a PostGIS database URL."""
    if request.param == "sqlite":
        return str(tmp_path / "m.hcdb")
    return str(request.getfixturevalue("postgis_url"))


def _open(where: str, **kw) -> Store:
    if where.startswith("postgresql://"):
        return open_store(where, recording="rec-a", robot="r1", floor="f1", **kw)
    return open_store(where, **kw)


def _same(a, b) -> None:
    """Two query results hold the same observations (ids are each backend's own)."""
    assert len(a) == len(b)
    for name in ("kind", "sweep_id", "t", "xyz", "score", "area", "angle_deg", "n_points", "poly_coords"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    assert np.array_equal(a.poly_offsets, b.poly_offsets)
    assert list(a.waypoint) == list(b.waypoint)


def test_queries_match_between_backends(tmp_path: Path, postgis_url: str) -> None:
    sq = SQLiteStore(tmp_path / "m.hcdb")
    pg = PostGISStore(postgis_url, recording="rec-a", robot="r1", floor="f1")
    _fill(sq)
    _fill(pg)
    n_nonempty = 0
    for q in QUERIES:
        a, b = sq.query(**q), pg.query(**q)
        _same(a, b)
        n_nonempty += len(a) > 0
        assert np.all(np.diff(b.t) >= 0)  # ordered by (t, id)
        assert sq.meta(a.id) == pg.meta(b.id)
    assert n_nonempty >= len(QUERIES) - 1  # the queries do select something
    assert sq.count() == pg.count() > 0 and sq.count("chair") == pg.count("chair") > 0
    assert sq.sweeps() == pg.sweeps() and sq.done_sweep_ids("p0") == pg.done_sweep_ids("p0")
    for kw in ({}, {"sweep_ids": [2, 5]}, {"t0": T0 + 5 * DAY, "t1": T0 + 9 * DAY}):
        ca, cb = sq.coverage(**kw), pg.coverage(**kw)
        assert np.array_equal(ca[0], cb[0]) and ca[1] == cb[1] and len(ca[0])
    sq.close()
    pg.close()


def test_store_contract(backend: str) -> None:
    """Rewrite, shelf and restore, invalidate, reference regions, read-only: the same on both."""
    s = _open(backend)
    rec, obs, cells = synthetic_sweep(4, 30)
    s.write_sweep(rec, obs, cells)
    first = s.query(sweep_ids=[4])
    # rewriting with other parameters replaces the rows and shelves the old ones
    rec2, obs2, _ = synthetic_sweep(4, 12, seed=9, params_hash="p1")
    s.write_sweep(rec2, obs2, None)
    assert len(s.query(sweep_ids=[4])) == 12 and s.count() == 12
    assert s.shelved("p0") == {4} and s.done_sweep_ids("p0") == set()
    assert s.restore(4, "p0") and not s.restore(4, "nope")
    back = s.query(sweep_ids=[4])
    for name in ("t", "xyz", "poly_coords", "score"):
        assert np.array_equal(getattr(back, name), getattr(first, name))
    assert s.meta(back.id) == s.meta(first.id) or len(s.meta(back.id)) == len(first)
    assert np.array_equal(s.coverage()[0], cells if len(cells) else s.coverage()[0])
    assert s.shelved("p1") == {4}
    s.write_sweep(SweepRecord(7, "wp1", T0, T0 + 60, "p1"), [], None)
    assert s.invalidate("p0") == 1 and {r.sweep_id for r in s.sweeps()} == {4}
    assert s.reference_regions() is None
    v1 = s.save_reference_regions({"type": "FeatureCollection", "features": []}, note="first")
    v2 = s.save_reference_regions({"type": "FeatureCollection", "features": [{"type": "Feature"}]})
    assert v2 > v1 and [n for _, _, n in s.reference_history()] == ["first", ""]
    assert s.reference_regions() == {"type": "FeatureCollection", "features": [{"type": "Feature"}]}
    s.check_writable()
    with pytest.raises(ValueError):
        s.write_sweep(SweepRecord(9, "wp1", T0, T0 + 1, "p0"), [obs[0]], None)  # obs of sweep 4
    assert {r.sweep_id for r in s.sweeps()} == {4}  # nothing of the refused sweep
    s.close()
    ro = _open(backend, readonly=True)
    assert len(ro.query()) == len(first)
    with pytest.raises(StoreError):
        ro.check_writable()
    ro.close()


def test_floor_view_keeps_robots_apart(postgis_url: str) -> None:
    for name, robot in (("rec-a", "r1"), ("rec-b", "r2")):
        with PostGISStore(postgis_url, recording=name, robot=robot, floor="f1") as s:
            _fill(s, n_sweeps=3, per_sweep=10)
    with PostGISStore(postgis_url, recording="rec-c", robot="r1", floor="f2") as s:
        _fill(s, n_sweeps=2, per_sweep=10)
    floor = PostGISStore(postgis_url, floor="f1")
    assert floor.count() == 60 and len(floor.done_sweep_ids("p0")) == 6  # sweep 0 of both robots
    assert len(np.unique(floor.query().sweep_id)) == 6
    assert PostGISStore(postgis_url, floor="f1", robot="r2").count() == 30
    assert PostGISStore(postgis_url).count() == 80
    assert [r[1] for r in floor.recordings()] == ["r1", "r2"]
    with pytest.raises(StoreError, match="open the memory with a recording"):
        floor.check_writable()
    with pytest.raises(StoreError, match="stored as robot 'r1'"):
        PostGISStore(postgis_url, recording="rec-a", robot="r9")
    floor.close()


def test_schema_version_newer_refused_and_foreign_schema_untouched(postgis_url: str) -> None:
    import psycopg

    PostGISStore(postgis_url, recording="x").close()
    with psycopg.connect(postgis_url, autocommit=True) as c:
        c.execute("UPDATE hcviz.meta SET value='99' WHERE key='schema_version'")
    with pytest.raises(StoreError, match="schema version 99"):
        PostGISStore(postgis_url, recording="x")
    with psycopg.connect(postgis_url, autocommit=True) as c:
        assert c.execute("SELECT value FROM hcviz.meta WHERE key='schema_version'").fetchone() == ("99",)
        c.execute("DROP SCHEMA hcviz CASCADE")
        c.execute("CREATE SCHEMA hcviz")
        c.execute("CREATE TABLE hcviz.meta(key text, value text)")
    with pytest.raises(StoreError, match="not an hcviz memory"):
        PostGISStore(postgis_url, recording="x")
    with pytest.raises(StoreError, match="cannot connect"):
        PostGISStore("postgresql://nobody@127.0.0.1:1/none", recording="x", connect_timeout_s=2)
    with pytest.raises(StoreError, match="no hcviz memory"):
        PostGISStore(postgis_url.rsplit("/", 1)[0] + "/postgres", readonly=True)


def test_four_writers_and_a_reader_lose_nothing(postgis_url: str) -> None:
    PostGISStore(postgis_url, recording="init").close()  # schema made once, before the race
    ctx = mp.get_context("spawn")
    errors, stats, stop = ctx.Queue(), ctx.Queue(), ctx.Event()
    n_sweeps, per = 12, 15
    writers = [
        ctx.Process(
            target=pg_write_worker, args=(postgis_url, f"rec-{i}", f"robot-{i % 2}", n_sweeps, per, errors)
        )
        for i in range(4)
    ]
    reader = ctx.Process(target=pg_read_worker, args=(postgis_url, per, stop, errors, stats))
    reader.start()
    for w in writers:
        w.start()
    for w in writers:
        w.join(180)
    stop.set()
    reader.join(120)
    errs = []
    while not errors.empty():
        errs.append(errors.get())
    assert errs == []
    assert all(w.exitcode == 0 for w in writers) and reader.exitcode == 0
    n_queries, _ = stats.get(timeout=5)
    assert n_queries >= 1
    expected = sum(expected_count(s, per) for s in range(n_sweeps))
    for i in range(4):
        with PostGISStore(postgis_url, recording=f"rec-{i}", readonly=True) as s:
            assert s.count() == expected == len(s.query())
            assert s.done_sweep_ids("p0") == set(range(n_sweeps))
    with PostGISStore(postgis_url, floor="f1") as f:
        assert f.count() == 4 * expected and len(f.query()) == 4 * expected
        ids = f.query().id
        assert len(np.unique(ids)) == len(ids)


def test_killed_writer_loses_no_finished_sweep(postgis_url: str) -> None:
    """SIGKILL a writer at different points of a sweep: every committed sweep is there, complete,
    and nothing of the one in flight; writing again completes the recording without doubles."""
    root = Path(__file__).resolve().parents[2]
    per = 400
    PostGISStore(postgis_url, recording="init").close()
    for round_, after in enumerate((2, 5)):
        name = f"killed-{round_}"
        proc = subprocess.Popen(
            [sys.executable, "-m", "hcviz_testkit.postgres", "write", postgis_url, name, "100000", str(per)],
            stdout=subprocess.PIPE,
            text=True,
            cwd=root,
            env=os.environ | {"PYTHONUNBUFFERED": "1"},
        )
        assert proc.stdout is not None
        committed = []
        for line in proc.stdout:
            committed.append(int(line.split()[1]))
            if len(committed) >= after:
                break
        time.sleep(0.01 * round_)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
        proc.stdout.close()
        with PostGISStore(postgis_url, recording=name) as s:
            done = s.done_sweep_ids("p0")
            assert set(committed) <= done
            b = s.query()
            sids, counts = np.unique(b.sweep_id, return_counts=True)
            assert set(sids.tolist()) == done
            assert all(n == expected_count(sid, per) for sid, n in zip(sids.tolist(), counts.tolist()))
            assert s.count() == len(b)
            for sid in range(max(done) + 2):  # the rest written again: complete, nothing doubled
                rec, obs, cells = synthetic_sweep(sid, expected_count(sid, per))
                s.write_sweep(rec, obs, cells)
            assert len(s.query()) == sum(expected_count(sid, per) for sid in range(max(done) + 2))


def test_app_source_with_a_postgis_store(tmp_path: Path, postgis_url: str) -> None:
    """`hcviz view REC --store URL`: the app's source runs perception into PostGIS, nothing beside."""
    import threading

    from hcviz.app.floor_source import FloorSource
    from hcviz.params import Params, perception_hash
    from hcviz_testkit.recordings import SyntheticSpec, write_synthetic_recording

    rec = tmp_path / "r.mcap"
    write_synthetic_recording(rec, SyntheticSpec(n_sweeps=2))
    source = FloorSource(postgis_url, recording=rec, robot="r7", floor="lab")
    seen: list[int] = []
    report = source.process(Params(), lambda r, i, n: seen.append(i), threading.Event())
    assert report.processed == 2 and seen == [1, 2]
    with PostGISStore(postgis_url, recording=str(rec.resolve()), readonly=True) as s:
        assert s.robot == "r7" and s.floor == "lab"
        assert len(s.sweeps()) == 2
    with source.open_store() as s:  # the floor's view: keyed by sweep key
        assert isinstance(s, PostGISStore) and s.floor == "lab"
        assert {int(k) for k in s.done_sweep_ids(perception_hash(Params().perception))} == {
            int(i.sweep_id) for i in source.sweep_index()
        }
    assert not rec.with_suffix(".hcdb").exists()
    with pytest.raises(StoreError, match="stored as robot 'r7', not 'r8'"):
        FloorSource(postgis_url, recording=rec, robot="r8")
