"""What the demo shows, without a browser: clouds clipped under the ceiling (a slider), the floor
framed, and the truth's reference regions as a layer with one click to score against them.

A real simulated recording (the replica office, the ``complete`` pattern, which looks up at the
ceiling) goes through real perception in the app; the GUI handles are set from Python (their
callbacks fire synchronously) and the uploaded scene nodes are read back.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import numpy as np
import pytest
import viser

from hcviz.app.scene import ROOT
from hcviz.app.server import AppHandle, build_app
from hcviz.app.sources import RecordingSource
from hcviz.app.state import AppState
from hcviz.app.view import (
    DEFAULT_CLIP_HEIGHT,
    ceiling_height,
    clip_for_ceiling,
    floor_camera,
    project,
)
from hcviz.cli import main
from hcviz.errors import HcvizError
from hcviz.workflows.sweeps import fused_cloud
from hcviz_testkit.app_fixtures import ObservedSource, synthetic_recording_with_store
from hcviz_testkit.replica import simulate_small_replica


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("demo-view") / "office.mcap"
    return simulate_small_replica(out, sweeps=2, width=160, height=120, workers=1, pattern="complete")


@pytest.fixture(scope="module")
def app(recording: Path):
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    handle = build_app(ObservedSource(recording), server)
    assert handle.wait_until_processed(300)
    assert handle.state.progress.error is None, handle.state.progress.error
    _wait(lambda: handle.state.current_sweep in handle.layers.sweeps.nodes)
    yield handle
    handle.stop()


def _truth(recording: Path) -> dict:
    return json.loads(recording.with_suffix(".truth.json").read_text())


def _uploaded(app: AppHandle) -> tuple[np.ndarray, np.ndarray]:
    """The current sweep's cloud as uploaded to the browsers, and the whole fused cloud of the
    sweep computed here independently (read again from the recording)."""
    sid = app.state.current_sweep
    cloud, _frusta = app.layers.sweeps.nodes[sid]
    sweep = RecordingSource(app.state.source.recording).read_sweep(sid)
    whole, _cols = fused_cloud(sweep, app.layers.sweeps.stride(sweep))
    return np.asarray(cloud.points, np.float64), whole


def test_default_clip_is_under_the_ceiling_and_above_the_tables(app: AppHandle, recording: Path) -> None:
    truth = _truth(recording)
    ceiling = max(w["height"] for w in truth["walls"])  # the simulator's world model
    tables = max(t["height"] for t in truth["tables"] + truth["surfaces"])
    st = app.state
    assert st.ceiling == pytest.approx(ceiling, abs=0.1), "measured in the cloud, not read from the world"
    assert st.clip_auto and tables < st.clip_height < ceiling
    assert app.panels.view.clip.value == pytest.approx(st.clip_height)
    shown, whole = _uploaded(app)
    assert whole[:, 2].max() > ceiling - 0.1, "the sweep did see its ceiling"
    assert shown[:, 2].max() <= st.clip_height + 2e-3  # float16 upload
    assert (np.abs(shown[:, 2] - 0.72) < 0.1).sum() > 100, "the table tops are still drawn"


def test_the_slider_clips_clouds_without_recomputing(app: AppHandle) -> None:
    st, p, src = app.state, app.panels, app.state.source
    assert st.wait_idle(30)
    version, reads, runs = st.analysis.version, src.read_calls, dict(st.analyser.runs)
    p.view.clip.value = 1.0
    assert st.clip_height == 1.0 and not st.clip_auto  # the callback ran synchronously
    shown, whole = _uploaded(app)
    below = np.sort(whole[whole[:, 2] <= 1.0, 2])
    assert 0 < len(below) < len(whole)
    assert len(shown) == len(below), "every point under the clip is kept, none above"
    assert np.allclose(np.sort(shown[:, 2]), below, atol=2e-3)
    everything = app.server.scene.get_handle_by_name(f"{ROOT}/cloud_all/points")
    assert np.asarray(everything.points, np.float64)[:, 2].max() <= 1.0 + 2e-3, "the all-sweeps cloud too"
    assert "set by hand" in p.view.md_clip.content
    time.sleep(0.3)
    assert st.analysis.version == version and dict(st.analyser.runs) == runs, "no recompute"
    assert src.read_calls == reads and src.process_calls == 1, "no re-read, no perception"
    # Raising it brings the points back; "Clip under the ceiling" goes back to the measured default.
    p.view.clip.value = 5.0
    assert len(_uploaded(app)[0]) == len(whole)
    p.view.clip_ceiling.value = True
    assert st.clip_auto and st.clip_height == clip_for_ceiling(st.ceiling)
    assert p.view.clip.value == pytest.approx(st.clip_height)
    # A value outside the slider's range is refused with one line naming the control.
    with pytest.raises(HcvizError, match="Clip clouds above"):
        st.set_clip_height(float("nan"))
    assert st.clip_height == clip_for_ceiling(st.ceiling) and st.clip_auto


def test_ceiling_from_a_cloud() -> None:
    rng = np.random.default_rng(0)
    floor = np.column_stack([rng.uniform(0, 6, (4000, 2)), rng.normal(0, 0.01, 4000)])
    walls = np.column_stack([np.zeros(3000), rng.uniform(0, 6, 3000), rng.uniform(0, 3.1, 3000)])
    table = np.column_stack([rng.uniform(2, 3, (800, 2)), np.full(800, 0.75)])
    ceiling = np.column_stack([rng.uniform(0, 6, (3000, 2)), rng.normal(3.1, 0.01, 3000)])
    lamp = np.column_stack([rng.uniform(3, 3.2, (3000, 2)), np.full(3000, 2.6)])  # dense but small
    assert ceiling_height(np.vstack([floor, walls, table, lamp])) is None  # never looked up
    assert ceiling_height(np.vstack([floor, walls, table, lamp, ceiling])) == pytest.approx(3.1, abs=0.03)
    assert clip_for_ceiling(None) == DEFAULT_CLIP_HEIGHT
    assert clip_for_ceiling(3.1) == pytest.approx(2.9)


def test_the_camera_frames_the_whole_floor() -> None:
    bounds = (-3.0, 2.0, 22.0, 17.0)
    corners = np.array([[x, y, 0.0] for x in (bounds[0], bounds[2]) for y in (bounds[1], bounds[3])])
    for aspect, share in ((1400 / 900, 0.7), (0.6, 0.45), (2.4, 0.85)):
        fov = math.radians(75.0)
        pos, look = floor_camera(bounds, fov, aspect, share)
        assert pos[2] > 2.5 and look[2] == pytest.approx(0.0), "from above the ceiling, at the floor"
        uv = project(corners, np.asarray(pos))
        ty = math.tan(fov / 2)
        tx = ty * aspect
        sx = (uv[:, 0] + tx) / (2 * tx)  # 0 = the page's left edge, 1 = its right edge
        assert sx.min() > 0.0 and sx.max() < share, "all of the floor left of the GUI panel"
        assert np.abs(uv[:, 1]).max() < ty
        assert sx.max() - sx.min() > 0.5 * share or np.ptp(uv[:, 1]) > ty, "and not lost in the distance"


def test_the_map_sets_the_initial_camera(app: AppHandle) -> None:
    occ = app.state.source.read_map()
    known = np.argwhere(occ.data != -1)
    x0, y0 = (
        occ.origin_xy[0] + known[:, 1].min() * occ.resolution,
        occ.origin_xy[1] + known[:, 0].min() * occ.resolution,
    )
    assert app.layers.floor.bounds[:2] == pytest.approx((x0, y0))
    pos, look = app.layers.floor.camera_pose()
    assert np.allclose(app.server.initial_camera.position, pos)
    assert np.allclose(app.server.initial_camera.look_at, look)


def test_truth_references_layer_and_score_match_evaluate(
    app: AppHandle, recording: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    st, p = app.state, app.panels
    truth = _truth(recording)
    assert [r.id for r in st.truth_references] == [r["id"] for r in truth["reference_regions"]]
    assert "truth" in p.view.layer_boxes and not st.layers["truth"], "offered, off by default"
    assert app.server.scene.get_handle_by_name(f"{ROOT}/truth/outline") is not None
    # The user's own reference region stays as it is.
    for xy in [(1.0, 1.0), (3.0, 1.0), (3.0, 3.0)]:
        st.add_draft_point(*xy)
    mine = st.finish_draft("mine")
    saved = st.book.path.read_text()
    assert st.wait_idle(30)
    assert "/ 1" in p.metrics.md_score.content and "your reference regions" in p.metrics.md_score.content
    p.metrics.score_truth.value = True  # one click
    assert st.score_set == "truth" and st.layers["truth"] and app.layers.scene.roots["truth"].visible
    assert p.metrics.score_truth.label == "Score against my reference regions"
    assert st.wait_idle(60)
    capsys.readouterr()
    assert main(["evaluate", str(recording), "--json"]) == 0
    want = json.loads(capsys.readouterr().out)["regions"]
    got = st.analysis.summary["regions"]
    for key in ("reference", "reference_covered", "extra", "generated"):
        assert got[key] == want[key], key
    assert got["mean_iou"] == pytest.approx(want["mean_iou"], abs=1e-9)
    assert want["reference"] == len(truth["reference_regions"]) and want["reference_covered"] > 0
    md = p.metrics.md_score.content
    assert "scored against: truth references" in md
    assert f"reference covered: {want['reference_covered']} / {want['reference']}" in md
    assert f"extra regions: {want['extra']}" in md and f"mean IoU: {want['mean_iou']:.2f}" in md
    assert st.book.path.read_text() == saved and [r.id for r in st.book.snapshot()] == [mine.id]
    # And back to the user's regions.
    p.metrics.score_truth.value = True
    assert st.score_set == "mine" and p.metrics.score_truth.label == "Score against truth references"
    assert st.wait_idle(60)
    assert "/ 1" in p.metrics.md_score.content


def test_no_truth_layer_without_a_truth_file(tmp_path: Path) -> None:
    rec = synthetic_recording_with_store(tmp_path / "real.mcap", 12, seed=1)
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    handle = build_app(RecordingSource(rec), server, process=False)
    try:
        assert handle.state.truth_references == [] and "truth" not in handle.state.layers
        assert "truth" not in handle.panels.view.layer_boxes and handle.panels.metrics.score_truth is None
        assert "truth" not in handle.layers.scene.roots
        _wait(lambda: not handle.layers.sweeps.waypoint_thread.is_alive())  # its uploads done before the stop
        with pytest.raises(HcvizError, match="no truth file"):
            handle.state.set_score_set("truth")
    finally:
        handle.stop()
    # A truth file that does not parse: a warning naming it, and no layer.
    rec.with_suffix(".truth.json").write_text("{not json")
    state = AppState(RecordingSource(rec))
    assert "truth" not in state.layers
    assert any("real.truth.json" in text and "no truth references" in text for _, text in state.messages)


def _wait(cond, timeout: float = 60.0) -> None:
    deadline = time.monotonic() + timeout
    while not cond():
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.05)
