"""The shape of the package, checked from the source (docs/architecture.md, issue 27):

* no module outside ``hcviz/sim/`` is over :data:`MAX_LINES` lines, but the named exceptions, each
  with its reason; an exception that is no longer needed (the module shrank, moved or went) fails
  too, so the list stays honest;
* the tests and the benchmarks reach their shared builders (``hcviz_testkit``, tests/support) as an
  installed package: no file in ``tests/`` or ``bench/`` changes ``sys.path``.

(No import cycles among hcviz modules: ``tests/test_import_rules.py::test_no_import_cycles``, over
the imports that run, module-level and lazy.)
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import hcviz

PACKAGE = Path(hcviz.__file__).resolve().parent
REPO = PACKAGE.parent
MAX_LINES = 500
EXEMPT_PACKAGES = ("sim",)
"""The simulator (worlds, meshes, rendering) is outside the limit."""

BIG_MODULES: dict[str, str] = {
    # module (relative to hcviz/) → why it is over the limit today (issue 27 shrinks each)
    "memory/postgis.py": "the whole PostGIS Store (schema, migrations, writes, queries) in one class",
    "recording/rosbags_reader.py": "ROS 1 and rosbag2 reading: topic choice, tf, sweeps, the map",
    "recording/kth.py": "the KTH rooms format: PCD and XML parsing, sweeps and poses",
    "memory/sqlite.py": "the whole SQLite Store (schema, writes, R*Tree queries, shelf) in one class",
    "params.py": "every parameter dataclass with its validation and the perception hash",
    "analysis/viewpoints.py": "reachable space, ray-cast visibility, pose scoring and greedy cover",
    "perception/detector/onnx.py": "ONNX Runtime: every output layout, letterbox, class maps",
    "training/train.py": "the built-in detector's training loop, data loading and export",
    "recording/writer.py": "the MCAP writer: every message kind, sweeps, tf, the map",
    "recording/reader.py": "the MCAP reader: index, sweeps, frames, the map",
    "reasoning/incremental.py": "incremental reasoning (new in issue 26's work, not yet split)",
    "analysis/profiles.py": "occupancy profiles: observed sweeps, presence, the periodic model, CSV",
    "app/references.py": "the reference book: drawing, editing, GeoJSON in and out, history",
    "analysis/tuning.py": "the parameter search: cases, spaces, fit, cross-validation",
}


def line_counts(root: Path = PACKAGE, exempt: tuple[str, ...] = EXEMPT_PACKAGES) -> dict[str, int]:
    """Lines of every module under ``root`` (relative posix path → count), the exempt packages
    left out."""
    out = {}
    for path in sorted(root.rglob("*.py")):
        rel = path.relative_to(root).as_posix()
        if rel.split("/", 1)[0] in exempt:
            continue
        out[rel] = len(path.read_text(encoding="utf-8").splitlines())
    return out


def size_violations(
    counts: dict[str, int], exceptions: dict[str, str], limit: int = MAX_LINES
) -> tuple[list[str], list[str]]:
    """(modules over ``limit`` that are no exception, exceptions no longer needed)."""
    over = [f"hcviz/{m}: {n} lines" for m, n in counts.items() if n > limit and m not in exceptions]
    stale = [
        f"hcviz/{m}: " + ("gone" if m not in counts else f"{counts[m]} lines, within the limit")
        for m in exceptions
        if counts.get(m, 0) <= limit
    ]
    return over, stale


def test_no_module_is_over_500_lines_but_the_named_exceptions() -> None:
    counts = line_counts()
    assert len(counts) > 50 and "params.py" in counts and not any(m.startswith("sim/") for m in counts)
    over, stale = size_violations(counts, BIG_MODULES)
    assert not over, (
        f"modules over {MAX_LINES} lines (split them by concern, or add them to BIG_MODULES in "
        f"{__name__} with the reason):\n" + "\n".join(over)
    )
    assert not stale, "BIG_MODULES entries no longer needed (remove them):\n" + "\n".join(stale)
    assert all(reason.strip() for reason in BIG_MODULES.values())


def test_the_size_rule_catches_what_it_should(tmp_path: Path) -> None:
    (tmp_path / "sim").mkdir()
    (tmp_path / "sub").mkdir()
    for rel, n in {
        "big.py": 501,
        "ok.py": 500,
        "sim/huge.py": 2000,
        "sub/listed.py": 900,
        "shrunk.py": 10,
    }.items():
        (tmp_path / rel).write_text("x = 1\n" * n)
    counts = line_counts(tmp_path)
    assert "sim/huge.py" not in counts and counts["big.py"] == 501
    over, stale = size_violations(counts, {"sub/listed.py": "r", "shrunk.py": "r", "moved.py": "r"})
    assert over == ["hcviz/big.py: 501 lines"]
    assert stale == ["hcviz/shrunk.py: 10 lines, within the limit", "hcviz/moved.py: gone"]


def path_changes(source: str) -> list[int]:
    """Lines that change ``sys.path`` (``sys.path.insert`` / ``append`` / ``extend`` / assignment,
    ``site.addsitedir``)."""
    out = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute):
            target = node.func.value
            if (
                node.func.attr in ("insert", "append", "extend")
                and isinstance(target, ast.Attribute)
                and target.attr == "path"
                and isinstance(target.value, ast.Name)
                and target.value.id == "sys"
            ) or (node.func.attr == "addsitedir" and isinstance(target, ast.Name) and target.id == "site"):
                out.append(node.lineno)
        elif isinstance(node, ast.Assign | ast.AugAssign):
            targets = node.targets if isinstance(node, ast.Assign) else [node.target]
            for t in targets:
                if (
                    isinstance(t, ast.Attribute)
                    and t.attr == "path"
                    and getattr(t.value, "id", None) == "sys"
                ):
                    out.append(node.lineno)
    return sorted(out)


def test_no_test_or_benchmark_changes_sys_path() -> None:
    files = sorted([*(REPO / "tests").rglob("*.py"), *(REPO / "bench").glob("*.py")])
    assert len(files) > 50
    found = [
        f"{p.relative_to(REPO)}:{line}" for p in files for line in path_changes(p.read_text(encoding="utf-8"))
    ]
    assert not found, (
        "sys.path changed (import the shared builders as `from hcviz_testkit.<module> import ...`; "
        "tests/support is installed by `make setup`):\n" + "\n".join(found)
    )
    assert path_changes("import sys\nsys.path.insert(0, 'x')\nsys.path += ['y']\n") == [2, 3]
    assert path_changes("import site\nsite.addsitedir('x')\nlist_.insert(0, 1)\n") == [2]


def test_the_testkit_is_an_installed_package(tmp_path: Path) -> None:
    """From a folder outside the checkout, with nothing on the path: the install makes it importable."""
    probe = "import hcviz_testkit.recordings as r, pathlib; print(pathlib.Path(r.__file__).resolve())"
    done = subprocess.run(
        [sys.executable, "-I", "-c", probe], cwd=tmp_path, capture_output=True, text=True, timeout=120
    )
    assert done.returncode == 0, f"hcviz_testkit is not installed (run `make setup`): {done.stderr[-500:]}"
    assert Path(done.stdout.strip()) == REPO / "tests" / "support" / "recordings.py"
