"""AppState without viser: windows, parameters, coalescing, annotations, persistence."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from hcviz.app.references import ReferenceBook, reference_path, regions_from_geojson
from hcviz.app.sources import RecordingSource
from hcviz.app.state import AppState
from hcviz.app.timeline import DAY
from hcviz.errors import GeoJSONError
from hcviz.memory import SQLiteStore
from hcviz.params import Params, perception_hash
from hcviz_testkit.app_fixtures import ObservedSource, copy_recording, synthetic_recording_with_store


@pytest.fixture(scope="module")
def month(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A real recording of 240 synthetic sweeps, its real store holding every sweep's observations."""
    return synthetic_recording_with_store(tmp_path_factory.mktemp("month") / "rec.mcap", 240, seed=0)


@pytest.fixture
def state(tmp_path: Path, month: Path):
    st = AppState(RecordingSource(copy_recording(month, tmp_path)))
    st.start()
    assert st.wait_until_processed(60)
    yield st
    st.stop()


def test_processing_reports_every_sweep_and_second_open_is_instant(tmp_path: Path) -> None:
    # 58 sweeps already in the store; real perception (the shipped detector) runs on the last two.
    rec = synthetic_recording_with_store(tmp_path / "rec.mcap", 60, seed=0, processed=range(58))
    src = ObservedSource(rec)
    seen = []
    st = AppState(src)
    st.on("progress", lambda p: seen.append((p.done, p.running)))
    st.start()
    assert st.wait_until_processed(120)
    assert st.progress.error is None, st.progress.error
    assert src.processed_sweeps == [58, 59]
    assert st.processed == set(range(60))
    store = SQLiteStore.beside(rec, readonly=True)
    try:
        assert store.done_sweep_ids(perception_hash(Params().perception)) == set(range(60))
    finally:
        store.close()
    assert st.progress.finished and not st.progress.running
    assert max(d for d, _ in seen) == 60 and any(r for _, r in seen)
    assert st.analysis is not None and st.analysis.sweep_ids == list(range(60))
    st.stop()
    # Same store, everything done: no perception run at all, the analysis comes at once.
    st2 = AppState(src)
    st2.start()
    assert st2.wait_until_processed(10)
    assert src.process_calls == 1
    assert st2.progress.finished and st2.analysis is not None and st2.analysis.n_regions > 0
    st2.stop()


def test_window_presets_select_sweeps(state: AppState) -> None:
    everything = state.selected_sweep_ids()
    assert len(everything) == 240
    state.apply_preset("first", 3.0)
    first = state.selected_sweep_ids()
    assert 0 < len(first) < 240
    assert all(state.sweep_info(i).start_ns * 1e-9 <= state.t_start + 3 * DAY for i in first)
    state.apply_preset("paper")
    paper = state.selected_sweep_ids()
    assert len(paper) == 16 and len({state.sweep_info(i).waypoint for i in paper}) == 10
    state.wait_idle(10)
    assert state.analysis.sweep_ids == sorted(paper)
    state.set_window_days(1.0, 2.0)
    assert state.preset == "custom"
    assert all(
        state.t_start + DAY - 1 <= state.sweep_info(i).start_ns * 1e-9 <= state.t_start + 2 * DAY + 1
        for i in state.selected_sweep_ids()
    )


def test_tau_p_and_min_area_change_the_regions(state: AppState) -> None:
    state.wait_idle(10)
    base = state.analysis
    assert base.n_expanded > 0 and base.n_regions > 2
    state.set_param("reasoning.tau_p", 3.0)
    state.wait_idle(10)
    wide = state.analysis.n_expanded
    assert wide > base.n_expanded
    state.set_param("reasoning.tau_p", 0.0)
    state.wait_idle(10)
    assert state.analysis.n_expanded < wide
    state.set_param("reasoning.tau_p", 1.0)
    state.set_param("table_rules.min_area", 2.0)
    state.wait_idle(10)
    assert state.analysis.n_regions < base.n_regions
    assert state.analysis.params.table_rules.min_area == 2.0
    state.reset_params()
    state.wait_idle(10)
    assert state.params == Params() and state.analysis.n_regions == base.n_regions


def test_rapid_changes_coalesce_into_few_recomputes(state: AppState) -> None:
    state.wait_idle(10)
    v0 = state.analysis.version
    values = [round(0.05 * i, 2) for i in range(1, 41)]
    for v in values:
        state.set_param("reasoning.tau_p", v)
    state.wait_idle(20)
    assert state.analysis.params.reasoning.tau_p == values[-1]
    assert state.analysis.version - v0 < len(values) / 2


def test_unknown_parameter_and_int_rounding(state: AppState) -> None:
    with pytest.raises(KeyError):
        state.set_param("perception.voxel_size", 0.1)
    state.set_param("reasoning.dbscan_min_samples", 3.0)
    assert state.params.reasoning.dbscan_min_samples == 3 and isinstance(
        state.params.reasoning.dbscan_min_samples, int
    )


def test_params_save_and_load(state: AppState) -> None:
    state.set_param("reasoning.tau_e", 0.3)
    path = state.save_params("p")
    assert path == state.source.recording.parent / "p.params.json" and path.is_file()
    state.reset_params()
    assert state.params.reasoning.tau_e == 0.1
    state.load_params("p")
    assert state.params.reasoning.tau_e == 0.3
    bad = state.param_folder.folder / "bad.params.json"
    bad.write_text("{nope")
    with pytest.raises(Exception, match="bad.params.json"):
        state.load_params("bad")
    assert state.params.reasoning.tau_e == 0.3
    assert any("bad.params.json" in text for _, text in state.messages)


