"""Switching perception parameters back (another detector, then the first again) restores the
earlier rows from the store's shelf instead of re-running perception (issue 14)."""

from __future__ import annotations

import dataclasses
import sqlite3
from pathlib import Path

import numpy as np
import pytest

from hcviz.memory import SQLiteStore
from hcviz.memory.schema import SHELF_DEPTH
from hcviz.params import Params, perception_hash
from hcviz.workflows.process import process_recording, run_selection
from hcviz_testkit.memory_data import synthetic_sweep
from hcviz_testkit.replica import simulate_small_replica


def _rows(store: SQLiteStore, sweep_id: int) -> list[tuple]:
    b = store.query(sweep_ids=[sweep_id])
    meta = store.meta(b.id)
    return sorted(
        (
            str(b.kind[i]),
            round(float(b.t[i]), 6),
            *np.round(b.xyz[i], 6).tolist(),
            round(float(b.score[i]), 6),
            tuple(np.round(b.polygon(i), 6).ravel().tolist()),
            tuple(sorted(meta[i].items())),
        )
        for i in range(len(b))
    )


def test_replaced_rows_go_on_the_shelf_and_come_back(tmp_path: Path) -> None:
    with SQLiteStore(tmp_path / "s.hcdb") as store:
        rec_a, obs_a, cells_a = synthetic_sweep(3, 40, seed=1, params_hash="A")
        rec_b, obs_b, cells_b = synthetic_sweep(3, 25, seed=2, params_hash="B")
        store.write_sweep(rec_a, obs_a, cells_a)
        rows_a = _rows(store, 3)
        cov_a = store.coverage([3])[0]
        store.write_sweep(rec_b, obs_b, cells_b[: len(cells_b) // 2])
        rows_b = _rows(store, 3)
        # only the current parameters' rows are visible to queries and counts
        assert len(rows_b) == 25 and store.count() == 25
        assert store.done_sweep_ids("A") == set() and store.shelved("A") == {3}
        assert store.restore(3, "A")
        assert _rows(store, 3) == rows_a
        assert np.array_equal(store.coverage([3])[0], cov_a)
        assert store.done_sweep_ids("A") == {3} and store.count() == 40
        assert store.shelved("B") == {3} and store.shelved("A") == set()
        assert store.restore(3, "B") and _rows(store, 3) == rows_b
        assert not store.restore(3, "C") and not store.restore(4, "A")


def test_rerun_with_the_same_parameters_shelves_nothing(tmp_path: Path) -> None:
    with SQLiteStore(tmp_path / "s.hcdb") as store:
        for seed in (1, 2):
            rec, obs, cells = synthetic_sweep(5, 10, seed=seed, params_hash="A")
            store.write_sweep(rec, obs, cells)
        assert store.shelved("A") == set() and store.count() == 10


def test_the_shelf_keeps_the_latest_parameter_sets_only(tmp_path: Path) -> None:
    path = tmp_path / "s.hcdb"
    hashes = [f"h{i}" for i in range(SHELF_DEPTH + 3)]
    with SQLiteStore(path) as store:
        for i, h in enumerate(hashes):
            rec, obs, cells = synthetic_sweep(1, 5, seed=i, params_hash=h)
            store.write_sweep(rec, obs, cells)
        on_shelf = {h for h in hashes if store.shelved(h)}
    assert on_shelf == set(hashes[-1 - SHELF_DEPTH : -1])
    n = sqlite3.connect(path).execute("SELECT COUNT(*) FROM shelf").fetchone()[0]
    assert n == SHELF_DEPTH


def test_delete_sweep_clears_its_shelf(tmp_path: Path) -> None:
    with SQLiteStore(tmp_path / "s.hcdb") as store:
        for h in ("A", "B"):
            rec, obs, cells = synthetic_sweep(2, 5, params_hash=h)
            store.write_sweep(rec, obs, cells)
        assert store.delete_sweep(2)
        assert store.shelved("A") == set() and not store.restore(2, "A")


@pytest.fixture(scope="module")
def small_replica(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("shelf") / "rep.mcap"
    return simulate_small_replica(out, sweeps=3, workers=1)


def test_switching_back_to_earlier_parameters_runs_no_perception(small_replica: Path) -> None:
    first = Params()
    other = dataclasses.replace(
        first, perception=dataclasses.replace(first.perception, detector_score_threshold=0.6)
    )
    assert perception_hash(first.perception) != perception_hash(other.perception)
    r1 = process_recording(small_replica, first, progress=False)
    assert r1.processed == 3
    regions_first = _regions(small_replica, first)
    r2 = process_recording(small_replica, other, progress=False)
    assert r2.processed == 3 and r2.restored == 0
    back = process_recording(small_replica, first, progress=False)
    assert back.processed == 0 and back.restored == 3 and back.skipped == 3
    assert _regions(small_replica, first) == regions_first


def _regions(recording: Path, params: Params) -> str:
    from hcviz.analysis import reasoning_to_geojson
    from hcviz.io_util import dumps_json

    run = run_selection(recording, params, progress=False)
    assert run.report.processed == 0  # perception ran before; this only analyses
    return dumps_json(reasoning_to_geojson(run.analysis.reasoning))
