"""The PostGIS memory's binary COPY and arrays (hcviz.memory.pgcopy) against a real server: odd
values and NULLs read back as written, the one-round-trip, binary COPY and text write paths store
the same rows, a failed write loses nothing already stored, two writers' ids stay apart, and a
schema-2 memory is migrated to the same answers."""

from __future__ import annotations

import math

import numpy as np
import psycopg
import pytest

from hcviz.errors import StoreError
from hcviz.memory import SQLiteStore, pgcopy
from hcviz.memory.postgis import LEGACY_INDEXES, PostGISStore
from hcviz.memory.store import SweepRecord
from hcviz.observations import Observation
from hcviz_testkit.memory_data import DAY, T0, synthetic_sweep

ODD_FLOATS = [0.0, -0.0, 1e308, -1e-320, 5e-324, math.pi, float("inf"), float("-inf"), 1.5]
ODD_TEXT = ["", "a", "é 中文 🤖", "tab\there\nnewline\\back", "x" * 5000, None, "'quote\"", "\x7f", "z"]
ODD_BYTES = [b"", b"\x00", b"\xff\xfe\x00\x01", None, b"\\N", bytes(range(256)), b"x" * 70000, b"\n", b"a"]
ODD_JSON = [
    '{"a": 1}',
    None,
    '{"é": "中", "n": [1, 2.5, null, {"x": true}]}',
    "[]",
    '""',
    "{}",
    "3",
    '"\\u00e9x"',
    "null",
]


def test_binary_copy_reads_back_odd_values_and_nulls(postgis_url: str) -> None:
    n = len(ODD_FLOATS)
    ints = np.array([0, 1, -1, 2**62, -(2**63), 2**63 - 1, 7, 8, 9], np.int64)
    i4 = np.array([0, -1, 2**31 - 1, -(2**31), 5, 6, 7, 8, 9], np.int64)
    cols = [
        pgcopy.Fixed(ints, ">i8"),
        pgcopy.Fixed(i4, ">i4"),
        pgcopy.Fixed(ODD_FLOATS, ">f8"),
        pgcopy.Fixed.same(b"same for all", n),
        pgcopy.text(ODD_TEXT),
        pgcopy.Varying.of(ODD_BYTES),
        pgcopy.jsonb(ODD_JSON),
        pgcopy.Fixed(np.array([float("nan")] * n), ">f8"),
    ]
    payload = pgcopy.encode_rows(cols)
    with psycopg.connect(postgis_url, autocommit=True) as c:
        c.execute(
            "CREATE TABLE t(i8 bigint, i4 int, f float8, s text, tx text, b bytea, j jsonb, nan float8)"
        )
        with c.cursor().copy("COPY t FROM STDIN (FORMAT BINARY)") as cp:
            cp.write(payload)
        rows = c.execute("SELECT i8, i4, f, s, tx, b, j::text, nan FROM t ORDER BY i4 NULLS FIRST").fetchall()
        # the same values through psycopg's own (text) COPY: the same table contents
        c.execute("CREATE TABLE u (LIKE t)")
        with c.cursor().copy("COPY u FROM STDIN") as cp:
            for i in range(n):
                cp.write_row(
                    (int(ints[i]), int(i4[i]), ODD_FLOATS[i], "same for all", ODD_TEXT[i], ODD_BYTES[i],
                     ODD_JSON[i], float("nan"))
                )  # fmt: skip
        assert c.execute("SELECT count(*) FROM (SELECT * FROM t EXCEPT SELECT * FROM u) d").fetchone() == (0,)
        assert c.execute("SELECT count(*) FROM u").fetchone() == (n,)
    by_i4 = {r[1]: r for r in rows}
    for i in range(n):
        i8, _, f, s, tx, b, j, nan = by_i4[int(i4[i])]
        assert i8 == int(ints[i]) and s == "same for all" and tx == ODD_TEXT[i]
        assert math.copysign(1.0, f) == math.copysign(1.0, ODD_FLOATS[i]) and f == ODD_FLOATS[i]
        assert (bytes(b) if b is not None else None) == ODD_BYTES[i]
        assert (j is None) == (ODD_JSON[i] is None)
        assert math.isnan(nan)


