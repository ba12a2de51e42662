"""``hcviz evaluate --reference REF.geojson`` scores the labels against the features' ``kind`` (what
the app saves as a label correction): the truth's reference regions written as a user's GeoJSON
score the labels as the truth does; without kinds nothing is scored."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from hcviz.analysis.geojson import regions_geojson_from_polygons, write_geojson
from hcviz.analysis.truth_references import read_truth_references
from hcviz.cli import main
from hcviz_testkit.replica import simulate_small_replica


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("kinds") / "replica.mcap"
    simulate_small_replica(out, sweeps=4)
    return out


def _labels(capsys: pytest.CaptureFixture[str], *argv: str) -> dict:
    rc = main(["evaluate", *argv, "--json"])
    cap = capsys.readouterr()
    assert rc == 0, cap.err
    return json.loads(cap.out)["labels"]


def test_reference_kinds_score_the_labels_as_the_truth_does(
    recording: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    truth = read_truth_references(recording)
    assert truth and all(r.kind for r in truth)
    by_truth = _labels(capsys, str(recording))
    assert by_truth["regions_scored"] > 0
    with_kinds, without = tmp_path / "kinds.geojson", tmp_path / "plain.geojson"
    items = [(f"t{i}", r.polygon, {"kind": r.kind}) for i, r in enumerate(truth)]
    write_geojson(with_kinds, regions_geojson_from_polygons(items))
    write_geojson(without, regions_geojson_from_polygons([(i, p, {}) for i, p, _ in items]))
    assert _labels(capsys, str(recording), "--reference", str(with_kinds)) == by_truth
    plain = _labels(capsys, str(recording), "--reference", str(without))
    assert plain == {"accuracy": None, "regions_scored": 0, "confusion": {}}
