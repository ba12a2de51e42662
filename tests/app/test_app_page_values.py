"""Property: whatever values the page sends to the GUI controls, the app reports bad ones and goes on.

viser casts a value arriving over the websocket to the control's type (``float("nan")`` and
``float(1e308)`` pass, any string passes a text box or a dropdown) and then runs the control's
callbacks; setting ``handle.value`` from Python does the same cast and runs them synchronously, so
an exception here is a traceback in the app. After every value: no exception, the parameters are
valid, the window is finite; after all of them a recompute works and nothing was written outside
the recording's folder.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import pytest
import viser
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from hcviz.app.server import AppHandle, build_app
from hcviz.params import Params
from hcviz_testkit.app_fixtures import ObservedSource, synthetic_recording_with_store


@pytest.fixture(scope="module")
def app(tmp_path_factory: pytest.TempPathFactory):
    root = tmp_path_factory.mktemp("page-values")
    (root / "rec").mkdir()
    (root / "victim.txt").write_text("mine\n")
    rec = synthetic_recording_with_store(root / "rec" / "office.mcap", 40, seed=1)
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    handle = build_app(ObservedSource(rec), server)
    assert handle.wait_until_processed(60)
    yield handle
    handle.stop()


def _outside(root: Path) -> dict[str, bytes]:
    out = {}
    for dirpath, _dirs, files in os.walk(root):
        for name in files:
            p = Path(dirpath) / name
            if not p.is_relative_to(root / "rec"):
                out[str(p.relative_to(root))] = p.read_bytes()
    return out


numbers = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(-(10**6), 10**6).map(float),
    st.sampled_from([0.0, -1.0, 1e308, -1e308, 1e-308, 0.5]),
)
texts = st.one_of(
    st.text(max_size=300), st.sampled_from(["../victim", "/etc/passwd", "", "..", "(none)", "ref-1"])
)


def _controls(app: AppHandle) -> dict[str, tuple[object, st.SearchStrategy]]:
    p = app.panels
    controls: dict[str, tuple[object, st.SearchStrategy]] = {
        "window": (p.time.window, st.tuples(numbers, numbers)),
        "sweep": (p.time.sweep, st.integers(-(10**9), 10**9)),
        "first_days": (p.time.first_days, numbers),
        "label": (p.annotation.label, texts),
        "rename_to": (p.annotation.rename_to, texts),
        "params_file": (p.parameters.params_file, texts),
        "mode": (p.annotation.mode, st.one_of(st.sampled_from(["navigate", "draw", "select"]), texts)),
        "selected": (p.annotation.selected, texts),
        "vertex": (p.annotation.vertex, st.integers(-(10**9), 10**9)),
    }
    for key, handle in p.parameters.param_handles.items():
        value = handle.value
        strat = (
            texts
            if isinstance(value, str)
            else (st.integers(-(10**9), 10**9) if isinstance(value, int) else numbers)
        )
        controls[key] = (handle, strat)
    for name, box in p.view.layer_boxes.items():
        controls[f"layer:{name}"] = (box, st.booleans())
    return controls


BUTTONS = (
    "time.preset_first",
    "time.preset_all",
    "time.preset_paper",
    "parameters.save_params",
    "parameters.load_params",
    "annotation.rename",
    "annotation.finish",
    "annotation.undo",
    "annotation.cancel",
    "parameters.reset_params",
)
"""The buttons pressed, ``panel folder.button`` (attributes of :class:`hcviz.app.panels.Panels`)."""


def test_any_page_values_are_reported_not_raised(app: AppHandle) -> None:
    root = app.state.source.recording.parent.parent
    before = _outside(root)
    controls = _controls(app)
    names = sorted(controls)

    @st.composite
    def actions(draw: st.DrawFn) -> list[tuple[str, object]]:
        out = []
        for _ in range(draw(st.integers(1, 6))):
            if draw(st.booleans()):
                name = draw(st.sampled_from(names))
                out.append((name, draw(controls[name][1])))
            else:
                out.append((draw(st.sampled_from(BUTTONS)), True))
        return out

    @settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
    @given(steps=actions())
    @example(steps=[("window", (2.0806633505350878e303, 2.0806633505350878e303))])  # found in CI: 1e303 days
    def check(steps: list[tuple[str, object]]) -> None:
        for name, value in steps:
            if name in controls:
                handle = controls[name][0]
                try:
                    handle.value = value  # the cast viser applies to a websocket value, then the callbacks
                except (ValueError, TypeError, OverflowError) as exc:
                    # viser's own cast refused it (it would not reach hcviz from the page either).
                    assert "hcviz" not in repr(exc)
            else:
                folder, button = name.split(".")
                getattr(getattr(app.panels, folder), button).value = True
            state = app.state
            Params.from_dict(state.params.to_dict())  # still valid
            assert all(math.isfinite(t) for t in state.window)
            assert state.current_sweep in {int(s.sweep_id) for s in state.index}

    check()
    assert app.state.wait_idle(30)
    assert app.state.analysis is not None and not app.state.recompute_errors
    assert _outside(root) == before
