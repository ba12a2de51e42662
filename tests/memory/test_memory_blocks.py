"""The memory store's blocks (schema version 4): an indexed query read from ``obs_blocks`` returns
exactly what the per-row query of version 3 returns, the blocks follow every write and delete, and
a version 3 store is migrated on open with every row kept."""

from __future__ import annotations

import sqlite3
from pathlib import Path

import numpy as np
import pytest
import shapely

from hcviz.errors import StoreError
from hcviz.memory import SCHEMA_VERSION, SQLiteStore
from hcviz.observations import ObservationBatch
from hcviz_testkit.comparisons import stored_rows
from hcviz_testkit.memory_data import T0, synthetic_sweep

FIELDS = (
    "id",
    "kind",
    "sweep_id",
    "t",
    "xyz",
    "score",
    "area",
    "angle_deg",
    "n_points",
    "poly_coords",
    "poly_offsets",
    "waypoint",
)


def _same(a: ObservationBatch, b: ObservationBatch) -> bool:
    return all(np.array_equal(getattr(a, f), getattr(b, f)) for f in FIELDS)


def _fill(s: SQLiteStore, n_sweeps: int = 40) -> None:
    """Synthetic sweeps (0.1 day apart) plus rows with degenerate polygons (0, 1, 2 points)."""
    rng = np.random.default_rng(5)
    for sid in range(n_sweeps):
        rec, obs, cells = synthetic_sweep(sid, int(rng.integers(0, 90)), n_sweeps=40, days=4.0)
        for o in obs[::7]:
            k = int(rng.integers(0, 3))
            object.__setattr__(o, "polygon", o.polygon[:k].copy())
        s.write_sweep(rec, obs, cells)


def _cases(rng: np.random.Generator) -> list[dict]:
    cases: list[dict] = [{"kind": "chair"}, {"kind": ["chair", "tabletop"]}, {"t0": T0 + 86400}]
    for _ in range(40):
        x0, y0 = rng.uniform(-5, 60), rng.uniform(-5, 40)
        c: dict = {"bbox": (x0, y0, x0 + rng.uniform(0, 12), y0 + rng.uniform(0, 12))}
        if rng.random() < 0.7:  # bounds inside sweeps (0.1 day apart, 60 s long): rows on both sides
            a, b = np.sort(rng.integers(0, 40, 2)) * 0.1 * 86400 + rng.uniform(0, 60, 2)
            c.update(t0=T0 + a, t1=T0 + b)
        if rng.random() < 0.7:
            c["kind"] = (
                str(rng.choice(["chair", "person", "tabletop"]))
                if rng.random() < 0.7
                else ["person", "chair"]
            )
        if rng.random() < 0.2:
            c["waypoint"] = f"WayPoint{int(rng.integers(0, 25))}"
        if rng.random() < 0.2:
            c["sweep_ids"] = rng.integers(0, 40, 8).tolist()
        if rng.random() < 0.3:
            c["polygon"] = shapely.Point(x0 + 3, y0 + 3).buffer(rng.uniform(0.5, 6), quad_segs=3)
            if rng.random() < 0.5:
                del c["bbox"]
        cases.append(c)
        window = {k: c[k] for k in ("t0", "t1") if k in c}
        if window:  # the time bounds alone, and with a kind, cut through sweeps
            cases.append(window | ({"kind": c["kind"]} if "kind" in c else {}))
    return cases


def _blocks_match_rows(p: Path) -> None:
    """Every R*Tree entry has its block, holding exactly its rows' records and polygons."""
    c = sqlite3.connect(f"file:{p}?mode=ro", uri=True)
    try:
        entries = c.execute("SELECT id, last_id FROM obs_rtree ORDER BY id").fetchall()
        blocks = c.execute("SELECT id, n, rec, poly FROM obs_blocks ORDER BY id").fetchall()
        assert [e[0] for e in entries] == [b[0] for b in blocks]
        for (first, last), (_, n, rec, poly) in zip(entries, blocks):
            rows = c.execute(
                "SELECT rec, poly FROM observations WHERE id BETWEEN ? AND ? ORDER BY id", (first, last)
            ).fetchall()
            assert n == len(rows) == last - first + 1
            assert rec == b"".join(r[0] for r in rows) and poly == b"".join(r[1] for r in rows)
        assert sum(b[1] for b in blocks) == c.execute("SELECT COUNT(*) FROM observations").fetchone()[0]
    finally:
        c.close()


def test_blocks_query_equals_the_per_row_query(tmp_path: Path) -> None:
    with SQLiteStore(tmp_path / "b.hcdb") as s:
        _fill(s)
        n_rows = 0
        for c in _cases(np.random.default_rng(2)):
            for where in ("intersects", "centroid"):
                got, want = s.query(where=where, **c), s.query_rows(where=where, **c)
                assert _same(got, want), (c, where)
                n_rows += len(got)
        assert n_rows > 1000  # the cases are not all empty


def test_blocks_follow_writes_rewrites_and_deletes(tmp_path: Path) -> None:
    p = tmp_path / "f.hcdb"
    with SQLiteStore(p) as s:
        _fill(s, 12)
        _blocks_match_rows(p)
        rec, obs, cells = synthetic_sweep(3, 50, params_hash="p1")  # another detector: p0 shelved
        s.write_sweep(rec, obs, cells)
        _blocks_match_rows(p)
        assert s.restore(3, "p0")  # p0 back, p1 shelved
        rec, obs, cells = synthetic_sweep(4, 33, seed=9)  # the same sweep rewritten
        s.write_sweep(rec, obs, cells)
        rec, obs, cells = synthetic_sweep(6, 40, params_hash="p2")
        s.write_sweep(rec, obs, cells)
        assert s.delete_sweep(5) and s.invalidate("p0") == 1
        _blocks_match_rows(p)
        box = (0.0, 0.0, 30.0, 30.0)
        assert _same(s.query("chair", bbox=box, t0=T0), s.query_rows("chair", bbox=box, t0=T0))


def test_a_version_3_store_is_migrated_and_keeps_its_rows(tmp_path: Path) -> None:
    p = tmp_path / "v3.hcdb"
    with SQLiteStore(p) as s:
        _fill(s, 25)
        cases = _cases(np.random.default_rng(4))
        before = [s.query_rows(**c) for c in cases]
        n_before = s.count()
    # schema version 3 is version 4 without the blocks
    c = sqlite3.connect(p, isolation_level=None)
    c.execute("DROP TABLE obs_blocks")
    c.execute("PRAGMA user_version=3")
    c.close()
    rows_v3 = stored_rows(p)
    with pytest.raises(StoreError, match="must be migrated"):
        SQLiteStore(p, readonly=True)
    with SQLiteStore(p) as s:
        assert stored_rows(p) == rows_v3  # nothing stored lost or changed
        _blocks_match_rows(p)
        assert all(_same(s.query(**c), b) for c, b in zip(cases, before))
        assert sum(len(b) for b in before) > 500
        rec, obs, cells = synthetic_sweep(100, 30)
        s.write_sweep(rec, obs, cells)
        n2 = s.sweep_counts()[2]
        assert n2 > 0 and s.delete_sweep(2)
        _blocks_match_rows(p)
    c = sqlite3.connect(p)
    assert c.execute("PRAGMA user_version").fetchone()[0] == SCHEMA_VERSION == 4
    c.close()
    with SQLiteStore(p, readonly=True) as r:
        assert r.count() == n_before + 30 - n2
