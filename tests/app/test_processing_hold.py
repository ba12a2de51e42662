"""Perception's batches give way to the sliders (no browser): a batch of stored sweeps that falls
due while the user moves a slider is applied only once the sliders rest (and never held back past
``MAX_HOLD_S``); with the hold off (the path before) it is applied when due."""

from __future__ import annotations

import time
from collections.abc import Iterator
from types import SimpleNamespace

import pytest

from hcviz.app import processing
from hcviz.app.sources import RecordingSource
from hcviz.app.state import AppState
from hcviz_testkit.app_fixtures import synthetic_recording_with_store

TAU_P = "reasoning.tau_p"


@pytest.fixture
def state(tmp_path_factory: pytest.TempPathFactory) -> Iterator[AppState]:
    rec = synthetic_recording_with_store(tmp_path_factory.mktemp("hold") / "rec.mcap", 40, seed=0)
    st = AppState(RecordingSource(rec))
    st.start(process=False)
    assert st.wait_idle(30)
    yield st
    st.stop()


def _sweep(state: AppState, k: int) -> None:
    """Perception reports the k-th sweep of the recording stored."""
    sid = int(state.index[k].sweep_id)
    state._processing._on_sweep(SimpleNamespace(sweep_id=sid), k + 1, len(state.index))


def _until(cond, timeout: float = 5.0) -> bool:
    deadline = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.02)
    return True


def test_a_batch_waits_for_the_sliders_to_rest(state: AppState) -> None:
    proc = state._processing
    proc.apply_every_s, proc.hold_after_params_s = 0.2, 0.6
    _sweep(state, 0)
    assert proc.applied_batches == 1  # the first sweep of a run: at once
    state.set_param(TAU_P, 1.5)  # the user moves a slider
    time.sleep(0.25)  # the next batch is due now...
    _sweep(state, 1)
    time.sleep(0.2)
    assert proc.applied_batches == 1 and proc.held_batches == 1  # ...but waits for the slider
    state.set_param(TAU_P, 1.6)  # still moving: it waits on
    time.sleep(0.4)
    assert proc.applied_batches == 1
    assert _until(lambda: proc.applied_batches == 2, 3.0)  # the slider rested: applied
    assert state.wait_idle(30)


def test_a_user_who_keeps_moving_still_gets_the_sweeps(
    state: AppState, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(processing, "MAX_HOLD_S", 0.5)
    proc = state._processing
    proc.apply_every_s, proc.hold_after_params_s = 0.1, 1.0
    _sweep(state, 0)
    state.set_param(TAU_P, 1.2)
    time.sleep(0.15)
    _sweep(state, 1)
    started = time.monotonic()
    for k in range(12):  # a slider moved every 0.1 s for 1.2 s
        state.set_param(TAU_P, 1.3 + 0.05 * k)
        time.sleep(0.1)
        if proc.applied_batches == 2:
            break
    assert proc.applied_batches == 2 and time.monotonic() - started < 1.0  # held ≤ MAX_HOLD_S
    assert state.wait_idle(30)


def test_without_the_hold_a_batch_is_applied_when_due(state: AppState) -> None:
    proc = state._processing
    proc.apply_every_s, proc.hold_after_params_s = 0.2, 0.0  # the path before
    _sweep(state, 0)
    state.set_param(TAU_P, 1.5)
    time.sleep(0.25)
    _sweep(state, 1)
    assert proc.applied_batches == 2 and proc.held_batches == 0
    assert state.wait_idle(30)
