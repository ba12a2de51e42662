"""``--preset paper|hcviz`` (issue 28): ``paper`` is the paper's method bit for bit; ``hcviz`` adds
the tight shapes and the usage evidence."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
from shapely.geometry import Polygon, box

from hcviz.cli import main
from hcviz.errors import ParamsError
from hcviz.params import Params, preset_params
from hcviz.reasoning.chairs import ChairCluster
from hcviz.reasoning.regions import compute_regions, shaped_regions, tight_regions
from hcviz.reasoning.tables import TrackedTable
from hcviz_testkit.replica import simulate_small_replica


def test_presets_in_the_params_file(tmp_path: Path) -> None:
    assert preset_params("paper") == Params()
    hc = preset_params("hcviz")
    assert hc.preset == "hcviz" and hc.reasoning != Params().reasoning
    f = tmp_path / "p.json"
    f.write_text(json.dumps({"preset": "hcviz", "reasoning": {"tau_p": 0.7}}))
    p = Params.from_json(f)
    assert p.reasoning == dataclasses.replace(hc.reasoning, tau_p=0.7)  # the file's values over the preset's
    assert Params.from_json(f, "paper").reasoning == dataclasses.replace(Params().reasoning, tau_p=0.7)
    assert Params.from_dict(hc.to_dict()) == hc  # round trip
    f.write_text(json.dumps({"preset": "tight"}))
    with pytest.raises(ParamsError, match="preset: must be one of 'paper', 'hcviz'"):
        Params.from_json(f)


def _table(i: int, poly: Polygon) -> TrackedTable:
    return TrackedTable(id=i, polygon=poly, height=0.73, n_obs=1, first_seen=0.0, last_seen=0.0, members=(0,))


def _cluster(i: int, x: float, y: float) -> ChairCluster:
    return ChairCluster(
        id=i,
        centroid=(x, y),
        footprint=box(x - 0.6, y - 0.6, x + 0.6, y + 0.6),
        members=np.zeros(0, np.int64),
        n=3,
    )


def test_paper_values_are_the_paper_path_and_reach_is_tighter() -> None:
    tables = [_table(0, box(0, 0, 1.6, 0.8)), _table(1, box(2.0, 0, 3.6, 0.8))]
    clusters = [_cluster(0, 0.8, -0.6), _cluster(1, 2.8, -0.6)]
    paper = Params().reasoning
    old = compute_regions(tables, clusters, paper)
    new = shaped_regions(tables, clusters, paper, "all")[2]
    assert [r.polygon.wkb for r in old] == [r.polygon.wkb for r in new]
    reach = dataclasses.replace(paper, shape="reach", reach=0.1, chair_size=0.5, tau_p=0.3)
    tight = shaped_regions(tables, clusters, reach, "all")[2]
    for r, t in zip(tight, tables):
        assert r.polygon.contains(t.polygon.buffer(0.09))
        assert r.area < old[r.id].area
    # the two regions overlap with the paper's reach of τp = 1 m; clipped, they do not
    wide = dataclasses.replace(reach, reach=0.5)
    overlapping = shaped_regions(tables, clusters, wide, "all")[2]
    assert overlapping[0].polygon.intersection(overlapping[1].polygon).area > 0.1
    clipped = shaped_regions(tables, clusters, dataclasses.replace(wide, clip_overlaps=True), "all")[2]
    assert clipped[0].polygon.intersection(clipped[1].polygon).area < 1e-6
    assert all(c.polygon.contains(t.polygon) for c, t in zip(clipped, tables))


def test_walls_cut_a_region_on_the_tables_side() -> None:
    tables = [_table(0, box(0, 0, 1.6, 0.8))]
    clusters = [_cluster(0, 0.8, 1.6)]  # a chair behind a wall at y = 1.2 … 1.3
    p = dataclasses.replace(Params().reasoning, shape="reach", reach=0.3, tau_p=1.0, clip_walls=True)
    near = np.ones((1, 1), bool)
    wall = box(-5, 1.2, 5, 1.3)
    cut = tight_regions(tables, clusters, near, p, walls=wall)[0]
    whole = tight_regions(tables, clusters, near, dataclasses.replace(p, clip_walls=False), walls=wall)[0]
    assert whole.bounds[3] > 1.9 and cut.bounds[3] <= 1.2 + 1e-9
    assert cut.contains(tables[0].polygon)


@pytest.fixture(scope="module")
def replica(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return simulate_small_replica(
        tmp_path_factory.mktemp("preset") / "r.mcap", sweeps=4, width=160, height=120
    )


def _process(rec: Path, out: Path, *extra: str) -> bytes:
    assert main(["process", str(rec), "--out", str(out), *extra]) == 0
    return (out / "regions.geojson").read_bytes()


def test_preset_paper_is_todays_regions_byte_for_byte(replica: Path, tmp_path: Path) -> None:
    from hcviz.analysis.geojson import polygon_coordinates
    from hcviz.workflows.process import run_selection

    plain = _process(replica, tmp_path / "plain")
    paper = _process(replica, tmp_path / "paper", "--preset", "paper")
    f = tmp_path / "p.json"
    f.write_text(json.dumps({"preset": "paper"}))
    from_file = _process(replica, tmp_path / "file", "--params", str(f))
    assert plain == paper == from_file
    # today's code path: the paper's Algorithm 1 (compute_regions) on the same tables and clusters
    run = run_selection(replica, Params(), progress=False)
    r = run.analysis.reasoning
    todays = compute_regions(r.tables, r.clusters, Params().reasoning)
    feats = json.loads(paper)["features"]
    assert len(feats) == len(todays) > 0
    for feat, region in zip(feats, todays):
        assert feat["geometry"]["coordinates"] == json.loads(json.dumps(polygon_coordinates(region.polygon)))
        assert "unused" not in feat["properties"]
    hc = _process(replica, tmp_path / "hcviz", "--preset", "hcviz")
    assert hc != paper
    summary = json.loads((tmp_path / "hcviz" / "summary.json").read_text())
    assert summary["params"]["preset"] == "hcviz"
    # 4 sweeps are too little evidence: nothing is pruned, and the summary says why
    assert summary["usage"]["unused"] == 0 and "too little evidence" in summary["usage"]["note"]
