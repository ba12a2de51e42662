"""The whole flow through the CLI: simulate → process → evaluate, caching, windows, bad input."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
from shapely.geometry import Polygon, shape

from hcviz.cli import main
from hcviz_testkit.replica import simulate_small_replica

KEYS = {
    "perception": {
        "tables": {"true", "detected", "matched"},
        "chairs": {"true", "detections", "clusters", "matched"},
    },
    "regions": {"generated", "reference", "reference_covered", "extra", "mean_iou"},
    "density": {"person_detections", "peaks", "within", "near", "outside", "coverage"},
}


@pytest.fixture(scope="module")
def recording(tmp_path_factory) -> Path:
    """A small replica recording: 6 medium-pattern sweeps at 320×240."""
    out = tmp_path_factory.mktemp("e2e") / "replica.mcap"
    simulate_small_replica(out, sweeps=6)
    return out


def _run(capsys, *argv: str) -> tuple[int, str, str]:
    rc = main(list(argv))
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


def test_process_writes_regions_and_is_cached(recording, tmp_path, capsys):
    rc, out, err = _run(capsys, "process", str(recording), "--out", str(tmp_path / "a"))
    assert rc == 0, err
    summary = json.loads((tmp_path / "a" / "summary.json").read_text())
    assert summary["processed"] + summary["cached"] == 6
    fc = json.loads((tmp_path / "a" / "regions.geojson").read_text())
    assert fc["type"] == "FeatureCollection"
    assert len(fc["features"]) == summary["regions"]["generated"] > 0
    for f in fc["features"]:
        poly = shape(f["geometry"])
        assert isinstance(poly, Polygon) and poly.is_valid and poly.area > 0.3
        assert {"id", "source_table", "chair_clusters", "area"} <= set(f["properties"])
        assert f["properties"]["area"] == pytest.approx(poly.area, rel=1e-6)
    # The second run reads everything from the memory store.
    rc, out, err = _run(capsys, "process", str(recording), "--out", str(tmp_path / "b"))
    assert rc == 0, err
    again = json.loads((tmp_path / "b" / "summary.json").read_text())
    assert again["processed"] == 0 and again["cached"] == 6
    assert json.loads((tmp_path / "b" / "regions.geojson").read_text()) == fc


def test_evaluate_json_has_the_contract_keys_and_sane_numbers(recording, capsys):
    rc, out, err = _run(capsys, "evaluate", str(recording), "--json")
    assert rc == 0, err
    result = json.loads(out)
    for section, keys in KEYS.items():
        if isinstance(keys, dict):
            for sub, subkeys in keys.items():
                assert subkeys <= set(result[section][sub]), (section, sub)
        else:
            assert keys <= set(result[section]), section
    tables = result["perception"]["tables"]
    assert tables["true"] == 15
    assert tables["matched"] <= min(tables["true"], tables["detected"])
    # Perception finds only real tables and the table-height safebox: no other tabletop.
    assert tables["false"] == 0
    assert tables["matched"] >= 8
    regions = result["regions"]
    assert regions["reference"] == 14
    assert regions["reference_covered"] <= regions["reference"]
    assert regions["generated"] == regions["reference_covered"] + regions["extra"]
    assert 0.0 <= regions["mean_iou"] <= 1.0


def test_window_selects_sweeps(recording, tmp_path, capsys):
    rc, _, err = _run(capsys, "process", str(recording), "--window", "0,1", "--out", str(tmp_path / "w"))
    assert rc == 0, err
    summary = json.loads((tmp_path / "w" / "summary.json").read_text())
    assert summary["selected_sweeps"] == [0]
    rc, _, err = _run(capsys, "process", str(recording), "--sweeps", "3", "--out", str(tmp_path / "n"))
    assert rc == 0, err
    assert len(json.loads((tmp_path / "n" / "summary.json").read_text())["selected_sweeps"]) == 3


def test_truncated_recording_is_processed_up_to_the_break(recording, tmp_path, capsys):
    cut = tmp_path / "cut.mcap"
    data = recording.read_bytes()
    cut.write_bytes(data[: int(len(data) * 0.6)])
    shutil.copy(recording.with_suffix(".truth.json"), cut.with_suffix(".truth.json"))
    rc, _, err = _run(capsys, "process", str(cut), "--out", str(tmp_path / "c"))
    assert rc == 0
    assert "truncated" in err.lower()
    summary = json.loads((tmp_path / "c" / "summary.json").read_text())
    assert 1 <= summary["processed"] < 6
    assert summary["error"] and "cut.mcap" in summary["error"]


def test_bad_inputs_give_one_clear_line(recording, tmp_path, capsys):
    rc, _, err = _run(capsys, "process", str(tmp_path / "missing.mcap"), "--out", str(tmp_path / "x"))
    assert rc == 2 and "missing.mcap" in err
    bad_params = tmp_path / "p.json"
    bad_params.write_text('{"reasoning": {"tau_z": 3}}')
    rc, _, err = _run(
        capsys, "process", str(recording), "--params", str(bad_params), "--out", str(tmp_path / "y")
    )
    assert rc == 2 and "tau_z" in err and "p.json" in err
    not_geojson = tmp_path / "ref.geojson"
    not_geojson.write_text(
        '{"type": "FeatureCollection", "features": [{"type": "Feature", '
        '"geometry": {"type": "LineString", "coordinates": [[0, 0], [1, 1]]}}]}'
    )
    rc, _, err = _run(capsys, "evaluate", str(recording), "--reference", str(not_geojson), "--json")
    assert rc == 2 and "ref.geojson" in err and "LineString" in err
    rc, _, err = _run(capsys, "process", str(recording), "--window", "5,1", "--out", str(tmp_path / "z"))
    assert rc == 2 and "before start" in err
    assert len(err.strip().splitlines()) == 1


def test_paper_experiment_report(recording, tmp_path):
    from hcviz.workflows.experiment import PAPER, paper_experiment

    out = tmp_path / "paper"
    result = paper_experiment(out, recording=recording, subset_size=3, progress=False)
    report = (out / "report.md").read_text()
    numbers = {q: (p, o) for q, p, o in result["numbers"]}
    # The paper's column holds the paper's numbers; ours is what evaluate measured.
    assert numbers["chair detections (subset)"][0] == PAPER["chair_detections"]
    assert numbers["sweeps used (subset)"][1] == 3
    month = result["runs"]["month"]
    assert numbers["tabletops (month)"][1] == month["perception"]["tables"]["detected"]
    assert (
        f"| tabletops (month) | {PAPER['month_tabletops']} | {month['perception']['tables']['detected']} |"
        in report
    )
    for name in ("subset_rooms.png", "subset_density.png", "month_rooms.png", "month_density.png"):
        assert (out / name).stat().st_size > 10_000
        assert f"]({name})" in report
    assert 0.0 <= result["subset_month_iou"] <= 1.0
