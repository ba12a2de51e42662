"""A recording of one sweep (a few minutes long, well under a tenth of a day) opens in the app."""

from __future__ import annotations

from pathlib import Path

from hcviz.app.security import start_viser
from hcviz.app.server import build_app
from hcviz_testkit.app_fixtures import ObservedSource, synthetic_recording_with_store


def test_one_sweep_recording_opens(tmp_path: Path) -> None:
    rec = synthetic_recording_with_store(tmp_path / "one.mcap", 1, seed=0)
    app = build_app(ObservedSource(rec), start_viser("127.0.0.1", 0))
    try:
        assert app.wait_until_processed(60)
        state, panels = app.state, app.panels
        assert len(state.index) == 1 and state.days() < 0.1
        assert panels.time.first_days.min <= panels.time.first_days.value <= panels.time.first_days.max
        panels.time.preset_first.value = True  # "First N days" on a recording shorter than its minimum
        panels.time.preset_all.value = True
        panels.time.sweep.value = 1  # the scrubber's far end with one sweep
        assert state.wait_idle(20) and state.analysis is not None
        assert state.current_sweep == int(state.index[0].sweep_id)
        assert not state.recompute_errors
    finally:
        app.stop()
