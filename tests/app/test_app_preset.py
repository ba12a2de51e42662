"""The app's Preset dropdown and the unused regions' hatching (issue 28), without a browser:
handle values set from Python fire the callbacks synchronously."""

from __future__ import annotations

import numpy as np
import pytest
import shapely
import viser
from shapely.geometry import box

from hcviz.app.scene_geometry import hatch_segments
from hcviz.app.server import AppHandle, build_app
from hcviz.params import preset_params
from hcviz_testkit.app_fixtures import ObservedSource, synthetic_recording_with_store


@pytest.fixture(scope="module")
def app(tmp_path_factory: pytest.TempPathFactory):
    tmp = tmp_path_factory.mktemp("preset")
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    handle = build_app(ObservedSource(synthetic_recording_with_store(tmp / "rec.mcap", 48, seed=1)), server)
    assert handle.wait_until_processed(60)
    yield handle
    handle.stop()


def test_preset_dropdown_sets_the_sliders(app: AppHandle) -> None:
    p, st = app.panels, app.state
    assert p.parameters.preset.value == "paper"
    p.parameters.preset.value = "hcviz"
    hc = preset_params("hcviz")
    assert st.params.preset == "hcviz" and st.params.reasoning == hc.reasoning
    assert st.params.table_rules == hc.table_rules
    assert p.parameters.param_handles["reasoning.reach"].value == pytest.approx(hc.reasoning.reach)
    assert p.parameters.param_handles["reasoning.shape"].value == "reach"
    assert p.parameters.param_handles["reasoning.unused_min_sweeps"].value == hc.reasoning.unused_min_sweeps
    assert st.wait_idle(30)
    usage = st.analysis.summary["usage"]
    assert usage["sweeps"] == len(st.analysis.sweep_ids)
    assert (
        "unused regions (hatched)" in p.metrics.md_score.content
        or "reference" not in st.analysis.summary["regions"]
    )
    p.parameters.param_handles["reasoning.unused_min_sweeps"].value = 200  # more than the recording has
    assert st.wait_idle(30)
    assert st.analysis.summary["usage"]["unused"] == 0
    assert "too little evidence" in st.analysis.summary["usage"]["note"]
    p.parameters.preset.value = "paper"
    assert st.params.reasoning == preset_params("paper").reasoning
    assert p.parameters.param_handles["reasoning.shape"].value == "hull"
    assert st.wait_idle(30)
    assert "usage" not in st.analysis.summary


def test_hatching_lies_inside_the_regions() -> None:
    polys = [box(0, 0, 2, 1), box(3, 0, 4, 3)]
    segs = hatch_segments(polys, 0.05, spacing=0.25)
    assert len(segs) > 10 and np.allclose(segs[:, :, 2], 0.05)
    mids = segs[:, :, :2].mean(axis=1)
    inside = shapely.contains_xy(shapely.union_all(polys).buffer(1e-9), mids[:, 0], mids[:, 1])
    assert inside.all()
    d = segs[:, 1, :2] - segs[:, 0, :2]
    assert np.allclose(np.abs(d[:, 0]), np.abs(d[:, 1]))  # 45° lines
    assert len(hatch_segments([], 0.0)) == 0
