"""The app on a recording that is still being written (a real replica recording copied into a new
file by a writer thread that holds part-way): the index, the time range and the page's "live" line
grow as sweeps arrive; perception follows the file in a process of its own; the final regions are
the finished file's; the app killed with SIGKILL
mid-stream and reopened has every finished sweep in its memory."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from hcviz.app.live_source import LiveRecordingSource
from hcviz.app.server import serve
from hcviz.io_util import dumps_json
from hcviz.memory import SQLiteStore
from hcviz.params import Params, perception_hash
from hcviz.recording.reader import RecordingReader
from hcviz_testkit.growing import GrowingCopy, finished_replica, into_chunk_after_marker

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def finished(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    return finished_replica(tmp_path_factory.mktemp("live-src"))


def _regions(fc: dict) -> list:
    """The regions of a GeoJSON without the viewpoints (process writes them, the app does not)."""
    return [
        (f["geometry"], {k: v for k, v in f["properties"].items() if k != "viewpoints"})
        for f in fc["features"]
    ]


def _wait(cond, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not cond():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.1)


def test_the_app_follows_a_growing_recording(finished, tmp_path: Path) -> None:
    src, regions = finished
    index = RecordingReader(src).sweep_index()
    grow = tmp_path / "live.mcap"
    writer = GrowingCopy(src, grow, piece=16 << 10, pause_s=0.01, hold_at=into_chunk_after_marker(src, 1))
    writer.start()
    assert writer.holding.wait(60)
    app = serve(grow, port=0, block=False)  # no footer yet, written to just now: followed
    try:
        st = app.state
        assert isinstance(st.source, LiveRecordingSource)
        _wait(lambda: st.live_status is not None and st.live_status.done == 2, 240, "two sweeps processed")
        assert [int(s.sweep_id) for s in st.index] == [i.sweep_id for i in index[:2]]
        assert st.t_end == pytest.approx(index[1].end_ns * 1e-9)
        assert st.live_status.live and st.live_status.queued == 0
        assert "**live**" in app.panels.recording.md_live.content
        assert app.panels.time.sweep.max >= 1 and st.current_sweep == index[1].sweep_id  # follows the newest
        writer.release.set()
        writer.join()
        assert app.wait_until_processed(240)
        assert [int(s.sweep_id) for s in st.index] == [i.sweep_id for i in index]
        assert st.window == (pytest.approx(st.t_start), pytest.approx(index[-1].end_ns * 1e-9))
        assert (
            not st.live_status.live and "recording complete: 3 sweeps" in app.panels.recording.md_live.content
        )
        assert app.panels.time.window.max >= round(st.days(), 2)
        assert _regions(json.loads(dumps_json(st.regions_geojson(), indent=1))) == _regions(regions)
        assert app.panels.metrics.md_regions.content == f"regions: {len(regions['features'])}"
        # perception followed the file in a process of its own, not in a thread of the app
        assert st.source.perception_pids and os.getpid() not in st.source.perception_pids
    finally:
        app.stop()


def test_the_app_killed_mid_stream_keeps_every_finished_sweep(finished, tmp_path: Path) -> None:
    src, regions = finished
    index = RecordingReader(src).sweep_index()
    grow = tmp_path / "live.mcap"
    writer = GrowingCopy(src, grow, piece=16 << 10, pause_s=0.01, hold_at=into_chunk_after_marker(src, 1))
    writer.start()
    assert writer.holding.wait(60)
    proc = subprocess.Popen(
        [sys.executable, "-m", "hcviz.cli", "view", str(grow), "--port", "0"],
        env={**os.environ, "PYTHONPATH": str(ROOT)},
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    phash = perception_hash(Params().perception)

    def done() -> set[int]:
        if not grow.with_suffix(".hcdb").exists():
            return set()
        store = SQLiteStore(grow.with_suffix(".hcdb"), readonly=True)
        try:
            return store.done_sweep_ids(phash)
        finally:
            store.close()

    try:
        _wait(lambda: bool(done()) or proc.poll() is not None, 240, "a sweep stored by the app")
        assert proc.poll() is None
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
    before = done()
    assert before and before <= {i.sweep_id for i in index[:2]}
    assert [i.sweep_id for i in RecordingReader(grow).sweep_index()] == [i.sweep_id for i in index[:2]]
    writer.release.set()
    writer.join()
    app = serve(grow, port=0, block=False)  # finished now: opened as a file
    try:
        assert not isinstance(app.state.source, LiveRecordingSource)
        assert before <= app.state.processed
        assert app.wait_until_processed(240)
        assert _regions(json.loads(dumps_json(app.state.regions_geojson(), indent=1))) == _regions(regions)
    finally:
        app.stop()


def test_view_of_a_foxglove_websocket_stream_records_and_processes_it(finished, tmp_path: Path) -> None:
    from hcviz.live.server import RecordingServer

    src, _regions = finished
    index = RecordingReader(src).sweep_index()
    with RecordingServer(src, port=0, rate=20, max_gap_s=0.3) as server:
        proc = subprocess.Popen(
            [sys.executable, "-m", "hcviz.cli", "view", server.url, "--port", "0"],
            cwd=tmp_path,  # the stream is recorded into recordings/ here
            env={**os.environ, "PYTHONPATH": str(ROOT)},
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        phash = perception_hash(Params().perception)

        def done() -> set[int]:
            stores = list((tmp_path / "recordings").glob("stream-*.hcdb"))
            if not stores:
                return set()
            store = SQLiteStore(stores[0], readonly=True)
            try:
                return store.done_sweep_ids(phash)
            finally:
                store.close()

        try:
            _wait(lambda: len(done()) == len(index) or proc.poll() is not None, 240, "every sweep stored")
            assert proc.poll() is None, "view ended on its own"
        finally:
            proc.terminate()
            proc.wait(timeout=60)
    assert done() == {i.sweep_id for i in index}
    (stream,) = (tmp_path / "recordings").glob("stream-*.mcap")
    assert [i.sweep_id for i in RecordingReader(stream).sweep_index()] == [i.sweep_id for i in index]


def test_which_recordings_the_app_follows(tmp_path: Path) -> None:
    from hcviz.app.live_source import WRITING_WITHIN_S, open_source
    from hcviz.app.sources import RecordingSource
    from hcviz_testkit.recordings import SyntheticSpec, write_synthetic_recording

    done = tmp_path / "done.mcap"
    write_synthetic_recording(done, SyntheticSpec(n_sweeps=2, frames_per_sweep=3))
    assert isinstance(open_source(done), RecordingSource)  # finished: a file
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(done.read_bytes()[: done.stat().st_size * 2 // 3])  # no footer, written just now
    live = open_source(cut)
    assert isinstance(live, LiveRecordingSource) and live.recording == cut
    assert live.follower.idle_timeout_s == WRITING_WITHIN_S  # a writer of unknown fate: ends when idle
    old = time.time() - 2 * WRITING_WITHIN_S
    os.utime(cut, (old, old))
    assert isinstance(open_source(cut), RecordingSource)  # no footer, long untouched: a cut recording
    part = tmp_path / ".office.mcap.part"
    part.write_bytes(cut.read_bytes())
    live = open_source(tmp_path / "office.mcap")  # NAME absent while .NAME.part is written
    assert isinstance(live, LiveRecordingSource) and live.recording == tmp_path / "office.mcap"
    assert [s.sweep_id for s in live.sweep_index()] == [
        s.sweep_id for s in RecordingReader(cut).sweep_index()
    ]
