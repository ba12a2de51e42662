"""A writer killed with SIGKILL mid-write leaves every committed sweep and nothing half-written."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from hcviz.memory import SQLiteStore
from hcviz_testkit.memory_data import expected_count

PER_SWEEP = 100
ROOT = Path(__file__).resolve().parents[2]
"""The repository root: the writer runs as ``python -m hcviz_testkit.memory_data`` from there."""
# The writer sleeps 10 ms before each of the (three) bulk inserts of a sweep's transaction, so that
# the kill almost surely lands inside a transaction, after some of its rows went to the WAL.


def _write_until_killed(path: Path, first: int, after: int, phase: float) -> list[int]:
    """Start the writer, SIGKILL it ``phase`` of a sweep's duration after ``after`` sweeps
    reported their commit (so that successive rounds kill it at different points of a sweep)."""
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "hcviz_testkit.memory_data",
            "write",
            str(path),
            "--first",
            str(first),
            "--sweeps",
            "100000",
            "--per-sweep",
            str(PER_SWEEP),
            "--slow",
            "0.01",
        ],
        stdout=subprocess.PIPE,
        text=True,
        env=os.environ | {"PYTHONUNBUFFERED": "1"},
        cwd=ROOT,
    )
    committed: list[int] = []
    stamps: list[float] = []
    assert proc.stdout is not None
    for line in proc.stdout:
        committed.append(int(line.split()[1]))
        stamps.append(time.perf_counter())
        if len(committed) >= after:
            break
    time.sleep(phase * (stamps[-1] - stamps[0]) / (len(stamps) - 1))
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=30)
    proc.stdout.close()
    assert proc.returncode == -signal.SIGKILL
    return committed


def _check(path: Path, committed: list[int], readonly: bool) -> dict[int, int]:
    with SQLiteStore(path, readonly=readonly) as s:
        counts = s.sweep_counts()
        assert set(committed) <= set(counts)  # every reported commit survived
        # nothing half-written: each stored sweep holds exactly the rows written for it
        assert all(n == expected_count(sid, PER_SWEEP) for sid, n in counts.items()), counts
        assert sorted(counts) == list(range(len(counts)))  # at most the sweep in flight is missing
        assert s.count() == sum(counts.values())
        assert len(s.query(None, t0=0.0)) == s.count()
        assert s.done_sweep_ids("p0") == set(counts)
        assert len(s.coverage(sweep_ids=list(counts))[0]) > 0
    return counts


def test_sigkill_mid_write_then_resume(tmp_path: Path) -> None:
    p = tmp_path / "crash.hcdb"
    SQLiteStore(p).close()
    committed: list[int] = []
    counts: dict[int, int] = {}
    for rnd, phase in enumerate((0.3, 0.55, 0.8, 0.95)):  # write, get killed, check, resume, ...
        with SQLiteStore(p) as s:
            done = s.done_sweep_ids("p0")
        first = max(done) + 1 if done else 0
        assert first == len(counts)
        committed += _write_until_killed(p, first, after=3, phase=phase)
        assert Path(f"{p}-wal").exists()  # the kill left a hot WAL behind
        counts = _check(p, committed, readonly=rnd % 2 == 0)  # the app can open it right away
    subprocess.run(
        [
            sys.executable,
            "-m",
            "hcviz_testkit.memory_data",
            "write",
            str(p),
            "--first",
            str(len(counts)),
            "--sweeps",
            "3",
            "--per-sweep",
            str(PER_SWEEP),
        ],
        check=True,
        capture_output=True,
        cwd=ROOT,
    )
    final = _check(p, committed, readonly=False)
    assert len(final) == len(counts) + 3
