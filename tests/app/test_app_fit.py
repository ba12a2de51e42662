"""The app's "Fit to my references" without a browser: a real viser server, a real recording and
store of the synthetic office built to need τp in a narrow range, handle values set from Python."""

from __future__ import annotations

import threading
from pathlib import Path

import pytest

from hcviz.analysis import regions_geojson_from_polygons, write_geojson
from hcviz.app.fitting import FITTED_NODE
from hcviz.app.references import reference_path
from hcviz.app.server import AppHandle
from hcviz.params import Params
from hcviz_testkit.app_fixtures import processed_app
from hcviz_testkit.tune_office import good_reference, tau_p_window, write_office_recording


@pytest.fixture
def app(tmp_path: Path):
    rec = write_office_recording(tmp_path / "office.mcap", seed=1)
    polys = good_reference(rec.with_suffix(".hcdb"), list(range(8)))
    write_geojson(
        reference_path(rec), regions_geojson_from_polygons([(f"r{i}", p, {}) for i, p in enumerate(polys)])
    )
    handle = processed_app(rec, processed_s=60, idle_s=20)
    yield handle
    handle.stop()


def _scene_has(app: AppHandle, name: str) -> bool:
    return app.server.scene.get_handle_by_name(name) is not None


def test_fit_runs_in_the_background_and_applies_only_on_confirmation(app: AppHandle) -> None:
    panel, state = app.fit, app.state
    assert panel.apply.disabled and panel.discard.disabled
    panel.trials.value = 80
    caller = threading.get_ident()
    threads: list[int] = []
    panel.job.on_change(lambda s: threads.append(threading.get_ident()) if s.phase == "running" else None)
    panel.start.value = True  # the button's callback returns at once: the search runs elsewhere
    assert panel.job.wait(120)
    assert any(t != caller for t in threads), "progress came from the fit thread"
    s = panel.job.status
    assert s.phase == "done" and s.result is not None
    assert state.params == Params(), "nothing applied before confirmation"
    r = s.result
    assert r.after_score.mean_iou > r.before_score.mean_iou + 0.2
    assert r.after_score.covered == r.after_score.reference
    assert "| current |" in panel.md.content and "| fitted |" in panel.md.content
    assert f"{r.after_score.mean_iou:.3f}" in panel.md.content
    assert not panel.apply.disabled and _scene_has(app, FITTED_NODE)
    assert len(r.after_regions) == len(r.before_regions) == 3

    panel.show_fitted.value = False
    assert not _scene_has(app, FITTED_NODE)
    panel.show_fitted.value = True
    assert _scene_has(app, FITTED_NODE)

    panel.apply.value = True
    v = r.fit.values
    lo, hi = tau_p_window(v["reasoning.tau_e"], v["reasoning.tau_e_mode"])
    assert lo <= state.params.reasoning.tau_p < hi
    assert state.params.reasoning == r.after.reasoning and state.params.table_rules == r.after.table_rules
    assert app.panels.parameters.param_handles["reasoning.tau_p"].value == pytest.approx(
        state.params.reasoning.tau_p, abs=0.01
    )
    assert state.wait_idle(20)
    assert state.analysis.analysis.score.mean_iou == pytest.approx(r.after_score.mean_iou)
    assert panel.apply.disabled and not _scene_has(app, FITTED_NODE)


def test_discard_keeps_the_parameters(app: AppHandle) -> None:
    panel = app.fit
    panel.trials.value = 10
    panel.start.value = True
    assert panel.job.wait(60) and panel.job.status.phase == "done"
    panel.discard.value = True
    assert app.state.params == Params()
    assert panel.job.status.result is None and panel.apply.disabled
    assert not _scene_has(app, FITTED_NODE)


def test_no_reference_regions_no_fit(app: AppHandle) -> None:
    for r in app.state.book.snapshot():
        app.state.delete_reference(r.id)
    app.fit.start.value = True
    assert not app.fit.job.running and app.fit.job.status.phase == "idle"
    assert any("draw or load reference regions first" in text for _, text in app.state.messages)
