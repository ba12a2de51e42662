"""`process` under damage (issue 20): a corrupt chunk gives a partial result with its own exit
status, a change of perception parameters never loses cached sweeps, a store that cannot be
written is refused before any perception, stale temp files of killed writers are removed."""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path
from types import SimpleNamespace

import pytest

from hcviz.cli import EXIT_PARTIAL, main
from hcviz.errors import StoreError
from hcviz.io_util import atomic_write_text, remove_stale_temp_files
from hcviz.params import Params, perception_hash
from hcviz.recording.reader import RecordingReader
from hcviz.workflows.process import analyse, process_recording, store_for
from hcviz_testkit.damage import flip_middle
from hcviz_testkit.recordings import SyntheticSpec, write_synthetic_recording
from hcviz_testkit.replica import simulate_small_replica

SPEC = SyntheticSpec(n_sweeps=4, frames_per_sweep=3, width=64, height=48)
OTHER = dataclasses.replace(Params(), perception=dataclasses.replace(Params().perception, voxel_size=0.05))


@pytest.fixture(scope="module")
def source(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, object]:
    path = tmp_path_factory.mktemp("src") / "rec.mcap"
    return path, write_synthetic_recording(path, SPEC)


@pytest.fixture
def rec(tmp_path: Path, source) -> Path:
    """A fresh copy of the 4-sweep recording (no store yet)."""
    out = tmp_path / "rec.mcap"
    shutil.copy(source[0], out)
    return out


def _run(capsys, *argv: str) -> tuple[int, str, str]:
    rc = main(list(argv))
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


# ---------------------------------------------------------------------- a corrupt chunk


def test_process_a_corrupt_chunk_is_a_partial_result(tmp_path: Path, source, capsys) -> None:
    bad = tmp_path / "bad.mcap"
    flip_middle(source[0], source[1], bad)  # 16 bytes in the middle of sweep 1's chunk
    rc, out, err = _run(capsys, "process", str(bad), "--out", str(tmp_path / "out"))
    assert rc == EXIT_PARTIAL == 3
    assert "1 of 4 sweeps unreadable" in err and "sweeps 1" in err and "--allow-partial" in err
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["processed"] == 3 and summary["unreadable_sweeps"] == [1] and summary["sweeps"] == 3
    assert json.loads((tmp_path / "out" / "regions.geojson").read_text())["type"] == "FeatureCollection"
    with store_for(bad, readonly=True) as store:
        assert store.done_sweep_ids(perception_hash(Params().perception)) == {0, 2, 3}
    # batch use: the same warning, exit 0
    rc, out, err = _run(capsys, "process", str(bad), "--out", str(tmp_path / "out2"), "--allow-partial")
    assert rc == 0 and "1 of 4 sweeps unreadable" in err and "--allow-partial" not in err
    # an intact recording: no warning, exit 0
    rc, out, err = _run(capsys, "process", str(source[0]), "--out", str(tmp_path / "out3"))
    assert rc == 0 and "unreadable" not in err


def test_help_documents_the_partial_exit_status(capsys) -> None:
    for cmd in ("process", "evaluate"):
        with pytest.raises(SystemExit):
            main([cmd, "--help"])
        text = capsys.readouterr().out
        assert "3 partial result" in " ".join(text.split()) and "--allow-partial" in text


# ---------------------------------------------------------------------- cached sweeps are kept


def _hashes(recording: Path) -> dict[int, str]:
    with store_for(recording, readonly=True) as store:
        return {s.sweep_id: s.params_hash for s in store.sweeps()}