def test_encode_rows_refuses_bad_columns() -> None:
    with pytest.raises(ValueError, match="different lengths"):
        pgcopy.encode_rows([pgcopy.Fixed([1, 2], ">i8"), pgcopy.Fixed([1], ">i8")])
    with pytest.raises(ValueError, match="offsets"):
        pgcopy.Varying(b"abc", np.array([0, 2]))
    with pytest.raises(ValueError, match="NULL flag"):
        pgcopy.Varying(b"abc", np.array([0, 3]), np.array([True, False]))
    assert pgcopy.encode_rows([pgcopy.Fixed(np.zeros(0), ">f8")]) == pgcopy.SIGNATURE + pgcopy.TRAILER


def _odd_sweep(sid: int) -> tuple[SweepRecord, list[Observation]]:
    """Observations with 0, 1, 2 and many polygon points, odd meta, extreme but finite numbers."""
    rec = SweepRecord(sid, "wp é", T0 + sid * 100.0, T0 + sid * 100.0 + 60.0, "p0", "done")
    polys = [
        np.zeros((0, 2)),
        np.array([[1.0, 2.0]]),
        np.array([[1.0, 2.0], [3.0, 4.0]]),
        np.array([[0.0, 0.0], [1e-9, 0.0], [0.0, 1e-9]]),
        np.array([[0.0, 0.0], [4.0, 0.0], [4.0, 3.0], [0.0, 3.0], [0.0, 0.0]]),  # closed ring
        np.array([[-1e6, -1e6], [1e6, -1e6], [0.0, 1e6]]),
    ]
    metas = [
        {},
        {"note": "中文", "v": [1, None, 2.5]},
        {"x": {"y": {"z": True}}},
        {},
        {"s": "\\n"},
        {"k": -0.0},
    ]
    obs = [
        Observation(
            kind=("tabletop", "chair", "person")[i % 3],
            sweep_id=sid,
            waypoint=rec.waypoint,
            t=rec.start_t + i * 1e-6,
            x=float(p[:, 0].mean()) if len(p) else -5e5 + i,
            y=float(p[:, 1].mean()) if len(p) else 1e-300,
            z=-0.0,
            score=1.0 - 2**-52,
            polygon=p,
            area=0.0,
            angle_deg=-179.999,
            n_points=2**31 - 1 if i == 0 else i,
            meta=metas[i],
        )
        for i, p in enumerate(polys)
    ]
    return rec, obs


_ROW = (
    "sweep_key, recording_id, robot, floor, kind_id, waypoint_id, t, ts, x, y, z, score, area, angle_deg, "
    "n_points, ST_AsEWKB(position), ST_AsEWKB(footprint), substr(rec, 9), poly, meta, bbox::text"
)  # every column but the id (rec from its 9th byte: its first float is the id)


def _stored(store: PostGISStore) -> list[tuple]:
    return store._c().execute(f"SELECT {_ROW} FROM observations ORDER BY sweep_key, id").fetchall()


def test_binary_and_text_paths_store_the_same_rows(postgis_server_urls) -> None:
    url_a, url_b = postgis_server_urls
    a = PostGISStore(url_a, recording="r", robot="é robot", floor="floor 1")
    b = PostGISStore(url_b, recording="r", robot="é robot", floor="floor 1")
    sweeps = [_odd_sweep(0), _odd_sweep(1)]
    sweeps += [synthetic_sweep(s, 30, with_meta=s % 2 == 0)[:2] for s in range(2, 6)]
    sweeps.append((SweepRecord(6, "wp1", T0, T0 + 1, "p0"), []))
    for rec, obs in sweeps:
        a.write_sweep(rec, obs, None)
        b.write_sweep_text_copy(rec, obs, None)
    rows_a, rows_b = _stored(a), _stored(b)
    assert len(rows_a) == sum(len(o) for _, o in sweeps) and rows_a == rows_b
    assert a.sweeps() == b.sweeps() and a.count("chair") == b.count("chair")
    qa, qb = a.query(), b.query()
    assert np.array_equal(qa.xyz, qb.xyz) and np.array_equal(qa.poly_offsets, qb.poly_offsets)
    assert a.meta(qa.id) == b.meta(qb.id) and any(a.meta(qa.id))
    a.close()
    b.close()


