"""Property-based checks (hypothesis) over parameter files, the values the page sends and the JSON
hcviz writes: a valid Params or a ParamsError, never another exception; the app's parameters stay
valid; whatever hcviz writes is strict JSON."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from hcviz.app.controls import PARAM_SPECS, get_param
from hcviz.app.sources import RecordingSource
from hcviz.app.state import AppState
from hcviz.errors import ParamsError
from hcviz.io_util import dumps_json
from hcviz.params import SECTIONS, Params
from hcviz_testkit.app_fixtures import synthetic_recording_with_store

SETTINGS = settings(
    max_examples=80, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)


def strict_loads(text: str):
    def refuse(name: str):
        raise ValueError(f"{name} is not JSON")

    return json.loads(text, parse_constant=refuse)


# Values a careless or hostile params file holds: plausible numbers, edge numbers, wrong types, junk.
junk = st.recursive(
    st.none()
    | st.booleans()
    | st.text(max_size=8)
    | st.integers()
    | st.floats(allow_nan=True, allow_infinity=True),
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=6), inner, max_size=3),
    max_leaves=6,
)
numbers = (
    st.floats(-10, 10)
    | st.integers(-5, 200)
    | st.sampled_from([0, 0.0, -0.0, 1e-9, 1e300, -1e300, 2**70])
    | st.floats(allow_nan=True, allow_infinity=True)
)
choices = st.sampled_from(["scale", "buffer", "all", "nearest", "bogus", ""])
FIELDS = {name: [f.name for f in dataclasses.fields(cls)] for name, cls in SECTIONS.items()}


@st.composite
def params_dicts(draw):
    data: dict = {}
    for section in draw(st.lists(st.sampled_from([*FIELDS, "bogus_section"]), unique=True, max_size=5)):
        if section == "bogus_section" or draw(st.integers(0, 9)) == 0:
            data[section] = draw(junk)
            continue
        names = draw(st.lists(st.sampled_from([*FIELDS[section], "bogus"]), unique=True, max_size=4))
        data[section] = {n: draw(numbers | choices | junk) for n in names}
    return data


@SETTINGS
@given(data=params_dicts())
@example(data={"perception": {"\n": None}})  # found in CI: a parameter name with a newline
def test_from_dict_gives_params_or_params_error(data) -> None:
    try:
        p = Params.from_dict(data)
    except ParamsError as exc:
        assert "\n" not in str(exc) and str(exc)
        return
    assert isinstance(p, Params)
    for section in FIELDS:
        for name, value in dataclasses.asdict(getattr(p, section)).items():
            assert not isinstance(value, float) or math.isfinite(value), (section, name)


@SETTINGS
@given(data=params_dicts() | junk)
def test_files_round_trip_or_fail_with_the_path(tmp_path: Path, data) -> None:
    path = tmp_path / "p.json"
    path.write_text(json.dumps(data))  # json.dumps writes NaN/Infinity as a careless tool would
    try:
        p = Params.from_json(path)
    except ParamsError as exc:
        assert str(exc).startswith(f"{path}: ") and "\n" not in str(exc)
        return
    out = tmp_path / "out.json"
    p.to_json(out)
    strict_loads(out.read_text())
    assert Params.from_json(out) == p


@SETTINGS
@given(text=st.text(max_size=60) | st.binary(max_size=40).map(lambda b: b.decode("latin-1")))
def test_any_text_is_params_or_one_line_error(tmp_path: Path, text: str) -> None:
    for suffix in (".json", ".toml"):
        path = tmp_path / f"p{suffix}"
        path.write_text(text, encoding="utf-8")
        try:
            Params.from_json(path)
        except ParamsError as exc:
            assert str(exc).startswith(f"{path}: ") and "\n" not in str(exc)


@pytest.fixture(scope="module")
def app_state(tmp_path_factory: pytest.TempPathFactory):
    rec = synthetic_recording_with_store(tmp_path_factory.mktemp("hyp") / "rec.mcap", 5, seed=0)
    state = AppState(RecordingSource(rec))
    state.start(process=False)
    yield state
    state.stop()


page_values = (
    st.floats(allow_nan=True, allow_infinity=True)
    | st.integers(-10, 20)
    | st.booleans()
    | st.text(max_size=8)
    | st.none()
    | st.sampled_from(["scale", "buffer", 1e308, -0.0, 2**64])
    | st.lists(st.integers(), max_size=2)
)


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(key=st.sampled_from([s.key for s in PARAM_SPECS]), value=page_values)
def test_set_param_with_any_page_value(app_state: AppState, key: str, value) -> None:
    before = app_state.params
    try:
        app_state.set_param(key, value)
    except ParamsError as exc:
        assert "\n" not in str(exc) and key in str(exc)
        assert app_state.params == before
    p = app_state.params
    assert Params.from_dict(p.to_dict()) == p  # still valid
    spec = next(s for s in PARAM_SPECS if s.key == key)
    v = get_param(p, key)
    assert v in spec.choices if spec.choices else spec.min <= v <= spec.max


def test_recompute_still_works_after_random_page_values(app_state: AppState) -> None:
    app_state.set_param("reasoning.tau_p", 1.0)
    app_state.request_recompute()
    assert app_state.wait_idle(30)
    a = app_state.analysis
    assert a is not None and a.params == app_state.params
    strict_loads(dumps_json(app_state.summary(), default=str))


json_trees = st.recursive(
    st.none()
    | st.booleans()
    | st.integers()
    | st.floats(allow_nan=True, allow_infinity=True)
    | st.text(max_size=5)
    | st.floats(allow_nan=True, allow_infinity=True).map(np.float64)
    | st.integers(-100, 100).map(np.int64)
    | st.floats(allow_nan=True, allow_infinity=True, width=32).map(np.float32)
    | st.booleans().map(np.bool_),
    lambda inner: (
        st.lists(inner, max_size=4)
        | st.tuples(inner, inner)
        | st.dictionaries(st.text(max_size=4), inner, max_size=4)
        | st.lists(st.floats(allow_nan=True, allow_infinity=True), max_size=4).map(np.array)
    ),
    max_leaves=12,
)


@settings(max_examples=100, deadline=None)
@given(tree=json_trees)
def test_dumps_json_is_always_strict(tree) -> None:
    text = dumps_json(tree, indent=1)
    back = strict_loads(text)
    again = dumps_json(back)
    assert strict_loads(again) == back  # stable: a second pass changes nothing
