"""The GUI without a browser: set the viser handles' values from Python (callbacks fire
synchronously in viser's value setter: ``_GuiInputHandle.value.setter`` loops over
``update_cb``), then check the state, the scene and the other handles."""

from __future__ import annotations

import json

import numpy as np
import pytest
import viser

from hcviz.app.controls import LAYERS
from hcviz.app.panel_base import NO_REGION, floor_point
from hcviz.app.scene import ROOT
from hcviz.app.scene_geometry import polygon_segments, polygon_triangles
from hcviz.app.server import AppHandle, build_app
from hcviz.params import Params
from hcviz_testkit.app_fixtures import ObservedSource, synthetic_recording_with_store


@pytest.fixture(scope="module")
def app(tmp_path_factory: pytest.TempPathFactory):
    tmp = tmp_path_factory.mktemp("gui")
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    # A real recording of 240 synthetic sweeps with its real store (every sweep already processed).
    handle = build_app(ObservedSource(synthetic_recording_with_store(tmp / "rec.mcap", 240, seed=0)), server)
    assert handle.wait_until_processed(60)
    yield handle
    handle.stop()


def settle(app: AppHandle) -> None:
    assert app.state.wait_idle(20)


def test_binds_to_loopback(app: AppHandle) -> None:
    assert app.url.startswith("http://127.0.0.1:")


def test_metrics_show_counts(app: AppHandle) -> None:
    settle(app)
    p = app.panels
    n = app.state.analysis.n_regions
    assert p.metrics.md_regions.content == f"regions: {n}" and n > 0
    assert p.metrics.md_expanded.content == f"expanded regions: {app.state.analysis.n_expanded}"
    assert "chair clusters" in p.metrics.md_counts.content and "density peaks:" in p.metrics.md_peaks.content
    assert p.recording.progress.value == pytest.approx(100.0)


def test_sliders_redraw_regions(app: AppHandle) -> None:
    p = app.panels
    p.parameters.param_handles["reasoning.tau_p"].value = 3.0
    assert app.state.params.reasoning.tau_p == 3.0  # the callback ran synchronously
    settle(app)
    wide = app.state.analysis.n_expanded
    p.parameters.param_handles["reasoning.tau_p"].value = 0.0
    settle(app)
    assert app.state.analysis.n_expanded < wide
    assert p.metrics.md_expanded.content == f"expanded regions: {app.state.analysis.n_expanded}"
    before = app.state.analysis.n_regions
    p.parameters.param_handles["table_rules.min_area"].value = 1.5
    settle(app)
    assert app.state.analysis.n_regions < before
    assert p.metrics.md_regions.content == f"regions: {app.state.analysis.n_regions}"
    # The scene's regions mesh follows: one fan per (convex) region.
    assert app.layers.analysis.redraws and app.layers.analysis.redraws[-1][0] == app.state.analysis.version
    p.parameters.param_handles["reasoning.tau_e_mode"].value = "buffer"
    assert app.state.params.reasoning.tau_e_mode == "buffer"
    p.parameters.reset_params.value = True  # a button: the setter fires on_click
    settle(app)
    assert app.state.params == Params()
    assert p.parameters.param_handles["table_rules.min_area"].value == pytest.approx(0.3)
    assert p.parameters.param_handles["reasoning.tau_e_mode"].value == "scale"


def test_state_changes_show_in_the_handles(app: AppHandle) -> None:
    app.state.set_param("reasoning.dbscan_eps", 0.9)
    assert app.panels.parameters.param_handles["reasoning.dbscan_eps"].value == pytest.approx(0.9)
    app.state.reset_params()
    assert app.panels.parameters.param_handles["reasoning.dbscan_eps"].value == pytest.approx(0.6)


def test_layer_checkboxes_toggle_scene_roots(app: AppHandle) -> None:
    assert (
        set(app.panels.view.layer_boxes) == set(app.state.layers) == {n for n, _l, _d in LAYERS} - {"truth"}
    )
    for name in app.state.layers:
        box = app.panels.view.layer_boxes[name]
        box.value = not box.value
        assert app.layers.scene.roots[name].visible == box.value == app.state.layers[name]
        box.value = not box.value
    app.panels.view.layer_boxes["heatmap"].value = True
    assert app.layers.scene.roots["heatmap"].visible
    assert app.server.scene.get_handle_by_name(f"{ROOT}/heatmap/image") is not None


