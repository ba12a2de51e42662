"""The one analysis path: the app's recompute and `hcviz process` give the same regions and
metrics (both ask :class:`hcviz.analysis.analyser.Analyser`), and the analyser's stages re-run
only when what they read changed."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pytest
from shapely.geometry import box

from hcviz.analysis.analyser import STAGES, Analyser
from hcviz.app.sources import RecordingSource
from hcviz.app.state import AppState
from hcviz.cli import main
from hcviz.io_util import dumps_json
from hcviz.params import Params
from hcviz.workflows.process import store_for
from hcviz.workflows.sweeps import paper_subset
from hcviz_testkit.app_fixtures import synthetic_recording_with_store

SWEEPS = 48


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Two days of a synthetic replica-like office: a real MCAP and its pre-filled store."""
    return synthetic_recording_with_store(tmp_path_factory.mktemp("analyser") / "rec.mcap", SWEEPS, seed=3)


def _tuned() -> Params:
    p = Params()
    return dataclasses.replace(
        p,
        reasoning=dataclasses.replace(p.reasoning, tau_p=0.6, dbscan_eps=0.5),
        density=dataclasses.replace(p.density, near_tolerance=0.8),
    )


ANALYSIS_KEYS = ("sweeps", "counts", "regions", "density", "verification")


@pytest.mark.parametrize("selection", ["paper", "everything"])
def test_app_recompute_equals_process(recording: Path, tmp_path: Path, selection: str) -> None:
    params = _tuned()
    params_file = tmp_path / "params.json"
    params_file.write_text(dumps_json(params.to_dict(), indent=2))
    n = 6
    argv = ["process", str(recording), "--params", str(params_file), "--out", str(tmp_path / "out")]
    if selection == "paper":
        argv += ["--sweeps", str(n)]
    assert main(argv) == 0
    want_regions = json.loads((tmp_path / "out" / "regions.geojson").read_text())
    want_summary = json.loads((tmp_path / "out" / "summary.json").read_text())

    state = AppState(RecordingSource(recording), params, paper_n=n, reference_file=tmp_path / "none.geojson")
    try:
        state.start(process=False)
        state.apply_preset(selection)
        assert state.wait_idle(60)
        got_regions = json.loads(dumps_json(state.regions_geojson(), indent=1))
        got_summary = json.loads(dumps_json(state.summary(), indent=2, default=str))
    finally:
        state.stop()
    assert want_summary["selected_sweeps"] == sorted(state.analysis.sweep_ids)
    if selection == "paper":
        assert want_summary["selected_sweeps"] == paper_subset(state.index, n)
    assert want_regions["features"], "the selection gives regions"
    assert got_regions == want_regions
    assert {k: got_summary[k] for k in ANALYSIS_KEYS} == {k: want_summary[k] for k in ANALYSIS_KEYS}


def _runs(analyser: Analyser) -> dict[str, int]:
    return {s: analyser.runs[s] for s in STAGES}


def _delta(before: dict[str, int], analyser: Analyser) -> set[str]:
    return {s for s, n in _runs(analyser).items() if n != before[s]}


def test_stage_caches(recording: Path) -> None:
    store = store_for(recording, readonly=True)
    try:
        analyser = Analyser(store)
        p = Params()
        ids = list(range(SWEEPS))
        reference = [box(0.0, 0.0, 4.0, 3.0)]
        first = analyser.analyse(p, ids, reference)
        assert _runs(analyser) == dict.fromkeys(STAGES, 1)
        before = _runs(analyser)
        again = analyser.analyse(p, ids, reference)
        assert _delta(before, analyser) == set()  # nothing changed, nothing re-runs
        assert again.summary == first.summary

        steps = [
            (("reasoning", "tau_p", 0.3), {"regions", "classes", "score"}),
            (("reasoning", "tau_e", 0.2), {"regions", "classes", "score"}),
            (("density", "near_tolerance", 1.5), {"classes"}),
            (("table_rules", "min_area", 0.6), {"tables", "regions", "classes", "score"}),
            (("reasoning", "dbscan_eps", 0.8), {"chairs", "regions", "classes", "score"}),
            (("density", "sigma2", 0.5), {"density", "classes"}),
            (
                ("verification", "max_range", 3.0),
                {"verification", "chairs", "regions", "density", "classes", "score"},
            ),
        ]
        for (section, name, value), stages in steps:
            p = dataclasses.replace(p, **{section: dataclasses.replace(getattr(p, section), **{name: value})})
            before = _runs(analyser)
            analyser.analyse(p, ids, reference)
            assert _delta(before, analyser) == stages, name

        before = _runs(analyser)
        analyser.analyse(p, ids, [reference[0].buffer(0.5)])  # a reference edit: only the score
        assert _delta(before, analyser) == {"score"}

        before = _runs(analyser)
        window = analyser.analyse(p, ids[: SWEEPS // 2], reference)  # a new window: everything again
        assert _delta(before, analyser) == set(STAGES)
        assert window.sweep_ids == ids[: SWEEPS // 2]

        before = _runs(analyser)
        analyser.analyse(p, ids[: SWEEPS // 2], reference, store_version=1)  # the store was written
        assert {"selection", "observations"} <= _delta(before, analyser)
    finally:
        store.close()


def test_app_slider_reruns_only_its_stages(recording: Path, tmp_path: Path) -> None:
    state = AppState(RecordingSource(recording), reference_file=tmp_path / "none.geojson")
    try:
        state.start(process=False)
        assert state.wait_idle(60)
        a = state.analyser
        before = _runs(a)
        state.set_param("reasoning.tau_p", 0.4)
        assert state.wait_idle(60)
        assert _delta(before, a) == {"regions", "classes", "score"}
        before = _runs(a)
        state.set_param("density.near_tolerance", 1.2)
        assert state.wait_idle(60)
        assert _delta(before, a) == {"classes"}
        before = _runs(a)
        state.set_window_days(0.0, 1.0)
        assert state.wait_idle(60)
        assert {"selection", "observations", "tables", "regions", "density"} <= _delta(before, a)
        assert state.analysis.analysis.sweep_ids == sorted(state.selected_sweep_ids())
    finally:
        state.stop()
