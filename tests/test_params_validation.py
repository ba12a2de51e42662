"""Validate before acting (issue 20, and issue 15's parameter files): every bad parameter value in
a file, on the command line or from the app's controls gives one line naming the file (or the
control) and the field, before anything is read, computed or deleted; NaN/Infinity never reach
a JSON file."""

from __future__ import annotations

import dataclasses
import json
import math
import typing
from pathlib import Path

import numpy as np
import pytest

from hcviz.app.controls import PARAM_SPECS, with_param
from hcviz.app.sources import RecordingSource
from hcviz.app.state import AppState
from hcviz.cli import main
from hcviz.errors import HcvizError, ParamsError
from hcviz.io_util import dumps_json
from hcviz.memory import SQLiteStore
from hcviz.params import (
    SECTIONS,
    DensityParams,
    Params,
    PerceptionParams,
    ReasoningParams,
    TableRules,
    check_value,
    perception_hash,
)
from hcviz.workflows.sweeps import select_sweeps
from hcviz_testkit.app_fixtures import synthetic_recording_with_store


def strict_loads(text: str):
    def refuse(name: str):
        raise ValueError(f"{name} in the output")

    return json.loads(text, parse_constant=refuse)


@pytest.fixture(scope="module")
def rec(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A real recording of 5 sweeps with its store holding every sweep (as if processed)."""
    return synthetic_recording_with_store(tmp_path_factory.mktemp("rec") / "rec.mcap", 5, seed=0)


def store_state(rec: Path) -> tuple[list, int]:
    store = SQLiteStore.beside(rec, readonly=True)
    try:
        return [(s.sweep_id, s.params_hash, s.status) for s in store.sweeps()], store.count()
    finally:
        store.close()


# Each defect of the issues: (file name, file content, what the one line must say).
BAD_FILES = [
    ("stride.json", {"perception": {"depth_stride": 0}}, "perception.depth_stride: must be >= 1 (got 0)"),
    (
        "range.json",
        {"perception": {"max_range": "abc"}},
        "perception.max_range: must be a number (got 'abc')",
    ),
    ("eps.json", {"reasoning": {"dbscan_eps": 0}}, "reasoning.dbscan_eps: must be > 0 (got 0)"),
    ("taup.json", {"reasoning": {"tau_p": -1}}, "reasoning.tau_p: must be >= 0 (got -1)"),
    ("inf.json", '{"reasoning": {"tau_p": Infinity}}', "reasoning.tau_p: must be finite"),
    ("nan.json", '{"density": {"sigma2": NaN}}', "density.sigma2: must be finite"),
    ("ninf.json", '{"table_rules": {"min_area": -Infinity}}', "table_rules.min_area: must be finite"),
    (
        "mode.json",
        {"reasoning": {"tau_e_mode": "bogus"}},
        "reasoning.tau_e_mode: must be one of 'scale', 'buffer' (got 'bogus')",
    ),
    (
        "samples.json",
        {"reasoning": {"dbscan_min_samples": -3}},
        "reasoning.dbscan_min_samples: must be >= 1 (got -3)",
    ),
    (
        "voxel.json",
        {"perception": {"voxel_size": "abc"}},
        "perception.voxel_size: must be a number (got 'abc')",
    ),
    (
        "issue15.json",
        {"reasoning": {"tau_e_mode": "bogus", "dbscan_min_samples": -3}, "perception": {"voxel_size": "abc"}},
        "perception.voxel_size: must be a number",
    ),
    ("section.json", {"reasoning": 5}, "reasoning: must be an object of parameters (got 5)"),
    ("list.json", [1, 2], "must be an object of sections"),
    ("unknown.json", {"reasoning": {"tau_q": 1}}, "reasoning.tau_q: unknown parameter"),
    (
        "nested.json",
        {"perception": {"max_range": {"a": [1, {"b": None}]}}},
        "perception.max_range: must be a number",
    ),
    (
        "bool.json",
        {"perception": {"depth_stride": True}},
        "perception.depth_stride: must be an integer (got True)",
    ),
    (
        "frac.json",
        {"perception": {"depth_stride": 2.5}},
        "perception.depth_stride: must be an integer (got 2.5)",
    ),
    (
        "huge.json",
        {"perception": {"ransac_iterations": 10**30}},
        "perception.ransac_iterations: must be <= 100000",
    ),
    ("hugefloat.json", {"reasoning": {"tau_p": 10**400}}, "reasoning.tau_p: must be a finite number"),
    (
        "order.json",
        {"table_rules": {"min_height": 1.5, "max_height": 1.0}},
        "table_rules.min_height: must be <= table_rules.max_height (1) (got 1.5)",
    ),
    ("notjson.json", "{nope", "not a parameter file (not JSON"),
    (
        "digits.json",
        '{"reasoning": {"dbscan_min_samples": 1' + "0" * 5000 + "}}",
        "not a parameter file (not JSON",
    ),
    ("deep.json", "[" * 100_000, "not a parameter file"),
    ("binary.json", b"\xff\xfe\x00{", "not a parameter file (not UTF-8 JSON)"),
    ("bad.toml", "[reasoning]\ndbscan_eps = 0\n", "reasoning.dbscan_eps: must be > 0 (got 0)"),
    ("nan.toml", "[reasoning]\ntau_e = nan\n", "reasoning.tau_e: must be finite"),
    ("broken.toml", "[reasoning\n", "not a parameter file (not TOML"),
]


def write(path: Path, content) -> Path:
    if isinstance(content, bytes):
        path.write_bytes(content)
    elif isinstance(content, str):
        path.write_text(content)
    else:
        path.write_text(json.dumps(content))
    return path


def run_cli(capsys: pytest.CaptureFixture[str], argv: list[str]) -> tuple[int, str]:
    rc = main(argv)
    err = capsys.readouterr().err
    return rc, err


@pytest.mark.parametrize(("name", "content", "message"), BAD_FILES, ids=[b[0] for b in BAD_FILES])
def test_bad_params_file_is_one_line_naming_file_and_field_before_the_store_is_touched(
    rec: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], name: str, content, message: str
) -> None:
    bad = write(tmp_path / name, content)
    before = store_state(rec)
    out = tmp_path / "out"
    rc, err = run_cli(capsys, ["process", str(rec), "--params", str(bad), "--out", str(out)])
    assert rc == 2, err
    assert "Traceback" not in err
    assert err.count("\n") == 1, err  # one line
    assert err.startswith(f"hcviz: error: {bad}: "), err
    assert message in err, err
    assert store_state(rec) == before  # no cached sweep deleted or rewritten
    assert not out.exists()  # nothing computed or written
    # The same through evaluate (it loads the parameters first too).
    rc, err2 = run_cli(capsys, ["evaluate", str(rec), "--params", str(bad), "--json"])
    assert rc == 2 and err2 == err


def test_oversized_params_file_is_refused_unread(
    rec: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    big = tmp_path / "big.json"
    big.write_text('{"reasoning": {"tau_p": 1.0' + " " * (2 << 20) + "}}")
    rc, err = run_cli(capsys, ["process", str(rec), "--params", str(big), "--out", str(tmp_path / "out")])
    assert rc == 2 and err.count("\n") == 1 and "at most 1048576" in err and str(big) in err


def test_missing_or_folder_params_file(rec: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    for path, what in ((tmp_path / "missing.json", "cannot read"), (tmp_path, "not a regular file")):
        rc, err = run_cli(capsys, ["process", str(rec), "--params", str(path), "--out", str(tmp_path / "o")])
        assert rc == 2 and err.count("\n") == 1 and f"{path}: " in err and what in err, err


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--sweeps", "0"], "--sweeps: must be an integer >= 1 (got 0)"),
        (["--sweeps", "-2"], "--sweeps: must be an integer >= 1 (got -2)"),
        (["--window", "nan,10"], "window: 'nan' is not a finite time"),
        (["--window", "0,inf"], "window: 'inf' is not a finite time"),
        (["--window", "0,1e999"], "not a finite time"),
        (["--window", "10,0"], "is before start"),
        (["--window", "1,2,3"], "expected T0,T1"),
        (["--sweeps", "2", "--window", "0,10"], "not both"),
    ],
)
def test_bad_selection_is_refused_before_the_recording_is_read(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], args: list[str], message: str
) -> None:
    missing = tmp_path / "nothing.mcap"  # never opened: the options fail first
    rc, err = run_cli(capsys, ["process", str(missing), *args, "--out", str(tmp_path / "out")])
    assert rc == 2 and "Traceback" not in err and err.count("\n") == 1 and message in err, err
    assert not missing.exists() and not (tmp_path / "nothing.hcdb").exists()


def test_select_sweeps_validates_even_without_sweeps() -> None:
    assert select_sweeps([], window="0,10") == []
    with pytest.raises(HcvizError, match="--sweeps"):
        select_sweeps([], sweeps=0)
    with pytest.raises(HcvizError, match="finite"):
        select_sweeps([], window="-inf,0")


def test_good_toml_and_json_files_read_the_same(tmp_path: Path) -> None:
    toml = tmp_path / "p.toml"
    toml.write_text(
        '[reasoning]\ntau_p = 0.4\ntau_e_mode = "buffer"\ndbscan_min_samples = 3\n'
        "[perception]\ndepth_stride = 1\n"
    )
    p = Params.from_json(toml)
    assert p.reasoning.tau_p == 0.4 and p.reasoning.tau_e_mode == "buffer" and p.perception.depth_stride == 1
    p.to_json(tmp_path / "p.json")
    assert Params.from_json(tmp_path / "p.json") == p


def test_constructing_an_invalid_dataclass_raises() -> None:
    with pytest.raises(ParamsError, match=r"^reasoning\.dbscan_eps: must be > 0 \(got 0\)$"):
        ReasoningParams(dbscan_eps=0)
    with pytest.raises(ParamsError, match=r"perception\.depth_stride"):
        dataclasses.replace(PerceptionParams(), depth_stride=0)
    with pytest.raises(ParamsError, match=r"density\.resolution: must be >= 0.02"):
        DensityParams(resolution=1e-6)  # a grid that would explode
    with pytest.raises(ParamsError, match=r"table_rules\.max_normal_angle_deg: must be <= 90"):
        TableRules(max_normal_angle_deg=91)
    with pytest.raises(ParamsError, match=r"reasoning: must be a ReasoningParams"):
        Params(reasoning={"tau_p": 1.0})  # type: ignore[arg-type]
    assert isinstance(ParamsError("x"), ValueError) and isinstance(ParamsError("x"), HcvizError)


def test_numbers_are_normalised_so_hashes_do_not_change() -> None:
    p = PerceptionParams(depth_stride=2.0, max_range=5, ransac_iterations=np.int64(300))
    assert p == PerceptionParams() and type(p.depth_stride) is int and type(p.max_range) is float
    assert type(p.ransac_iterations) is int
    assert perception_hash(p) == perception_hash(PerceptionParams())
    assert ReasoningParams(tau_p=np.float64(1.0)) == ReasoningParams()


def test_bounds_admit_the_defaults_and_every_slider_range() -> None:
    Params()  # the paper's defaults validate
    for spec in PARAM_SPECS:
        cls = SECTIONS[spec.section]
        f = next(f for f in dataclasses.fields(cls) if f.name == spec.name)
        kind = typing.get_type_hints(cls)[spec.name]
        values = spec.choices or (spec.min, spec.max, spec.min + spec.step)
        for v in values:
            assert check_value(kind, f.metadata, v)[1] is None, (spec.key, v)


@pytest.mark.parametrize(
    ("key", "value", "message"),
    [
        ("reasoning.dbscan_min_samples", 0, "DBSCAN min: reasoning.dbscan_min_samples: must be >= 1 (got 0)"),
        ("reasoning.tau_e", float("nan"), "τe (expand): reasoning.tau_e: must be finite (got nan)"),
        ("reasoning.tau_e", float("inf"), "reasoning.tau_e: must be finite"),
        ("reasoning.tau_p", 3.5, "τp (m): reasoning.tau_p: must be <= 3 (got 3.5)"),
        ("reasoning.dbscan_eps", 0.0, "reasoning.dbscan_eps: must be >= 0.05 (got 0.0)"),
        ("reasoning.dbscan_min_samples", 2.5, "must be an integer (got 2.5)"),
        (
            "reasoning.tau_e_mode",
            "bogus",
            "τe reading: reasoning.tau_e_mode: must be one of 'scale', 'buffer'",
        ),
        ("reasoning.tau_e_mode", 1, "must be one of"),
        ("density.sigma2", "abc", "density.sigma2: must be a number (got 'abc')"),
        ("density.sigma2", True, "must be a number (got True)"),
        (
            "table_rules.min_height",
            1.5,
            "Table min h (m): table_rules.min_height: must be <= table_rules.max_height",
        ),
        (
            "table_rules.max_height",
            0.5,
            "Table max h (m): table_rules.min_height: must be <= table_rules.max_height",
        ),
    ],
)
def test_with_param_refuses_bad_control_values(key: str, value, message: str) -> None:
    p = Params()
    with pytest.raises(ParamsError) as exc:
        with_param(p, key, value)
    assert message in str(exc.value) and "\n" not in str(exc.value)
    assert p == Params()


def test_set_param_changes_nothing_on_a_bad_value(tmp_path: Path) -> None:
    st = AppState(RecordingSource(synthetic_recording_with_store(tmp_path / "rec.mcap", 5, seed=0)))
    seen: list = []
    st.on("params", lambda p: seen.append(p))
    before = st.params
    for key, value in [
        ("reasoning.dbscan_min_samples", 0),
        ("reasoning.tau_e", float("nan")),
        ("reasoning.tau_e_mode", "bogus"),
    ]:
        with pytest.raises(ParamsError):
            st.set_param(key, value)
    assert st.params is before and seen == []
    st.set_param("reasoning.dbscan_min_samples", 3.0)
    assert st.params.reasoning.dbscan_min_samples == 3 and len(seen) == 1


def test_gui_reports_a_bad_value_and_shows_the_valid_one(tmp_path: Path) -> None:
    import viser

    from hcviz.app.server import build_app
    from hcviz_testkit.app_fixtures import ObservedSource

    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    app = build_app(ObservedSource(synthetic_recording_with_store(tmp_path / "rec.mcap", 5, seed=0)), server)
    try:
        assert app.wait_until_processed(60)
        handle = app.panels.parameters.param_handles["reasoning.tau_e"]
        handle.value = float("nan")  # what a hostile page could send over the websocket
        assert app.state.params.reasoning.tau_e == 0.1
        assert handle.value == pytest.approx(0.1)
        level, text = app.state.messages[-1]
        assert level == "error" and "reasoning.tau_e: must be finite" in text
        app.panels.parameters.param_handles["reasoning.dbscan_min_samples"].value = 0
        assert app.state.params.reasoning.dbscan_min_samples == 2
        assert app.panels.parameters.param_handles["reasoning.dbscan_min_samples"].value == 2
        assert app.state.wait_idle(20) and app.state.analysis is not None
    finally:
        app.stop()


def test_outputs_are_strict_json(rec: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "out"
    assert main(["process", str(rec), "--out", str(out)]) == 0
    capsys.readouterr()
    for f in ("summary.json", "regions.geojson"):
        strict_loads((out / f).read_text())
    text = dumps_json(
        {"a": float("nan"), "b": [np.float32("inf"), np.arange(2)], "c": np.int64(3), "d": (1.5, -math.inf)}
    )
    assert strict_loads(text) == {"a": None, "b": [None, [0, 1]], "c": 3, "d": [1.5, None]}
    with pytest.raises(TypeError):
        dumps_json({}, allow_nan=True)


def test_perception_topics_validated_and_in_the_cache_key(tmp_path) -> None:
    import dataclasses

    from hcviz.cli.common import load_params as _params
    from hcviz.errors import ParamsError
    from hcviz.params import Params, PerceptionParams, perception_hash

    base = PerceptionParams()
    assert base.topics == ""
    with_t = PerceptionParams(topics="colour=/cam/image_raw,depth=/cam/depth")
    same = PerceptionParams(topics="depth=cam/depth, color=/cam/image_raw")
    assert perception_hash(with_t) == perception_hash(same) != perception_hash(base)
    with pytest.raises(ParamsError, match=r"perception\.topics: unknown role 'rgbd'"):
        PerceptionParams(topics="rgbd=/x")
    with pytest.raises(ParamsError, match=r"perception\.topics: 'nope' is not ROLE=TOPIC"):
        Params.from_dict({"perception": {"topics": "nope"}})
    f = tmp_path / "p.json"
    f.write_text('{"perception": {"topics": "colour=/a"}}')
    assert _params(f).perception.topics == "colour=/a"
    assert _params(f, topics="colour=/b").perception.topics == "colour=/b"  # the flag wins
    with pytest.raises(ParamsError, match=r"^--topics: perception\.topics: unknown role"):
        _params(f, topics="bogus=/b")
    assert dataclasses.replace(base, topics="") == base
