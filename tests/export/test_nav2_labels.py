"""Region labels (workstation, meeting, kitchen, lounge, other) with their evidence, the truth's
kinds and their score, and the nav2 export read back with map_server's conventions: a real small
simulated office through the real CLI."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import yaml
from shapely.geometry import Polygon

from hcviz.analysis.labels import LABELS, label_region, label_scores
from hcviz.cli import main
from hcviz.recording.open import open_recording
from hcviz_testkit.replica import simulate_small_replica


@pytest.fixture(scope="module")
def office(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return simulate_small_replica(tmp_path_factory.mktemp("nav2") / "office.mcap", sweeps=4)


def test_rules_read_the_evidence():
    desk = dict(area=1.0, height=0.73, aspect=2.0, chairs=1, objects={}, near_counter=False)
    assert label_region(**desk).label == "workstation"
    assert label_region(**{**desk, "height": 0.9, "chairs": 0}).label == "kitchen"  # counter height
    assert label_region(**{**desk, "area": 3.0, "chairs": 6, "aspect": 2.5}).label == "meeting"
    assert label_region(**{**desk, "aspect": 1.1, "chairs": 3, "near_counter": True}).label == "kitchen"
    assert label_region(**{**desk, "objects": {"couch": 1}}).label == "lounge"
    assert label_region(**{**desk, "objects": {"microwave": 1}}).label == "kitchen"
    with_screen = label_region(**{**desk, "area": 1.4, "aspect": 1.2, "chairs": 3, "objects": {"tv": 1}})
    assert with_screen.label == "workstation" and with_screen.confidence > label_region(**desk).confidence
    assert with_screen.evidence["objects"] == {"tv": 1} and with_screen.evidence["rule"]
    scores = label_scores([("workstation", "workstation"), ("meeting", "workstation"), ("kitchen", None)])
    assert scores["accuracy"] == 0.5 and scores["regions_scored"] == 2
    assert scores["confusion"] == {"workstation": {"meeting": 1, "workstation": 1}}


def test_regions_carry_labels_and_evaluate_scores_them(office, tmp_path, capsys):
    truth = json.loads(office.with_suffix(".truth.json").read_text())
    kinds = {r["kind"] for r in truth["reference_regions"]}
    assert kinds and kinds <= set(LABELS)
    assert main(["process", str(office), "--out", str(tmp_path / "out")]) == 0
    fc = json.loads((tmp_path / "out" / "regions.geojson").read_text())
    for f in fc["features"]:
        p = f["properties"]
        assert p["label"] in LABELS and 0 < p["label_confidence"] <= 1
        assert {"table_area", "table_height", "chair_clusters", "objects", "rule"} <= set(p["label_evidence"])
    capsys.readouterr()
    assert main(["evaluate", str(office), "--json"]) == 0
    got = json.loads(capsys.readouterr().out)["labels"]
    assert got["regions_scored"] >= 1 and 0.0 <= got["accuracy"] <= 1.0
    assert sum(sum(row.values()) for row in got["confusion"].values()) == got["regions_scored"]
    right = sum(row.get(kind, 0) for kind, row in got["confusion"].items())
    assert got["accuracy"] == pytest.approx(right / got["regions_scored"])


def _read_pgm(path: Path) -> np.ndarray:
    data = path.read_bytes()
    magic, size, maxval, rest = data.split(b"\n", 3)
    w, h = (int(v) for v in size.split())
    assert magic == b"P5" and int(maxval) == 255 and len(rest) == w * h
    return np.frombuffer(rest, np.uint8).reshape(h, w)


def test_the_nav2_mask_opens_with_map_server_conventions(office, tmp_path):
    out = tmp_path / "nav2"
    assert main(["export", str(office), "--format", "nav2", "--out", str(out)]) == 0
    meta = yaml.safe_load((out / "mask.yaml").read_text())
    assert {"image", "resolution", "origin", "negate", "occupied_thresh", "free_thresh", "mode"} <= set(meta)
    occ = open_recording(office).read_map()
    assert meta["resolution"] == pytest.approx(occ.resolution) and meta["mode"] == "raw"
    assert meta["origin"][:2] == pytest.approx(list(occ.origin_xy))
    img = _read_pgm(out / meta["image"])
    assert img.shape == np.asarray(occ.data).shape
    regions = yaml.safe_load((out / "regions.yaml").read_text())["regions"]
    assert regions and all(r["label"] in LABELS for r in regions)
    values = meta["kind_values"]
    res, (ox, oy) = meta["resolution"], meta["origin"][:2]
    h = img.shape[0]

    def cell_value(x: float, y: float) -> int:
        col, row = int((x - ox) / res), int((y - oy) / res)
        return int(img[h - 1 - row, col])  # the image's first row is the map's top

    for r in regions:
        poly = Polygon(r["polygon"])
        inner = poly.buffer(-2 * res)
        if inner.is_empty:
            continue
        p = inner.representative_point()
        others = [Polygon(o["polygon"]) for o in regions if o is not r]
        if any(o.buffer(res).contains(p) for o in others):
            continue  # a cell of two regions takes one of their kinds
        assert cell_value(p.x, p.y) == values[r["label"]] == r["kind_value"], r["id"]
    union = Polygon(regions[0]["polygon"])
    for r in regions[1:]:
        union = union.union(Polygon(r["polygon"]))
    rows, cols = np.nonzero(img == 0)
    i = len(rows) // 2
    x, y = ox + (cols[i] + 0.5) * res, oy + (h - 1 - rows[i] + 0.5) * res
    assert not union.buffer(-res).contains(Polygon([(x, y), (x + 1e-3, y), (x, y + 1e-3)]))
    assert int((img > 0).sum()) > 0