def test_time_presets_and_window(app: AppHandle) -> None:
    p = app.panels
    p.time.preset_paper.value = True
    assert app.state.preset == "paper" and len(app.state.selected_sweep_ids()) == 16
    assert p.time.md_window.content.startswith("the paper's 16-sweep subset: 16 sweeps")
    settle(app)
    assert "| sweeps used | 16 |" in p.metrics.md_counts.content
    p.time.first_days.value = 2.0
    p.time.preset_first.value = True
    assert app.state.preset == "first"
    assert p.time.window.value == pytest.approx((0.0, 2.0))
    p.time.window.value = (1.0, 5.0)
    assert app.state.preset == "custom"
    assert app.state.window[0] == pytest.approx(app.state.t_start + 86400.0)
    p.time.preset_all.value = True
    settle(app)
    assert len(app.state.analysis.sweep_ids) == 240


def test_sweep_scrubber_uploads_once_then_toggles(app: AppHandle) -> None:
    p, src = app.panels, app.state.source
    p.time.sweep.value = 5
    assert app.state.current_sweep == 5
    _wait(lambda: 5 in app.layers.sweeps.nodes)
    reads = src.read_calls
    p.time.sweep.value = 6
    _wait(lambda: 6 in app.layers.sweeps.nodes)
    p.time.sweep.value = 5  # already uploaded: only visibility changes, no new read
    cloud5, frusta5 = app.layers.sweeps.nodes[5]
    cloud6, _ = app.layers.sweeps.nodes[6]
    assert cloud5.visible and frusta5.visible and not cloud6.visible
    assert src.read_calls == reads + 1
    assert "sweep 5 at `WayPoint6`" in p.time.md_sweep.content


def test_drawing_with_floor_clicks(app: AppHandle) -> None:
    p, st = app.panels, app.state
    p.annotation.mode.value = "draw"
    assert p.annotation.click_registered
    for xy in [(1.0, 1.0), (4.0, 1.0), (4.0, 4.0), (7.0, 7.0)]:
        p.annotation.handle_floor_click(*xy)
    assert p.annotation.md_draft.content == "drawing: 4 point(s)"
    p.annotation.undo.value = True
    p.annotation.label.value = "meeting"
    p.annotation.finish.value = True
    ref = st.book.path
    fc = json.loads(ref.read_text())
    assert [f["properties"]["label"] for f in fc["features"]] == ["meeting"]
    assert len(fc["features"][0]["geometry"]["coordinates"][0]) == 4  # closed ring of 3 points
    rid = fc["features"][0]["properties"]["id"]
    assert p.annotation.selected.value == rid and rid in p.annotation.selected.options
    p.annotation.rename_to.value = "meeting room"
    p.annotation.rename.value = True
    assert json.loads(ref.read_text())["features"][0]["properties"]["label"] == "meeting room"
    # Move a vertex through the transform-controls gizmo.
    p.annotation.vertex.value = 1
    p.annotation.move_vertex.value = True
    assert app.layers.references.gizmo is not None
    assert tuple(app.layers.references.gizmo.position[:2]) == pytest.approx((4.0, 1.0))
    st.move_vertex(rid, 1, 5.0, 1.0)
    assert json.loads(ref.read_text())["features"][0]["geometry"]["coordinates"][0][1] == [5.0, 1.0]
    p.annotation.move_vertex.value = False
    assert app.layers.references.gizmo is None
    # Select mode: a click inside selects, a click outside clears.
    p.annotation.mode.value = "select"
    p.annotation.handle_floor_click(15.0, 14.0)
    assert st.selected is None and p.annotation.selected.value == NO_REGION
    p.annotation.handle_floor_click(3.0, 1.5)
    assert st.selected == rid
    settle(app)
    assert "reference covered:" in p.metrics.md_score.content and "/ 1" in p.metrics.md_score.content
    p.annotation.delete.value = True
    assert json.loads(ref.read_text())["features"] == []
    p.annotation.mode.value = "navigate"
    assert not p.annotation.click_registered


def test_export_buttons_write_files(app: AppHandle) -> None:
    settle(app)
    app.panels.export.export_regions.value = True
    out = app.state.export_dir()
    regions = json.loads((out / "regions.geojson").read_text())
    assert len(regions["features"]) == app.state.analysis.n_regions
    app.panels.export.export_summary.value = True
    assert (
        json.loads((out / "summary.json").read_text())["regions"]["generated"] == app.state.analysis.n_regions
    )