@pytest.fixture
def postgis_server_urls(postgres_server) -> tuple[str, str]:
    return postgres_server.new_database(), postgres_server.new_database()


def _fail_on(url: str, sweep_key_mod: int) -> None:
    """A trigger in the server that refuses observation rows of one sweep (a real failed COPY)."""
    with psycopg.connect(url, autocommit=True) as c:
        c.execute(
            "CREATE FUNCTION hcviz.refuse() RETURNS trigger LANGUAGE plpgsql AS $$ BEGIN "
            "RAISE EXCEPTION 'refused by the test'; END $$"
        )
        c.execute(
            "CREATE TRIGGER refuse BEFORE INSERT ON hcviz.observations FOR EACH ROW "
            f"WHEN (NEW.sweep_key % 4294967296 = {sweep_key_mod}) EXECUTE FUNCTION hcviz.refuse()"
        )


def test_failed_copy_loses_nothing_already_stored(postgis_url: str) -> None:
    s = PostGISStore(postgis_url, recording="r", robot="r1", floor="f1")
    for sid in range(4):
        rec, obs, cells = synthetic_sweep(sid, 40)
        s.write_sweep(rec, obs, cells)
    before, sweeps_before, cov_before = _stored(s), s.sweeps(), s.coverage()[0]
    _fail_on(postgis_url, 2)
    # a stored sweep's rewrite (other parameters: its rows would go on the shelf) refused by the
    # server during the COPY: the old rows, coverage and counts stay, nothing is shelved
    rec, obs, cells = synthetic_sweep(2, 40, seed=5, params_hash="p1")
    with pytest.raises(StoreError, match="refused by the test"):
        s.write_sweep(rec, obs, cells)
    assert s._c().info.transaction_status == psycopg.pq.TransactionStatus.IDLE
    assert _stored(s) == before and s.sweeps() == sweeps_before
    assert np.array_equal(s.coverage()[0], cov_before) and s.shelved("p0") == set()
    assert (
        s._c().execute("SELECT count(*) FROM sweep_kinds WHERE sweep_key % 4294967296 = 2").fetchone()[0] > 0
    )
    # the store is still usable, and a refused new sweep leaves nothing either
    rec, obs, cells = synthetic_sweep(5, 40)
    s.write_sweep(rec, obs, cells)
    assert len(s.query(sweep_ids=[5])) == 40
    with psycopg.connect(postgis_url, autocommit=True) as c:
        c.execute("DROP TRIGGER refuse ON hcviz.observations")
        c.execute(
            "CREATE TRIGGER refuse BEFORE INSERT ON hcviz.observations FOR EACH ROW "
            "WHEN (NEW.sweep_key % 4294967296 = 7) EXECUTE FUNCTION hcviz.refuse()"
        )
    with pytest.raises(StoreError, match="refused by the test"):
        s.write_sweep(*synthetic_sweep(7, 40))
    assert s.sweep(7) is None and len(s.query(sweep_ids=[7])) == 0
    assert s._c().execute("SELECT count(*) FROM coverage WHERE sweep_key % 4294967296 = 7").fetchone() == (0,)
    s.close()


