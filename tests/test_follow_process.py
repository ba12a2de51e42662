"""`hcviz process --follow` on a recording that grows on disk (a real simulated replica recording
copied into a new file by a writer thread): the same regions as the finished file processed
normally; killed with SIGKILL mid-way and run again, nothing finished is lost."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from hcviz.cli import main
from hcviz.memory import SQLiteStore
from hcviz.params import Params, perception_hash
from hcviz.recording.reader import RecordingReader
from hcviz_testkit.growing import GrowingCopy, finished_replica, into_chunk_after_marker

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def finished(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    return finished_replica(tmp_path_factory.mktemp("follow-src"))


def test_follow_gives_the_regions_of_the_finished_file(finished, tmp_path: Path, capsys) -> None:
    src, regions = finished
    grow = tmp_path / "live.mcap"
    writer = GrowingCopy(src, grow, piece=16 << 10, pause_s=0.03)
    writer.start()
    rc = main(["process", str(grow), "--out", str(tmp_path / "out"), "--follow"])
    err = capsys.readouterr().err
    writer.join()
    assert rc == 0, err
    assert json.loads((tmp_path / "out" / "regions.geojson").read_text()) == regions
    assert (tmp_path / "out" / "profiles.csv").read_text() == (
        src.parent / "out" / "profiles.csv"
    ).read_text()
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["processed"] == 3 and summary["cached"] == 0
    assert summary["selected_sweeps"] == [i.sweep_id for i in RecordingReader(src).sweep_index()]
    assert "3 sweeps through perception, 0 queued" in err
    # evaluate --follow on the (now closed) file: every sweep cached, scored against the truth
    shutil.copy(src.with_suffix(".truth.json"), grow.with_suffix(".truth.json"))
    assert main(["evaluate", str(grow), "--follow", "--json"]) == 0
    numbers = json.loads(capsys.readouterr().out)
    assert numbers["sweeps"]["cached"] == 3 and numbers["regions"]["generated"] == len(regions["features"])


def _done(store_path: Path) -> set[int]:
    if not store_path.exists():
        return set()
    store = SQLiteStore(store_path, readonly=True)
    try:
        return store.done_sweep_ids(perception_hash(Params().perception))
    finally:
        store.close()


def test_kill_9_mid_follow_loses_no_finished_sweep(finished, tmp_path: Path, capsys) -> None:
    src, regions = finished
    index = RecordingReader(src).sweep_index()
    grow = tmp_path / "live.mcap"
    # the writer holds the file part-way: sweeps 0 and 1, and the start of sweep 2's first chunk
    writer = GrowingCopy(src, grow, piece=16 << 10, pause_s=0.01, hold_at=into_chunk_after_marker(src, 1))
    writer.start()
    assert writer.holding.wait(60)
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen(
        [sys.executable, "-m", "hcviz.cli", "process", str(grow), "--out", str(tmp_path / "a"), "--follow"],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        deadline = time.monotonic() + 240
        while not _done(grow.with_suffix(".hcdb")) and time.monotonic() < deadline:
            assert proc.poll() is None, "process --follow ended before the recording was closed"
            time.sleep(0.3)
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
    before = _done(grow.with_suffix(".hcdb"))
    assert before and before <= {i.sweep_id for i in index[:2]}
    # the recording on disk, unfinished, reads up to its break
    cut = RecordingReader(grow)
    assert [i.sweep_id for i in cut.sweep_index()] == [i.sweep_id for i in index[:2]]
    assert cut.truncation is not None
    writer.release.set()
    writer.join()
    rc = main(["process", str(grow), "--out", str(tmp_path / "b"), "--follow"])
    assert rc == 0, capsys.readouterr().err
    summary = json.loads((tmp_path / "b" / "summary.json").read_text())
    assert summary["cached"] >= len(before) and summary["processed"] + summary["cached"] == 3
    assert _done(grow.with_suffix(".hcdb")) == {i.sweep_id for i in index}
    assert json.loads((tmp_path / "b" / "regions.geojson").read_text()) == regions


def test_follow_a_foxglove_websocket_stream_gives_the_regions_of_the_file_it_played(
    finished, tmp_path: Path, capsys
) -> None:
    from hcviz.live.server import RecordingServer

    src, regions = finished
    out = tmp_path / "out"
    with RecordingServer(src, port=0, rate=20, max_gap_s=0.3) as server:
        url = server.url
        rc = main(["process", url, "--out", str(out)])  # ws:// implies --follow
    err = capsys.readouterr().err
    assert rc == 0, err
    assert json.loads((out / "regions.geojson").read_text()) == regions
    summary = json.loads((out / "summary.json").read_text())
    assert summary["recording"] == url and summary["processed"] == 3
    streams = list(out.glob("stream-*.mcap"))  # what arrived, kept: a file like any other
    assert len(streams) == 1
    assert [i.sweep_id for i in RecordingReader(streams[0]).sweep_index()] == summary["selected_sweeps"]


def test_a_stream_nobody_serves_is_one_line(tmp_path: Path, capsys) -> None:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]  # closed again: nothing listens there
    rc = main(["process", f"ws://127.0.0.1:{port}", "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if "error" in line]
    assert rc == 2 and len(lines) == 1 and f"127.0.0.1:{port}" in lines[0]