def test_a_stopped_run_with_new_params_keeps_the_other_cached_sweeps(rec: Path) -> None:
    old, new = perception_hash(Params().perception), perception_hash(OTHER.perception)
    assert old != new
    assert process_recording(rec, Params(), progress=False).processed == 4
    stop = threading.Event()
    report = process_recording(rec, OTHER, progress=False, stop_event=stop, on_sweep=lambda *a: stop.set())
    assert report.processed == 1
    assert _hashes(rec) == {0: new, 1: old, 2: old, 3: old}  # only the sweep written was replaced
    with store_for(rec, readonly=True) as store:  # reasoning never mixes the two parameter sets
        assert analyse(store, Params()).sweep_ids == [1, 2, 3]
        assert analyse(store, OTHER).sweep_ids == [0]
        assert analyse(store, OTHER, sweep_ids=[0, 1, 2, 3]).sweep_ids == [0]
    # resuming with the new parameters replaces the rest, one sweep at a time
    assert process_recording(rec, OTHER, progress=False).processed == 3
    assert set(_hashes(rec).values()) == {new}


def test_a_run_that_crashes_with_new_params_keeps_every_cached_sweep(rec: Path, monkeypatch) -> None:
    from hcviz.perception.sweep import SweepPerception

    old, new = perception_hash(Params().perception), perception_hash(OTHER.perception)
    process_recording(rec, Params(), progress=False)
    orig, calls = SweepPerception.process, []

    def crash_on_second(self, sweep):
        calls.append(sweep.sweep_id)
        if len(calls) == 2:
            raise RuntimeError("perception crashed")
        return orig(self, sweep)

    monkeypatch.setattr(SweepPerception, "process", crash_on_second)
    with pytest.raises(RuntimeError, match="perception crashed"):
        process_recording(rec, OTHER, progress=False)
    assert _hashes(rec) == {0: new, 1: old, 2: old, 3: old}


# ---------------------------------------------------------------------- a store that cannot be written


def _forbid_perception(monkeypatch: pytest.MonkeyPatch) -> None:
    from hcviz.perception.sweep import SweepPerception

    def fail(self, sweep):
        raise AssertionError("perception ran before the store was found unwritable")

    monkeypatch.setattr(SweepPerception, "process", fail)


def _make_readonly(path: Path) -> bool:
    """Make ``path`` unwritable for this process: chmod for a normal user; for root (who ignores
    file modes) the immutable attribute. False when neither is possible here."""
    if os.geteuid() != 0:
        path.chmod(0o555 if path.is_dir() else 0o444)
        return True
    return (
        shutil.which("chattr") is not None
        and subprocess.run(["chattr", "+i", str(path)], capture_output=True).returncode == 0
    )


def _undo_readonly(path: Path) -> None:
    if os.geteuid() != 0:
        path.chmod(0o755 if path.is_dir() else 0o644)
    else:
        subprocess.run(["chattr", "-i", str(path)], capture_output=True)


@pytest.mark.parametrize("what", ["store file", "folder with a store", "folder without a store"])
def test_an_unwritable_store_is_refused_before_perception(rec: Path, monkeypatch, what: str) -> None:
    if what != "folder without a store":
        process_recording(rec, Params(), sweep_ids=[0], progress=False, detector=_NoDetections())
    _forbid_perception(monkeypatch)
    target = rec.with_suffix(".hcdb") if what == "store file" else rec.parent
    if not _make_readonly(target):
        pytest.skip("cannot make a path read-only here (root without chattr / an immutable-attribute fs)")
    try:
        with pytest.raises(StoreError, match=r"rec\.hcdb: cannot (write|open|create) the memory store") as ei:
            process_recording(rec, Params(), progress=False, detector=_NoDetections())
        assert "\n" not in str(ei.value)
    finally:
        _undo_readonly(target)


def test_a_wal_that_cannot_be_created_is_refused_before_perception(rec: Path, monkeypatch) -> None:
    """Runs for root too: a directory where SQLite must create the WAL fails for everyone."""
    process_recording(rec, Params(), sweep_ids=[0], progress=False, detector=_NoDetections())
    _forbid_perception(monkeypatch)
    rec.with_suffix(".hcdb-wal").mkdir()
    with pytest.raises(StoreError, match=r"rec\.hcdb: cannot open the memory store"):
        process_recording(rec, Params(), progress=False, detector=_NoDetections())


