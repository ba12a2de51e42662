"""The app's perception runs in a process of its own (hcviz.app.perception_process): real small
simulator recordings, the real pipeline in a spawned child writing the real SQLite store; the
result equals the in-thread path's, a stop ends the child, and children one after the other
leave the store whole while the app reads it."""

from __future__ import annotations

import dataclasses
import os
import shutil
import subprocess
import sys
import threading
import time

import pytest

from hcviz.app.sources import RecordingSource
from hcviz.app.state import AppState
from hcviz.params import perception_hash
from hcviz_testkit.replica import simulate_small_replica


@pytest.fixture(scope="module")
def rec(tmp_path_factory: pytest.TempPathFactory):
    return simulate_small_replica(tmp_path_factory.mktemp("pp") / "office.mcap", sweeps=3)


def _copy(rec, folder):
    folder.mkdir()
    shutil.copy(rec, folder / rec.name)
    return folder / rec.name


def _run(rec, in_process: bool) -> AppState:
    st = AppState(RecordingSource(rec))
    st.perception_in_process = in_process
    st.start()
    assert st.wait_until_processed(300)
    return st


def test_perception_in_its_own_process_gives_the_threads_result(rec, tmp_path):
    child = _run(_copy(rec, tmp_path / "a"), True)
    thread = _run(_copy(rec, tmp_path / "b"), False)
    try:
        assert child.source.perception_pids and os.getpid() not in child.source.perception_pids
        assert thread.source.perception_pids == []
        assert child.progress.error is None and child.progress.done == child.progress.total == 3
        assert child.analysis is not None and thread.analysis is not None
        assert child.analysis.summary["counts"] == thread.analysis.summary["counts"]
        assert child.regions_geojson() == thread.regions_geojson()
    finally:
        child.stop()
        thread.stop()


def _gone(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    return False


def test_a_stop_ends_the_perception_process(rec, tmp_path):
    st = AppState(RecordingSource(_copy(rec, tmp_path / "c")))
    st.perception_in_process = True
    st.start()
    deadline = time.monotonic() + 120
    while not st.source.perception_pids and time.monotonic() < deadline:
        time.sleep(0.05)
    (pid,) = st.source.perception_pids
    t0 = time.monotonic()
    st.stop()
    while not _gone(pid) and time.monotonic() - t0 < 40:
        time.sleep(0.1)
    assert _gone(pid), "the perception process still runs after the stop"
    assert st.progress.done < st.progress.total  # stopped before the end


def _integrity_in_a_fresh_process(store_path) -> tuple[str, int]:
    """``PRAGMA integrity_check`` and the observation count, read by a new process."""
    code = (
        "import sqlite3, sys; c = sqlite3.connect(sys.argv[1]); "
        "print(c.execute('PRAGMA integrity_check').fetchone()[0]); "
        "print(c.execute('SELECT COUNT(*) FROM observations').fetchone()[0])"
    )
    out = subprocess.run([sys.executable, "-c", code, str(store_path)], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    verdict, count = out.stdout.split()
    return verdict, int(count)


def test_repeated_perception_processes_leave_the_store_whole_while_the_app_reads(rec, tmp_path):
    """Three perception processes, one after the other, write the store while the app reads it the
    way it does (its recompute worker's connection stays open; other parts open and close their own):
    the app never reads a malformed page, and the store's file and rows are whole afterwards."""
    path = _copy(rec, tmp_path / "d")
    st = AppState(RecordingSource(path))
    st.perception_in_process = True
    st.start()  # the first perception process
    assert st.wait_until_processed(300) and st.progress.error is None
    src = st.source
    ids = {int(s.sweep_id) for s in src.sweep_index()}
    errors: list[str] = []
    reads = [0]
    stop_reading = threading.Event()

    def app_reads() -> None:
        while not stop_reading.is_set():
            try:
                store = src.open_store()  # as load_processed, the occupancy and the exports do
                try:
                    store.count()
                    store.query()
                finally:
                    store.close()
                st.recompute_now()  # through the recompute worker's long-lived connection
                reads[0] += 1
            except Exception as exc:  # every failure is the test's finding
                errors.append(f"{type(exc).__name__}: {exc}")
            time.sleep(0.05)

    reader = threading.Thread(target=app_reads, daemon=True)
    reader.start()
    base = st.progress.done
    hashes = [perception_hash(st.params.perception)]
    try:
        for threshold in (0.5, 0.6):  # each a new perception of every sweep, in a new process
            params = dataclasses.replace(
                st.params,
                perception=dataclasses.replace(st.params.perception, detector_score_threshold=threshold),
            )
            seen: list[int] = []
            pids_before = len(src.perception_pids)
            report = src.process(
                params, lambda r, _d, _t, seen=seen: seen.append(int(r.sweep_id)), threading.Event()
            )
            assert len(src.perception_pids) == pids_before + 1
            assert report.processed == len(ids) and set(seen) == ids
            hashes.append(perception_hash(params.perception))
            store = src.open_store()
            try:  # what the child wrote, read by the app at once
                assert store.done_sweep_ids(hashes[-1]) == ids
                assert store.shelved(hashes[-2]) == ids
                assert sum(store.sweep_counts().values()) == store.count() == len(store.query())
            finally:
                store.close()
            time.sleep(0.5)  # the app reads between the processes
    finally:
        stop_reading.set()
        reader.join(60)
        st.stop()
    assert base == len(ids) and reads[0] > 0
    assert errors == [], errors[:3]
    store = src.open_store()
    try:
        n_app = store.count()
        assert n_app == len(store.query()) == sum(store.sweep_counts().values())
        assert store._c().execute("PRAGMA integrity_check").fetchone()[0] == "ok"  # the app's own view
    finally:
        store.close()
    verdict, n_disk = _integrity_in_a_fresh_process(path.with_suffix(".hcdb"))
    assert verdict == "ok" and n_disk == n_app
