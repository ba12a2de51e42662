"""The same recording and parameters give the same output (issue 20: 48, 50, 50 and 51 tabletop
candidates over four runs from scratch, from Open3D's multithreaded RANSAC)."""

from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path

import pytest

from hcviz.cli import main
from hcviz.params import Params
from hcviz.perception.tabletops import extract_tabletop_candidates
from hcviz.recording.reader import RecordingReader
from hcviz_testkit.replica import simulate_small_replica


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A small replica recording: 4 medium-pattern sweeps at 320×240 (tables, chairs, people)."""
    out = tmp_path_factory.mktemp("det") / "replica.mcap"
    simulate_small_replica(out, sweeps=4, workers=1)
    return out


def test_two_runs_from_scratch_give_byte_identical_outputs(recording: Path, tmp_path: Path, capsys) -> None:
    outputs = []
    for run in ("a", "b"):  # each copy in its own folder, so each run has its own (new) store
        folder = tmp_path / run
        folder.mkdir()
        rec = folder / recording.name
        shutil.copy(recording, rec)
        assert main(["process", str(rec), "--out", str(folder / "out")]) == 0, capsys.readouterr().err
        assert not any(p.name.endswith(".hcdb") for p in recording.parent.iterdir())  # from scratch
        outputs.append(folder / "out")
    a, b = outputs
    regions = (a / "regions.geojson").read_bytes()
    assert regions == (b / "regions.geojson").read_bytes()
    assert json.loads(regions)["features"], "a recording without regions proves nothing"
    sa, sb = (json.loads((d / "summary.json").read_text()) for d in outputs)
    assert sa.pop("recording") != sb.pop("recording")  # the only field that may differ: the path
    assert sa == sb and sa["processed"] == 4
    assert (a / "summary.json").read_text().replace(str(a.parent), "") == (
        b / "summary.json"
    ).read_text().replace(str(b.parent), "")


def test_the_tabletop_stage_gives_the_same_candidates_every_time(recording: Path) -> None:
    sweep = RecordingReader(recording).read_sweep(1)
    params = Params().perception
    runs = []
    for _ in range(3):
        cands, cells = extract_tabletop_candidates(sweep, params)
        digest = hashlib.sha256(b"".join(c.polygon.tobytes() for c in cands) + cells.tobytes()).hexdigest()
        runs.append((len(cands), digest))
    assert runs[0][0] > 0
    assert runs == [runs[0]] * 3
