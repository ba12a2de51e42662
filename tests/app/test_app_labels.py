"""The region labels in the app without a browser: a real viser server and app on the desk
recording, driven by setting handle values and calling the click handlers from Python; and the
reference kinds read from a user's GeoJSON."""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace

import pytest

from hcviz.analysis.geojson import read_region_features, reasoning_to_geojson
from hcviz.analysis.labels import LABELS
from hcviz.analysis.objects import objects_by_region, office_objects
from hcviz.app.panel_base import NO_REGION
from hcviz.app.server import AppHandle
from hcviz.errors import GeoJSONError
from hcviz_testkit.app_fixtures import processed_app
from hcviz_testkit.profile_data import DESK, desk_recording


@pytest.fixture(scope="module")
def app(tmp_path_factory: pytest.TempPathFactory):
    handle = processed_app(desk_recording(tmp_path_factory.mktemp("labels") / "desk.mcap", days=3))
    yield handle
    handle.stop()


def _features(path: Path) -> list[dict]:
    return json.loads(path.read_text())["features"] if path.exists() else []


def test_click_shows_the_label_and_evidence_and_a_correction_is_saved_and_scored(app: AppHandle) -> None:
    view = app.labels
    assert view is not None
    a = app.state.analysis
    assert a is not None and a.reasoning.regions
    # the labels are regions.geojson's (the export's own path through the objects)
    objects = objects_by_region(office_objects(a.batch), a.reasoning.regions)
    exported = {
        str(f["id"]): f["properties"] for f in reasoning_to_geojson(a.reasoning, objects=objects)["features"]
    }
    assert {rid: lab.label for rid, lab in a.labels.items()} == {
        rid: exported[rid]["label"] for rid in a.labels
    }
    for kind in LABELS:
        assert kind in view.legend.content
    assert view.click(DESK[0] + 10.0, DESK[1]) is None and view.region.value == NO_REGION
    assert view.save.disabled
    view.click_event(SimpleNamespace(ray_origin=(DESK[0], DESK[1], 10.0), ray_direction=(0.0, 0.0, -1.0)))
    rid = view.region.value
    assert rid != NO_REGION and not view.save.disabled
    props = exported[rid]
    md = view.md.content
    assert props["label"] in md and f"{props['label_confidence']:.2f}" in md
    assert str(props["label_evidence"]["rule"]) in md
    assert f"chair_clusters {props['label_evidence']['chair_clusters']}" in md
    assert view.kind.value == props["label"]
    assert "label accuracy: –" in view.score.content

    # a wrong kind: saved at once as a reference region with the region's outline and that kind
    ref = app.state.book.path
    assert ref is not None and not _features(ref)
    wrong = next(k for k in LABELS if k != props["label"])
    view.kind.value = wrong
    view.save.value = True  # a press of "Save label correction" (the handler runs synchronously)
    feats = _features(ref)
    assert [f["properties"]["kind"] for f in feats] == [wrong]
    assert read_region_features(ref)[0].polygon.equals_exact(
        next(r.polygon for r in a.reasoning.regions if str(r.id) == rid), 1e-6
    )
    assert app.state.wait_idle(60)
    scores = app.state.analysis.label_scores
    assert scores["accuracy"] == 0.0 and scores["regions_scored"] == 1
    assert scores["confusion"] == {wrong: {props["label"]: 1}}
    assert view.score.content.startswith("label accuracy: 0%")

    # the right kind: the same reference region (the one the region covers) gets it
    view.click_event(SimpleNamespace(ray_origin=(DESK[0], DESK[1], 10.0), ray_direction=(0.0, 0.0, -1.0)))
    view.kind.value = props["label"]
    view.save.value = True
    feats = _features(ref)
    assert [f["properties"]["kind"] for f in feats] == [props["label"]]
    assert app.state.wait_idle(60)
    assert app.state.analysis.label_scores["accuracy"] == 1.0
    assert view.score.content.startswith("label accuracy: 100%")


def test_reference_kinds_in_a_user_geojson(tmp_path: Path) -> None:
    ring = [[0, 0], [2, 0], [2, 1], [0, 1], [0, 0]]

    def write(kinds: list[object]) -> Path:
        p = tmp_path / "ref.geojson"
        feats = [
            {
                "type": "Feature",
                "properties": {"kind": k},
                "geometry": {"type": "Polygon", "coordinates": [ring]},
            }
            for k in kinds
        ]
        p.write_text(json.dumps({"type": "FeatureCollection", "features": feats}))
        return p

    assert [f.kind for f in read_region_features(write(["meeting", "reference", None]))] == [
        "meeting",
        None,
        None,
    ]
    with pytest.raises(
        GeoJSONError, match=r"feature 1: kind must be one of workstation.*\(got 'ballroom'\)"
    ) as e:
        read_region_features(write(["kitchen", "ballroom"]))
    assert "\n" not in str(e.value)