def test_drawing_a_reference_region_saves_it_at_once(state: AppState) -> None:
    ref = reference_path(state.source.recording)
    for x, y in [(1, 1), (3, 1), (3, 3), (9, 9)]:
        state.add_draft_point(x, y)
    state.undo_draft_point()
    region = state.finish_draft("desk A")
    assert region is not None and region.label == "desk A"
    saved = regions_from_geojson(json.loads(ref.read_text()))
    assert [(r.label, len(r.coords)) for r in saved] == [("desk A", 3)]
    state.rename_reference(region.id, "desk B")
    state.move_vertex(region.id, 2, 1.0, 3.0)
    saved = regions_from_geojson(json.loads(ref.read_text()))
    assert saved[0].label == "desk B" and saved[0].coords[2] == (1.0, 3.0)
    assert state.select_at(2.0, 1.5) == region.id
    state.wait_idle(10)
    assert state.analysis.summary["regions"]["reference"] == 1
    state.delete_reference(region.id)
    assert json.loads(ref.read_text())["features"] == [] and state.selected is None


def test_cancel_and_too_few_points(state: AppState) -> None:
    state.add_draft_point(0, 0)
    state.add_draft_point(1, 0)
    assert state.finish_draft() is None
    assert state.draft == [(0.0, 0.0), (1.0, 0.0)]
    state.cancel_draft()
    assert state.draft == [] and state.book.regions == []


def test_import_and_export_geojson(state: AppState) -> None:
    fc = {
        "type": "FeatureCollection",
        "features": [
            {
                "type": "Feature",
                "properties": {"id": "a", "label": "kitchen"},
                "geometry": {"type": "Polygon", "coordinates": [[[0, 0], [2, 0], [2, 2], [0, 2], [0, 0]]]},
            }
        ],
    }
    assert state.import_reference(json.dumps(fc)) == 1
    assert state.import_reference(fc) == 1  # same id again: renamed, both kept
    assert len(state.book.regions) == 2 and len({r.id for r in state.book.regions}) == 2
    out = state.export_reference()
    assert [f["properties"]["label"] for f in out["features"]] == ["kitchen", "kitchen"]
    with pytest.raises(GeoJSONError, match="expected Polygon"):
        state.import_reference(
            {
                "type": "FeatureCollection",
                "features": [{"type": "Feature", "geometry": {"type": "Point", "coordinates": [0, 0]}}],
            }
        )
    assert len(state.book.regions) == 2


def test_broken_reference_file_is_kept_aside(tmp_path: Path) -> None:
    ref = tmp_path / "rec.reference.geojson"
    ref.write_text('{"type": "FeatureCollection", "features": [')
    book = ReferenceBook(ref)
    assert book.regions == [] and book.problems and "kept aside" in book.problems[0]
    aside = list(tmp_path.glob("rec.reference.geojson.broken-*"))
    assert len(aside) == 1 and aside[0].read_text().startswith('{"type"')
    assert not ref.exists()
    src = RecordingSource(synthetic_recording_with_store(tmp_path / "rec.mcap", 10, seed=0))
    ref.write_text('{"type": "Feature"}')
    st = AppState(src)
    assert st.messages and st.messages[0][0] == "warning"
    assert len(list(tmp_path.glob("rec.reference.geojson.broken-*"))) == 2


def test_exports(state: AppState) -> None:
    state.wait_idle(10)
    paths = state.export_files()
    regions = json.loads(paths["regions"].read_text())
    summary = json.loads(paths["summary"].read_text())
    assert len(regions["features"]) == state.analysis.n_regions
    assert summary["regions"]["generated"] == state.analysis.n_regions
    assert {"person_detections", "peaks", "within", "near", "outside", "coverage"} <= set(summary["density"])
    assert summary["parameters"]["reasoning"]["tau_p"] == 1.0


def test_play_grows_the_window(state: AppState) -> None:
    state.play_interval_s = 0.01
    state.play_step_days = 5.0
    windows = []
    state.on("window", lambda w, _p: windows.append(w[1]))
    state.play()
    deadline = time.monotonic() + 10
    while state.playing and time.monotonic() < deadline:
        time.sleep(0.02)
    assert not state.playing
    assert windows == sorted(windows) and len(windows) >= 6
    assert windows[-1] == pytest.approx(state.t_end)
    assert state.current_sweep == state.window_sweep_ids()[-1]


def test_killed_while_drawing_keeps_every_finished_edit(tmp_path: Path) -> None:
    rec = synthetic_recording_with_store(tmp_path / "rec.mcap", 5, seed=0)
    script = textwrap.dedent(f"""
        import sys, time
        from hcviz.app.sources import RecordingSource
        from hcviz.app.state import AppState
        st = AppState(RecordingSource({str(rec)!r}))
        for k in range(3):
            for x, y in [(k, 0), (k + 1, 0), (k + 1, 1)]:
                st.add_draft_point(x, y)
            st.finish_draft(f"r{{k}}")
        st.add_draft_point(50, 50)  # an unfinished polygon
        st.add_draft_point(51, 50)
        print("ready", flush=True)
        time.sleep(60)
    """)
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[2]))
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True, env=env)
    try:
        assert proc.stdout.readline().strip() == "ready"
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
    saved = regions_from_geojson(json.loads((tmp_path / "rec.reference.geojson").read_text()))
    assert [r.label for r in saved] == ["r0", "r1", "r2"]
    assert not list(tmp_path.glob(".rec.reference.geojson.*.tmp"))