QUERIES = [
    {},
    {"kind": "chair"},
    {"kind": ["tabletop", "person"]},
    {"bbox": (10.0, 5.0, 30.0, 25.0)},
    {"bbox": (10.0, 5.0, 30.0, 25.0), "where": "centroid"},
    {"polygon": [(5.0, 5.0), (40.0, 8.0), (20.0, 30.0)], "where": "centroid", "kind": "chair"},
    {"bbox": (0.0, 0.0, 25.0, 40.0), "polygon": [(5.0, 5.0), (40.0, 8.0), (20.0, 30.0)]},
    {"t0": T0 + 3 * DAY, "t1": T0 + 12 * DAY},
    {"t1": T0 + 3 * DAY, "kind": "person"},
    {"kind": "chair", "bbox": (10.0, 5.0, 16.0, 11.0), "t0": T0 + DAY, "t1": T0 + 25 * DAY},
    {"sweep_ids": [1, 3, 17]},
    {"waypoint": "WayPoint3", "kind": "chair", "bbox": (0.0, 0.0, 60.0, 40.0)},
]


def test_schema_2_memory_migrates_to_the_same_answers(tmp_path, postgis_url: str) -> None:
    """A memory with schema 2's layout (no bbox column, its four GiSTs) opened by this hcviz:
    migrated to schema 3, every query answers as the SQLite store does."""
    sq = SQLiteStore(tmp_path / "m.hcdb")
    pg = PostGISStore(postgis_url, recording="rec-a", robot="r1", floor="f1")
    for sid in range(24):
        rec, obs, cells = synthetic_sweep(sid, 40, n_sweeps=24, with_meta=sid % 2 == 0)
        sq.write_sweep(rec, obs, cells)
        pg.write_sweep_text_copy(rec, obs, cells)
    c = pg._c()
    for stmt in LEGACY_INDEXES:
        c.execute(stmt)
    c.execute("ALTER TABLE observations DROP COLUMN bbox")
    c.execute("UPDATE meta SET value = '2' WHERE key = 'schema_version'")
    pg.close()
    with pytest.raises(StoreError, match="must be migrated"):
        PostGISStore(postgis_url, recording="rec-a", readonly=True)
    pg = PostGISStore(postgis_url, recording="rec-a")
    assert pg.schema_version == 3
    idx = {r[0] for r in pg._c().execute("SELECT indexname FROM pg_indexes WHERE tablename = 'observations'")}
    assert "observations_kind_t_bbox" in idx and "observations_kind_ts_footprint" not in idx
    n_nonempty = 0
    for q in QUERIES:
        a, b = sq.query(**q), pg.query(**q)
        n_nonempty += len(a) > 0
        assert len(a) == len(b)
        for name in ("kind", "sweep_id", "t", "xyz", "poly_coords", "poly_offsets", "waypoint"):
            assert np.array_equal(getattr(a, name), getattr(b, name)), (q, name)
    assert n_nonempty == len(QUERIES)
    pg.close()
    sq.close()


def test_binary_arrays_read_back_as_written(postgis_url: str) -> None:
    """``pgcopy.encode_array`` (the one-round-trip write's parameters) against the server's
    ``array_recv``: odd numbers, texts and bytes with NULLs, and empty arrays, read back equal."""
    s = PostGISStore(postgis_url, recording="r")
    c = s._c()
    floats = np.array(ODD_FLOATS)
    ints = np.array([0, -1, 2**62, -(2**63), 7], np.int64)
    got = c.execute(
        "SELECT %b::float8[], %b::int8[], %b::int4[], %b::text[], %b::bytea[], %b::bytea[], %b::float8[]",
        (
            s._array(pgcopy.Fixed(floats, ">f8"), "float8"),
            s._array(pgcopy.Fixed(ints, ">i8"), "int8"),
            s._array(pgcopy.Fixed(np.array([2**31 - 1, -(2**31), 0]), ">i4"), "int4"),
            s._array(pgcopy.text(ODD_TEXT), "text"),
            s._array(pgcopy.Varying.of(ODD_BYTES), "bytea"),
            s._array(pgcopy.Fixed(np.arange(12, dtype=np.uint8).reshape(3, 4)), "bytea"),
            s._array(pgcopy.Fixed(np.zeros(0), ">f8"), "float8"),
        ),
    ).fetchone()
    assert [math.copysign(1, v) for v in got[0]] == [math.copysign(1, v) for v in ODD_FLOATS]
    assert got[0] == ODD_FLOATS and got[1] == ints.tolist() and got[2] == [2**31 - 1, -(2**31), 0]
    assert got[3] == ODD_TEXT and [None if b is None else bytes(b) for b in got[4]] == ODD_BYTES
    assert [bytes(b) for b in got[5]] == [bytes(range(4 * i, 4 * i + 4)) for i in range(3)] and got[6] == []
    s.close()