def test_save_and_load_parameter_buttons(app: AppHandle) -> None:
    p = app.panels
    p.parameters.params_file.value = "gui-test"
    p.parameters.param_handles["reasoning.tau_e"].value = 0.25
    p.parameters.save_params.value = True
    saved = app.state.source.recording.parent / "gui-test.params.json"
    assert json.loads(saved.read_text())["reasoning"]["tau_e"] == 0.25
    p.parameters.reset_params.value = True
    assert app.state.params.reasoning.tau_e == 0.1
    p.parameters.load_params.value = True
    assert (
        app.state.params.reasoning.tau_e == 0.25
        and p.parameters.param_handles["reasoning.tau_e"].value == 0.25
    )
    p.parameters.reset_params.value = True


def test_geometry_helpers() -> None:
    from shapely.geometry import Polygon

    square = Polygon([(0, 0), (1, 0), (1, 1), (0, 1)])
    ell = Polygon([(0, 0), (2, 0), (2, 1), (1, 1), (1, 2), (0, 2)])
    v, f = polygon_triangles([square, ell], 0.5)
    area = 0.0
    for tri in v[f]:
        (ax, ay), (bx, by), (cx, cy) = tri[:, :2]
        area += abs((bx - ax) * (cy - ay) - (by - ay) * (cx - ax)) / 2
    assert area == pytest.approx(1.0 + 3.0) and np.all(v[:, 2] == 0.5)
    segs = polygon_segments([square], 0.1)
    assert segs.shape == (4, 2, 3)
    assert floor_point((0, 0, 10), (0.6, 0, -0.8)) == pytest.approx((7.5, 0.0))
    assert floor_point((0, 0, 10), (0, 0, 1)) is None


def _wait(cond, timeout: float = 10.0) -> None:
    import time

    deadline = time.monotonic() + timeout
    while not cond():
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.02)


def test_viewpoints_layer_draws_best_poses_and_the_cover(app: AppHandle) -> None:
    """Off by default; switched on it computes (in a worker) each region's best poses on the
    recording's map and the greedy cover, and draws them under /hcviz/viewpoints."""
    import math

    from hcviz.app.scene_geometry import viewpoint_segments

    assert not app.state.layers["viewpoints"] and not app.layers.scene.roots["viewpoints"].visible
    settle(app)
    app.panels.view.layer_boxes["viewpoints"].value = True
    regions = app.state.analysis.reasoning.regions
    ids = [str(r.id) for r in regions]
    _wait(
        lambda: (
            app.layers.analysis.viewpoints is not None
            and [r.region_id for r in app.layers.analysis.viewpoints.regions] == ids
        ),
        120,
    )
    result = app.layers.analysis.viewpoints
    assert result.cover and all(v > 0 for v in result.covered_fraction.values())
    for name in ("best", "cover", "cover_points"):
        assert app.server.scene.get_handle_by_name(f"{ROOT}/viewpoints/{name}") is not None
    occ = app.state.source.read_map()
    for r in result.regions:  # every drawn pose stands on a free cell of the map
        for v in r.best:
            col = int((v.x - occ.origin_xy[0]) / occ.resolution)
            row = int((v.y - occ.origin_xy[1]) / occ.resolution)
            assert occ.data[row, col] == 0
    # the drawing: an arrow along the yaw and the two edges of the field of view, on the floor
    segs = viewpoint_segments([[1.0, 2.0, math.pi / 2, 0.9]], 60.0, 0.1, length=0.5)
    assert segs.shape == (5, 2, 3) and np.all(segs[:, :, 2] == pytest.approx(0.1))
    assert segs[0, 0] == pytest.approx([1.0, 2.0, 0.1]) and segs[0, 1] == pytest.approx([1.0, 2.5, 0.1])
    for edge, angle in zip(segs[3:], (math.radians(60), math.radians(120))):
        d = edge[1, :2] - edge[0, :2]
        assert math.atan2(d[1], d[0]) == pytest.approx(angle)
    app.panels.view.layer_boxes["viewpoints"].value = False
    assert not app.layers.scene.roots["viewpoints"].visible