def test_the_cli_says_one_line_for_an_unwritable_store(rec: Path, capsys) -> None:
    process_recording(rec, Params(), sweep_ids=[0], progress=False)
    rec.with_suffix(".hcdb-wal").mkdir()
    rc, out, err = _run(capsys, "process", str(rec), "--out", str(rec.parent / "out"))
    assert rc == 2
    assert err.startswith("hcviz: error: ") and "rec.hcdb" in err and "Traceback" not in err


class _NoDetections:
    def detect_batch(self, images):
        return [[] for _ in images]

    def detect(self, rgb, depth=None):
        return []


# ---------------------------------------------------------------------- stale temp files


def _dead_pid() -> int:
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


def test_stale_temp_files_are_removed(tmp_path: Path) -> None:
    dead, me = _dead_pid(), os.getpid()
    stale_pid = tmp_path / f".summary.json.p{dead}.abcd1234.tmp"
    live = tmp_path / f".regions.geojson.p{me}.abcd1234.tmp"
    old_live = tmp_path / f".params.json.p{me}.zzzz9999.tmp"
    legacy_old = tmp_path / ".x.reference.geojson.k3j_9a0q.tmp"  # no pid, written before pids
    legacy_new = tmp_path / ".y.reference.geojson.k3j_9a0q.tmp"
    store_tmp = tmp_path / ".rec.hcdb.0123456789ab.tmp"
    user = [tmp_path / ".notes.backup.tmp", tmp_path / "data.tmp", tmp_path / "summary.json"]
    for p in (stale_pid, live, old_live, legacy_old, legacy_new, store_tmp, *user):
        p.write_text("x")
    hour_ago = time.time() - 3600
    for p in (old_live, legacy_old, store_tmp, *user):
        os.utime(p, (hour_ago, hour_ago))
    removed = remove_stale_temp_files(tmp_path)
    assert sorted(removed) == sorted([stale_pid, old_live, legacy_old, store_tmp])
    assert all(p.exists() for p in (live, legacy_new, *user))
    assert remove_stale_temp_files(tmp_path / "absent") == []


def test_atomic_writes_name_their_pid_and_process_cleans_the_recording_folder(rec: Path) -> None:
    seen: list[str] = []
    orig = os.replace

    def spy(src, dst):
        seen.append(Path(src).name)
        return orig(src, dst)

    try:
        os.replace = spy
        atomic_write_text(rec.parent / "a.json", "{}")
    finally:
        os.replace = orig
    assert seen and seen[0].startswith(f".a.json.p{os.getpid()}.") and seen[0].endswith(".tmp")
    stale = rec.parent / f".summary.json.p{_dead_pid()}.abcd1234.tmp"
    stale.write_text("half a file")
    process_recording(rec, Params(), sweep_ids=[0], progress=False, detector=_NoDetections())
    assert not stale.exists()


def test_evaluate_a_corrupt_chunk_is_a_partial_result(tmp_path: Path, capsys) -> None:
    rec = tmp_path / "replica.mcap"  # evaluate needs the truth file the simulator writes
    simulate_small_replica(rec, sweeps=4, width=160, height=120, workers=1)
    capsys.readouterr()
    sweeps = RecordingReader(rec).sweep_index()
    bad = tmp_path / "bad.mcap"
    flip_middle(rec, SimpleNamespace(sweeps=sweeps), bad)  # it needs only the sweeps' time ranges
    shutil.copy(rec.with_suffix(".truth.json"), bad.with_suffix(".truth.json"))
    rc, out, err = _run(capsys, "evaluate", str(bad), "--json")
    assert rc == EXIT_PARTIAL and "1 of 4 sweeps unreadable" in err
    result = json.loads(out)
    assert result["sweeps"]["unreadable"] == [sweeps[1].sweep_id] and result["sweeps"]["processed"] == 3
    rc, out, err = _run(capsys, "evaluate", str(bad), "--json", "--allow-partial")
    assert rc == 0 and json.loads(out)["sweeps"]["cached"] == 3
