"""Perception on a local Dask cluster of 2 workers into PostGIS: the same regions and rows as the
single process, and a worker killed mid-job has its sweeps redone, nothing doubled."""

from __future__ import annotations

import json
import os
import signal
from pathlib import Path
from typing import Any

import numpy as np

from hcviz.cli import main
from hcviz.memory import SQLiteStore
from hcviz.memory.open import recording_key
from hcviz.memory.postgis import PostGISStore
from hcviz.params import Params, perception_hash
from hcviz.workflows.cluster import process_on_cluster
from hcviz_testkit.replica import simulate_small_replica


def _regions(path: Path) -> list:
    feats = json.loads(path.read_text())["features"]
    return sorted(np.round(np.asarray(f["geometry"]["coordinates"][0]), 6).tolist() for f in feats)


def test_two_workers_one_killed_give_the_single_process_result(tmp_path: Path, postgis_url: str) -> None:
    rec = simulate_small_replica(tmp_path / "rec.mcap", sweeps=6, width=160, height=120, workers=1)
    assert main(["process", str(rec), "--out", str(tmp_path / "single")]) == 0  # one process, SQLite
    killed: list[int] = []

    def kill_a_busy_worker(sweep_id: int, client: Any) -> None:
        if killed:
            return
        busy = [addr for addr, tasks in client.processing().items() if tasks]
        if busy:
            pid = client.run(os.getpid, workers=[busy[0]])[busy[0]]
            os.kill(pid, signal.SIGKILL)
            killed.append(pid)

    report = process_on_cluster(
        rec, Params(), postgis_url, "local:2", progress=False, on_sweep=kill_a_busy_worker
    )
    assert killed, "no worker was busy to kill"
    assert report.processed + report.skipped == report.total == 6
    phash = perception_hash(Params().perception)
    with (
        SQLiteStore.beside(rec, readonly=True) as sq,
        PostGISStore(postgis_url, recording=recording_key(rec)) as pg,
    ):
        assert pg.done_sweep_ids(phash) == sq.done_sweep_ids(phash) == set(range(6))
        a, b = sq.query(), pg.query()
        assert np.array_equal(
            np.unique(a.sweep_id, return_counts=True), np.unique(b.sweep_id, return_counts=True)
        )
        assert np.array_equal(a.t, b.t) and np.array_equal(a.xyz, b.xyz)  # nothing doubled, nothing lost
    # the analysis after the cluster run finds every sweep stored (0 processed) and the same regions
    out = tmp_path / "cluster"
    assert main(["process", str(rec), "--out", str(out), "--store", postgis_url]) == 0
    assert json.loads((out / "summary.json").read_text())["processed"] == 0
    assert _regions(out / "regions.geojson") == _regions(tmp_path / "single" / "regions.geojson")
