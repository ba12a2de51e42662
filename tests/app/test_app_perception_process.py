"""The app's perception runs in a process of its own (hcviz.app.perception_process): real small
simulator recordings, the real pipeline in a spawned child writing the real SQLite store; the
result equals the in-thread path's, and a stop ends the child."""

from __future__ import annotations

import os
import shutil
import time

import pytest

from hcviz.app.sources import RecordingSource
from hcviz.app.state import AppState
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