def test_one_round_trip_and_copy_paths_store_the_same_rows(postgis_server_urls) -> None:
    """``write_sweep`` (one statement per new sweep, ids reserved in blocks) and ``write_sweep_copy``
    (binary COPY, four round trips) store the same rows, kind counts, coverage and shelf, a
    rewrite of a stored sweep (other parameters) included."""
    url_a, url_b = postgis_server_urls
    a = PostGISStore(url_a, recording="r", robot="r1", floor="f1")
    b = PostGISStore(url_b, recording="r", robot="r1", floor="f1")
    writes = [synthetic_sweep(s, 30, with_meta=s % 2 == 0) for s in range(5)]
    writes += [(SweepRecord(5, "wp1", T0, T0 + 1, "p0"), [], None), _odd_sweep(6) + (None,)]
    writes += [synthetic_sweep(2, 25, seed=3, params_hash="p1"), synthetic_sweep(3, 20, seed=4)]
    for rec, obs, cells in writes:
        a.write_sweep(rec, obs, cells)
        b.write_sweep_copy(rec, obs, cells)
    assert _stored(a) == _stored(b) and len(_stored(a)) == 30 * 3 + 25 + 20 + len(_odd_sweep(6)[1])
    assert a.sweeps() == b.sweeps() and a.shelved("p0") == b.shelved("p0") == {2}
    for sql in (
        "SELECT sweep_key, kind_id, n FROM sweep_kinds ORDER BY 1, 2",
        "SELECT sweep_key, n, cells FROM coverage ORDER BY 1",
        "SELECT sweep_key, params_hash, n_obs, rec = '' FROM shelf ORDER BY 1, 2",
    ):
        assert a._c().execute(sql).fetchall() == b._c().execute(sql).fetchall(), sql
    # the id column is the id in the rec blob, and ids grow in write order
    ids = (
        a._c()
        .execute("SELECT id, get_byte(rec, 0) IS NOT NULL, sweep_key FROM observations ORDER BY id")
        .fetchall()
    )
    q = a.query()
    assert sorted(q.id.tolist()) == [i for i, _, _ in ids]
    assert a.meta(q.id) == b.meta(b.query().id)
    a.close()
    b.close()


def test_two_writers_reserve_ids_apart(postgis_url: str) -> None:
    """Two connections writing sweeps of two recordings in turn take ids from blocks of their own:
    no id twice, each recording's ids increasing in its write order, every row found."""
    a = PostGISStore(postgis_url, recording="ra", robot="r1", floor="f1")
    b = PostGISStore(postgis_url, recording="rb", robot="r2", floor="f1")
    for sid in range(6):
        a.write_sweep(*synthetic_sweep(sid, 50))
        b.write_sweep(*synthetic_sweep(sid, 50, seed=2))
    rows = a._c().execute("SELECT id, recording_id, sweep_key FROM observations").fetchall()
    assert len(rows) == 600 and len({r[0] for r in rows}) == 600
    for rid in {r[1] for r in rows}:
        mine = sorted((r[2], r[0]) for r in rows if r[1] == rid)
        assert [i for _, i in mine] == sorted(i for _, i in mine)
    assert len(a.query()) == len(b.query()) == 300
    view = PostGISStore(postgis_url, floor="f1")
    assert len(view.query()) == 600 and len(set(view.query().id.tolist())) == 600
    for s in (a, b, view):
        s.close()
