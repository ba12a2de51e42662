"""docs/architecture.md kept true: the walk-through of one τe move (slider to polygon) names
functions that exist where it says and that a real τe move runs, in its order, with the polygons
it describes. (Its import-rules table: tests/test_import_rules.py.)"""

from __future__ import annotations

import importlib
import inspect
import re
import sys
import threading
from collections.abc import Iterator
from pathlib import Path
from types import CodeType, FrameType
from typing import Any

import pytest
import viser

import hcviz
from hcviz.app.server import AppHandle, build_app
from hcviz.reasoning.regions import initial_region
from hcviz_testkit.app_fixtures import ObservedSource, synthetic_recording_with_store

REPO = Path(hcviz.__file__).resolve().parents[1]
DOC = REPO / "docs" / "architecture.md"
WALKTHROUGH = "## One τe move in the app"
STOP = re.compile(r"^\d+\. `(hcviz/[\w/]+\.py):([\w.]+)`", re.M)
MAX_STOPS = 8


def section(title: str, text: str | None = None) -> str:
    text = DOC.read_text(encoding="utf-8") if text is None else text
    assert title in text, f"docs/architecture.md has no section {title!r}"
    return text.split(title, 1)[1].split("\n## ", 1)[0]


def walkthrough_stops(text: str | None = None) -> list[tuple[str, str]]:
    """The walk-through's stops, ``(file, qualified name)``, in order."""
    return STOP.findall(section(WALKTHROUGH, text))


def resolve(path: str, qualname: str) -> CodeType:
    """The code of ``qualname`` in the module at ``path``; fails when it is not defined there."""
    module_name = path.removesuffix(".py").replace("/", ".")
    obj: Any = importlib.import_module(module_name)
    for part in qualname.split("."):
        assert hasattr(obj, part), f"docs/architecture.md names {path}:{qualname}, which does not exist"
        obj = getattr(obj, part)
    func = inspect.unwrap(obj)
    code = getattr(func, "__code__", None)
    assert code is not None, f"{path}:{qualname} is not a function"
    assert Path(code.co_filename).resolve() == REPO / path, (
        f"{path}:{qualname} is defined in {code.co_filename}, not {path}"
    )
    return code


def test_the_walkthrough_names_functions_that_exist() -> None:
    stops = walkthrough_stops()
    assert 1 <= len(stops) <= MAX_STOPS, f"{len(stops)} stops (at most {MAX_STOPS})"
    codes = [resolve(path, name) for path, name in stops]
    assert len(set(codes)) == len(codes)
    assert stops[0][0].startswith("hcviz/app/panel") and stops[-1][0].startswith("hcviz/reasoning/")


def test_the_walkthrough_parser_fails_on_a_renamed_stop() -> None:
    doc = f"{WALKTHROUGH}\n\n1. `hcviz/reasoning/regions.py:initial_regions` — fine.\n2. `hcviz/reasoning/regions.py:gone` — x\n"
    (first, renamed) = walkthrough_stops(doc)
    resolve(*first)
    with pytest.raises(AssertionError, match="does not exist"):
        resolve(*renamed)
    with pytest.raises(AssertionError, match="defined in"):
        resolve("hcviz/reasoning/__init__.py", "run_reasoning")  # a re-export is not the definition


class CallOrder:
    """Records, in every thread it is installed in, the first call of each watched code object
    (and of the functions defined inside the first stop: a callback bound there)."""

    def __init__(self, codes: list[CodeType]) -> None:
        self.index = {c: i for i, c in enumerate(codes)}
        self.nested = (codes[0].co_filename, codes[0].co_qualname + ".<locals>.")
        self.first: list[int] = []
        self.on = False
        self._lock = threading.Lock()

    def __call__(self, frame: FrameType, event: str, _arg: Any) -> None:
        if event != "call" or not self.on:
            return
        code = frame.f_code
        i = self.index.get(code)
        if i is None and code.co_filename == self.nested[0] and code.co_qualname.startswith(self.nested[1]):
            i = 0
        if i is not None:
            with self._lock:
                if i not in self.first:
                    self.first.append(i)


@pytest.fixture
def traced_app(tmp_path: Path) -> Iterator[tuple[AppHandle, CallOrder]]:
    codes = [resolve(path, name) for path, name in walkthrough_stops()]
    order = CallOrder(codes)
    recording = synthetic_recording_with_store(tmp_path / "rec.mcap", 48, seed=1)
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    threading.setprofile(order)  # the app's worker threads, started below, report their calls
    try:
        app = build_app(ObservedSource(recording), server)
    finally:
        threading.setprofile(None)  # type: ignore[arg-type]
    try:
        assert app.wait_until_processed(60) and app.state.wait_idle(30)
        yield app, order
    finally:
        app.stop()


def test_a_tau_e_move_takes_the_walkthrough_to_the_polygon(traced_app: tuple[AppHandle, CallOrder]) -> None:
    app, order = traced_app
    state = app.state
    before = state.analysis
    old = state.params.reasoning.tau_e
    new = round(old + 0.3, 2)
    runs = dict(state.analyser.runs)

    order.on = True
    sys.setprofile(order)
    try:
        app.panels.parameters.param_handles["reasoning.tau_e"].value = new  # what the page's slider does
        assert state.params.reasoning.tau_e == new  # stops 1–3 ran in this thread
        assert state.wait_idle(30)
    finally:
        sys.setprofile(None)
        order.on = False

    stops = walkthrough_stops()
    missing = [f"{i + 1}. {p}:{n}" for i, (p, n) in enumerate(stops) if i not in order.first]
    assert not missing, "stops the τe move did not run:\n" + "\n".join(missing)
    assert order.first == sorted(order.first), "the τe move ran the stops in another order: " + ", ".join(
        stops[i][1] for i in order.first
    )

    after = state.analysis
    assert after.version > before.version and after.params.reasoning.tau_e == new
    reran = {k: state.analyser.runs[k] - runs.get(k, 0) for k in state.analyser.runs}
    assert reran["regions"] == 1, reran
    assert all(reran.get(k, 0) == 0 for k in ("verification", "tables", "chairs", "density")), reran

    # The polygon: a table region no chair region joined is the table's initial region for the new τe.
    reasoning = after.reasoning
    tables = {t.id: t for t in reasoning.tables}
    plain = [r for r in reasoning.regions if not r.expanded]
    assert plain, "the recording should give a table region without chairs"
    mode = after.params.reasoning.tau_e_mode
    for r in plain:
        assert r.polygon.equals_exact(initial_region(tables[r.source_table].polygon, new, mode), 1e-9)
    old_area = {r.source_table: r.polygon.area for r in before.reasoning.regions if not r.expanded}
    grown = [r.polygon.area / old_area[r.source_table] for r in plain if r.source_table in old_area]
    assert grown and all(g > 1.0 for g in grown)
