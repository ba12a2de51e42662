"""While a simulation runs, its truth file already holds the world's reference regions (so a
live demo can score against them from the first sweep); ``hcviz evaluate`` refuses that file."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import pytest

from hcviz.cli import main
from hcviz.sim.truth import preliminary_truth, write_truth
from hcviz.sim.worldfile import load_world
from hcviz_testkit.replica import simulate_small_replica, small_replica_args


def test_the_references_are_there_before_the_first_sweep_and_stay_the_same(tmp_path: Path) -> None:
    out = tmp_path / "rep.mcap"
    truth = out.with_suffix(".truth.json")
    args = small_replica_args(out, sweeps=2, width=160, height=120, workers=1)
    cmd = [sys.executable, "-m", "hcviz.cli", *args]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    seen = None
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and proc.poll() is None:
            if truth.exists() and not out.exists():
                seen = json.loads(truth.read_text())
                break
            time.sleep(0.02)
    finally:
        _, err = proc.communicate(timeout=300)
    assert proc.returncode == 0, err
    assert seen is not None, "the truth file appeared only with the finished recording"
    assert seen["complete"] is False and seen["reference_regions"]
    final = json.loads(truth.read_text())
    assert final.get("complete", True) is not False and final["sweeps"]
    assert seen["reference_regions"] == final["reference_regions"]


def test_evaluate_refuses_the_truth_of_a_running_simulation(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rec = simulate_small_replica(tmp_path / "r.mcap", sweeps=1, width=160, height=120, workers=1)
    write_truth(rec.with_suffix(".truth.json"), preliminary_truth(load_world("replica"), rec.name))
    capsys.readouterr()  # the simulator's progress
    assert main(["evaluate", str(rec), "--json"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "simulation still running" in err[0] and "r.truth.json" in err[0]
