"""Results unchanged by the performance and architecture work (issues 26 and 27).

A small replica subset (16 medium-pattern sweeps) and random offices 1–5 (8 sweeps each) are
simulated, evaluated and processed with both presets; their figures (the counts, scores and every
region's polygon and properties) must equal the ones committed in
``tests/data/results_before_issue26.json``, which were written by the code *before* those changes
(commit d34367c) with::

    git worktree add /tmp/old d34367c
    PYTHONPATH=/tmp/old .venv/bin/python tests/test_results_unchanged.py --write \
        tests/data/results_before_issue26.json

The figures come from the code of an older commit, not from the code under test; a change that
moves a region, a count or a score fails here. Floats are compared to 1e-6 (relative and absolute),
enough for a reordered sum, not for a moved polygon.

Exempt (:data:`EXEMPT`), and only this path: each region's ``label_evidence.occupancy``, which
issue 29 (named regions) added: the regions' use over time, weighed where shape and chairs decide
weakly. On these one-day recordings it decides no label (too few active hours), so every label,
confidence and the rest of the evidence stay strictly compared with the geometry, the counts and the
scores; a longer recording's labels may change on purpose (docs/results.md).
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import re
import sys
import tempfile
from pathlib import Path
from typing import Any

import pytest

FIGURES = Path(__file__).parent / "data" / "results_before_issue26.json"
SIZE = ["--days", "1", "--pattern", "medium", "--width", "320", "--height", "240", "--workers", "1"]
CASES: dict[str, list[str]] = {
    "replica": ["--world", "replica", "--max-sweeps", "16"],
    **{f"random{n}": ["--world", f"random:{n}", "--max-sweeps", "8"] for n in range(1, 6)},
}
PRESETS = ("paper", "hcviz")
EVALUATE_KEYS = ("sweeps", "perception", "labels", "reasoning", "regions", "density", "profiles")
TOLERANCE = 1e-6
EXEMPT = re.compile(r"\.regions\[\d+\]\.properties\.label_evidence\.occupancy(?=$|[.\[])")
"""The one path not compared: the occupancy evidence issue 29 added (the module docstring)."""


def _cli(args: list[str]) -> str:
    """``hcviz ARGS`` in this process; its standard output (raises on a non-zero exit)."""
    from hcviz.cli import main

    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        code = main(args)
    if code != 0:
        raise RuntimeError(f"hcviz {' '.join(args)} exited {code}")
    return out.getvalue()


def case_figures(name: str, folder: Path) -> dict[str, Any]:
    """Simulate case NAME into FOLDER, then evaluate and process it with each preset."""
    recording = folder / f"{name}.mcap"
    _cli(["simulate", *CASES[name], *SIZE, "--out", str(recording)])
    figures: dict[str, Any] = {}
    for preset in PRESETS:
        report = json.loads(_cli(["evaluate", str(recording), "--preset", preset, "--json"]))
        out = folder / f"{name}-{preset}"
        _cli(["process", str(recording), "--preset", preset, "--out", str(out)])
        regions = json.loads((out / "regions.geojson").read_text())
        figures[preset] = {
            "evaluate": {key: report.get(key) for key in EVALUATE_KEYS},
            "regions": [
                {"geometry": feature["geometry"], "properties": feature["properties"]}
                for feature in regions["features"]
            ],
        }
    sweeps = figures["paper"]["evaluate"]["sweeps"]
    for preset in PRESETS:  # how many came from the cache is not a result
        for key in ("processed", "cached"):
            figures[preset]["evaluate"]["sweeps"].pop(key, None)
    assert sweeps is not None
    return figures


def differences(expected: Any, actual: Any, where: str = "") -> list[str]:
    """Every place where ACTUAL differs from EXPECTED (floats to TOLERANCE), as readable lines;
    the paths :data:`EXEMPT` matches are not compared."""
    if EXEMPT.search(where):
        return []
    if isinstance(expected, dict) and isinstance(actual, dict):
        found = [
            f"{where}.{k}: missing" for k in expected if k not in actual and not EXEMPT.search(f"{where}.{k}")
        ]
        found += [
            f"{where}.{k}: new" for k in actual if k not in expected and not EXEMPT.search(f"{where}.{k}")
        ]
        for key in expected.keys() & actual.keys():
            found += differences(expected[key], actual[key], f"{where}.{key}")
        return found
    if isinstance(expected, list) and isinstance(actual, list):
        if len(expected) != len(actual):
            return [f"{where}: {len(actual)} items, expected {len(expected)}"]
        return [
            d for i, (e, a) in enumerate(zip(expected, actual)) for d in differences(e, a, f"{where}[{i}]")
        ]
    numbers = (int, float)
    if isinstance(expected, numbers) and isinstance(actual, numbers) and not isinstance(expected, bool):
        if math.isclose(expected, actual, rel_tol=TOLERANCE, abs_tol=TOLERANCE):
            return []
        return [f"{where}: {actual!r}, expected {expected!r}"]
    return [] if expected == actual else [f"{where}: {actual!r}, expected {expected!r}"]


@pytest.fixture(scope="module")
def committed() -> dict[str, Any]:
    return json.loads(FIGURES.read_text())


@pytest.mark.parametrize("name", list(CASES))
def test_figures_equal_the_ones_before_the_changes(
    name: str, committed: dict[str, Any], tmp_path: Path
) -> None:
    expected = committed["cases"][name]
    actual = json.loads(json.dumps(case_figures(name, tmp_path)))  # tuples → lists, as committed
    found = differences(expected, actual, name)
    assert not found, f"{len(found)} differences, first ones:\n" + "\n".join(found[:20])


def test_the_comparison_catches_a_moved_polygon(committed: dict[str, Any]) -> None:
    """The comparison itself: a vertex moved by 1 mm, or one region fewer, is a difference."""
    case = json.loads(json.dumps(committed["cases"]["replica"]))
    moved = json.loads(json.dumps(case))
    moved["paper"]["regions"][0]["geometry"]["coordinates"][0][0][0] += 1e-3
    assert differences(case, moved)
    fewer = json.loads(json.dumps(case))
    fewer["paper"]["regions"].pop()
    assert differences(case, fewer)
    assert not differences(case, json.loads(json.dumps(case)))


def test_only_the_occupancy_evidence_is_exempt(committed: dict[str, Any]) -> None:
    """Issue 29's exemption covers each region's ``label_evidence.occupancy``, nothing beside it."""
    case = json.loads(json.dumps(committed["cases"]["replica"]))
    with_use = json.loads(json.dumps(case))
    with_use["paper"]["regions"][0]["properties"]["label_evidence"]["occupancy"] = {"use": "steady"}
    assert not differences(case, with_use)
    for change in (
        lambda c: c["paper"]["regions"][0]["properties"].__setitem__("label", "lounge"),
        lambda c: c["paper"]["regions"][0]["properties"].__setitem__("label_confidence", 0.123),
        lambda c: c["paper"]["regions"][0]["properties"]["label_evidence"].__setitem__("rule", "x"),
        lambda c: c["paper"]["evaluate"]["labels"].__setitem__("accuracy", 0.0),
        lambda c: c["paper"]["regions"][0]["properties"].__setitem__("area", 99.0),
        lambda c: c["paper"]["regions"][0]["properties"].__setitem__("label_new", 1),
        lambda c: c["paper"]["evaluate"]["regions"].__setitem__("mean_iou", 0.0),
        lambda c: c["hcviz"]["evaluate"]["perception"].__setitem__("labels", 1),
    ):
        changed = json.loads(json.dumps(case))
        change(changed)
        assert differences(case, changed)


if __name__ == "__main__":
    if len(sys.argv) != 3 or sys.argv[1] != "--write":
        sys.exit("usage: test_results_unchanged.py --write FIGURES.json")
    with tempfile.TemporaryDirectory() as tmp:
        cases = {name: case_figures(name, Path(tmp)) for name in CASES}
    Path(sys.argv[2]).write_text(json.dumps({"commit": "d34367c", "cases": cases}, indent=1) + "\n")
