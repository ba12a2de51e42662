"""Regions through the real CLI: one recording into SQLite and into PostGIS gives the same
regions; two robots' recordings of one floor in one PostGIS memory give the regions of their union."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from hcviz.cli import main
from hcviz.memory import SQLiteStore, SweepRecord
from hcviz.params import Params, perception_hash
from hcviz.workflows.process import analyse
from hcviz_testkit.app_fixtures import observations_from_batch
from hcviz_testkit.replica import simulate_small_replica


def _regions(path: Path) -> list[list]:
    """The region polygons of a regions.geojson, as rounded coordinate lists, sorted."""
    feats = json.loads(path.read_text())["features"]
    polys = [np.round(np.asarray(f["geometry"]["coordinates"][0]), 6).tolist() for f in feats]
    return sorted(polys)


def _copy_into(dst: SQLiteStore, src: SQLiteStore, offset: int, phash: str) -> None:
    """Every done sweep of ``src`` into ``dst`` under sweep id + ``offset`` (rows, meta, coverage)."""
    for s in src.sweeps(phash):
        batch = src.query(None, sweep_ids=[s.sweep_id])
        obs = observations_from_batch(batch)
        for o, m in zip(obs, src.meta(batch.id)):
            o.sweep_id = s.sweep_id + offset
            o.meta = m
        cells, _ = src.coverage(sweep_ids=[s.sweep_id])
        rec = SweepRecord(s.sweep_id + offset, s.waypoint, s.start_t, s.end_t, s.params_hash, s.status)
        dst.write_sweep(rec, obs, cells)


def test_sqlite_and_postgis_regions_and_two_robots_union(tmp_path: Path, postgis_url: str, capsys) -> None:
    a = simulate_small_replica(tmp_path / "a" / "robot_a.mcap", sweeps=4, width=160, height=120, workers=1)
    b = tmp_path / "b" / "robot_b.mcap"
    args = ["simulate", "--world", "replica", "--days", "1", "--out", str(b), "--pattern", "medium"]
    assert (
        main(
            [*args, "--width", "160", "--height", "120", "--max-sweeps", "3", "--seed", "7", "--workers", "1"]
        )
        == 0
    )
    # one recording: SQLite (the default) and PostGIS give the same regions
    assert main(["process", str(a), "--out", str(tmp_path / "sq_a")]) == 0
    assert (
        main(["process", str(a), "--out", str(tmp_path / "pg_a"), "--store", postgis_url, "--robot", "ra"])
        == 0
    )
    regions_a = _regions(tmp_path / "sq_a" / "regions.geojson")
    assert regions_a and regions_a == _regions(tmp_path / "pg_a" / "regions.geojson")
    capsys.readouterr()
    assert main(["evaluate", str(a), "--store", postgis_url, "--json"]) == 0  # from the memory
    ev = json.loads(capsys.readouterr().out)
    assert ev["sweeps"]["processed"] == 0 and ev["sweeps"]["cached"] == 4
    assert ev["regions"]["generated"] == len(regions_a)
    # robot b into the same memory; the floor's regions come from both robots' sweeps
    assert main(["process", str(b), "--out", str(tmp_path / "sq_b")]) == 0
    assert (
        main(["process", str(b), "--out", str(tmp_path / "pg_b"), "--store", postgis_url, "--robot", "rb"])
        == 0
    )
    out = tmp_path / "floor"
    assert main(["process", str(a), str(b), "--out", str(out), "--store", postgis_url]) == 0
    summary = json.loads((out / "map" / "summary.json").read_text())
    assert sorted(r["robot"] for r in summary["recordings"]) == ["ra", "rb"]
    assert summary["sweeps"] == 7
    # the union, independently: both SQLite stores merged into one (b's sweeps renumbered)
    phash = perception_hash(Params().perception)
    with SQLiteStore(tmp_path / "union.hcdb") as union:
        with SQLiteStore.beside(a, readonly=True) as sa, SQLiteStore.beside(b, readonly=True) as sb:
            _copy_into(union, sa, 0, phash)
            _copy_into(union, sb, 1000, phash)
        from hcviz.analysis import reasoning_to_geojson, write_geojson

        write_geojson(tmp_path / "union.geojson", reasoning_to_geojson(analyse(union, Params()).reasoning))
    assert _regions(out / "map" / "regions.geojson") == _regions(tmp_path / "union.geojson")
