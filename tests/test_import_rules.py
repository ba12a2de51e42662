"""Import rules of the hcviz package, checked from the source (``ast``; nothing is imported).

Every ``import`` / ``from ... import`` in every module of ``hcviz/`` is collected as an
:class:`ImportEdge` — at module level and inside functions (lazy imports count: they run too);
imports under ``if TYPE_CHECKING:`` are marked and never run. The rules:

* **No cycles** among hcviz modules (lazy imports included, ``TYPE_CHECKING`` imports excluded).
* **No private names across modules**: ``from hcviz.a import _name`` outside ``hcviz.a`` is refused,
  and so is a private module (``hcviz/pkg/_mod.py``) imported from outside its package.

* **Layers** (DESIGN §3; the table is ``MAY_IMPORT``, documented in docs/architecture.md, "Import
  rules"): an import that runs goes only from a layer into one it may import, or into the base
  modules; the few that do not are ``LAYER_EXCEPTIONS``, each with its reason (and a test that
  each is still needed). ``TYPE_CHECKING`` imports may name any stage's types but the app's or
  the CLI's.
* **viser** is imported only by ``hcviz.app``.

Adding a rule: write a function ``(edges) -> list[str]`` of violations over :func:`import_edges`
and a test that asserts it returns nothing. The collection knows nothing of which modules exist.
"""

from __future__ import annotations

import ast
import re
from collections.abc import Iterable
from dataclasses import dataclass
from functools import cache
from pathlib import Path

import hcviz

PACKAGE = "hcviz"
ROOT = Path(hcviz.__file__).resolve().parent


@dataclass(frozen=True)
class ImportEdge:
    """One import statement's dependency of ``importer`` on ``target`` (both hcviz module names)."""

    importer: str
    target: str
    names: tuple[str, ...]
    """The names taken from ``target`` (``from target import a, b``); () for ``import target``."""
    line: int
    lazy: bool
    """Inside a function (runs when the function is called)."""
    type_checking: bool
    """Under ``if TYPE_CHECKING:`` (never runs)."""

    def where(self) -> str:
        return f"{self.importer}:{self.line}"


def module_name(path: Path, root: Path = ROOT, package: str = PACKAGE) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join([package, *parts])


def modules(root: Path = ROOT, package: str = PACKAGE) -> dict[str, Path]:
    """Every module of the package: dotted name → file."""
    return {module_name(p, root, package): p for p in sorted(root.rglob("*.py"))}


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"
    )


def _walk(node: ast.AST, lazy: bool = False, tc: bool = False) -> Iterable[tuple[ast.AST, bool, bool]]:
    """Every import node below ``node`` with (inside a function, under TYPE_CHECKING)."""
    for child in ast.iter_child_nodes(node):
        if isinstance(child, ast.Import | ast.ImportFrom):
            yield child, lazy, tc
        elif isinstance(child, ast.FunctionDef | ast.AsyncFunctionDef | ast.Lambda):
            yield from _walk(child, True, tc)
        elif isinstance(child, ast.If) and _is_type_checking(child.test):
            for stmt in child.body:
                yield from _walk(ast.Module(body=[stmt], type_ignores=[]), lazy, True)
            for stmt in child.orelse:
                yield from _walk(ast.Module(body=[stmt], type_ignores=[]), lazy, tc)
        else:
            yield from _walk(child, lazy, tc)


def _resolve_from(importer: str, is_package: bool, node: ast.ImportFrom) -> str:
    if not node.level:
        return node.module or ""
    base = importer.split(".")
    if not is_package:
        base = base[:-1]
    base = base[: len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


@cache
def import_edges(root: Path = ROOT, package: str = PACKAGE) -> tuple[ImportEdge, ...]:
    """Every import of an hcviz module by an hcviz module (see the module docstring)."""
    mods = modules(root, package)
    edges: list[ImportEdge] = []
    for importer, path in mods.items():
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
        for node, lazy, tc in _walk(tree):
            if isinstance(node, ast.Import):
                for alias in node.names:
                    name = alias.name
                    # "import a.b.c" runs a.b.c (and binds a); the dependency is on the deepest module
                    while name and name not in mods:
                        name = name.rpartition(".")[0]
                    if name:
                        edges.append(ImportEdge(importer, name, (), node.lineno, lazy, tc))
                continue
            assert isinstance(node, ast.ImportFrom)
            source = _resolve_from(importer, path.name == "__init__.py", node)
            if source not in mods:
                continue
            taken: list[str] = []
            for alias in node.names:
                sub = f"{source}.{alias.name}"
                if sub in mods:  # "from pkg import submodule": a dependency on the submodule
                    edges.append(ImportEdge(importer, sub, (), node.lineno, lazy, tc))
                else:
                    taken.append(alias.name)
            if taken:
                edges.append(ImportEdge(importer, source, tuple(taken), node.lineno, lazy, tc))
    return tuple(edges)


# ---------------------------------------------------------------------------------------- rules


def import_cycles(edges: Iterable[ImportEdge]) -> list[list[str]]:
    """The strongly connected components with more than one module (or a self-import), each
    sorted, over the imports that run (lazy ones included, ``TYPE_CHECKING`` ones not)."""
    graph: dict[str, set[str]] = {}
    for e in edges:
        if not e.type_checking:
            graph.setdefault(e.importer, set()).add(e.target)
            graph.setdefault(e.target, set())
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out: list[list[str]] = []
    counter = 0
    for start in sorted(graph):  # iterative Tarjan (no recursion limit on deep chains)
        if start in index:
            continue
        work = [(start, iter(sorted(graph[start])))]
        index[start] = low[start] = counter
        counter += 1
        stack.append(start)
        on_stack.add(start)
        while work:
            v, it = work[-1]
            w = next(it, None)
            if w is not None:
                if w not in index:
                    index[w] = low[w] = counter
                    counter += 1
                    stack.append(w)
                    on_stack.add(w)
                    work.append((w, iter(sorted(graph[w]))))
                elif w in on_stack:
                    low[v] = min(low[v], index[w])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[v])
            if low[v] == index[v]:
                comp = []
                while True:
                    w = stack.pop()
                    on_stack.discard(w)
                    comp.append(w)
                    if w == v:
                        break
                if len(comp) > 1 or v in graph[v]:
                    out.append(sorted(comp))
    return sorted(out)


def _private(name: str) -> bool:
    return name.startswith("_") and not (name.startswith("__") and name.endswith("__"))


def private_imports(
    edges: Iterable[ImportEdge], allowed: frozenset[tuple[str, str]] = frozenset()
) -> list[str]:
    """Imports of a private name from another module, or of a private module from outside its
    package; ``allowed``: (importer, name) pairs not reported."""
    out = []
    for e in edges:
        if e.importer != e.target:
            for name in e.names:
                if _private(name) and (e.importer, name) not in allowed:
                    out.append(f"{e.where()}: imports {name} from {e.target}")
        parts = e.target.split(".")
        for i, part in enumerate(parts):
            owner = ".".join(parts[:i])  # a private module is private to the package holding it
            if _private(part) and e.importer != owner and not e.importer.startswith(owner + "."):
                out.append(f"{e.where()}: imports the private module {e.target} from outside {owner}")
    return out


# Layers (DESIGN §3: recording → perception → memory → reasoning → analysis → CLI / app, with the
# simulator beside recording and used only by training, the paper experiment and the CLI). Every
# module belongs to the layer its prefix names (the workflows one each: ``hcviz.workflows.tune`` is
# ``workflows.tune``); the base modules are importable by all.
BASE = (
    "hcviz",
    "hcviz._open3d_plotly",  # Open3D's Plotly viewer deferred (installed by hcviz/__init__)
    "hcviz.blas",  # numpy's BLAS on one thread (perception, the renderer)
    "hcviz.errors",
    "hcviz.geometry",
    "hcviz.inputs",
    "hcviz.io_util",
    "hcviz.observations",
    "hcviz.outputs",
    "hcviz.params",
    "hcviz.workflows",  # the package of the workflows (its modules are layers of their own)
)
BASE_PACKAGES = ("hcviz.assets",)
STAGES = (
    "recording",
    "sim",
    "perception",
    "memory",
    "reasoning",
    "analysis",
    "export",
    "live",
    "workflows.sweeps",
    "workflows.viewpoints",
    "workflows.process",
    "workflows.floor",
    "workflows.follow",
    "workflows.fleet",
    "workflows.cluster",
    "workflows.evaluate",
    "workflows.experiment",
    "workflows.tune",
    "training",
    "app",
    "cli",
)
_RUNTIME = ("recording", "perception", "memory", "reasoning", "analysis")
_RUN = ("workflows.sweeps", "workflows.process")  # a selection of sweeps end to end
MAY_IMPORT: dict[str, frozenset[str]] = {
    "base": frozenset(),
    "recording": frozenset(),
    "sim": frozenset({"recording"}),  # the simulator writes recordings
    "perception": frozenset({"recording"}),  # never sim, training, memory, reasoning or above
    "memory": frozenset(),  # stores observations; knows no stage
    "reasoning": frozenset(),  # reads observation batches, not the store, perception or recordings
    "analysis": frozenset({"memory", "perception", "reasoning"}),
    "export": frozenset({"recording", "memory", "reasoning", "analysis"}),
    "live": frozenset({"recording"}),  # streams in and out of recordings; no perception, no viser
    "workflows.sweeps": frozenset(),  # which sweeps a run takes; a sweep's cloud for display
    "workflows.viewpoints": frozenset({*_RUNTIME, "workflows.sweeps"}),  # where to watch each region from
    "workflows.process": frozenset({*_RUNTIME, "workflows.sweeps", "workflows.viewpoints"}),
    "workflows.floor": frozenset({"recording", "memory"}),  # a floor of the memory read as one recording
    "workflows.follow": frozenset(
        {*_RUNTIME, "workflows.process", "workflows.viewpoints"}
    ),  # a growing recording
    "workflows.fleet": frozenset({*_RUNTIME, "workflows.process", "workflows.floor", "workflows.viewpoints"}),
    # perception over Dask workers, beside process
    "workflows.cluster": frozenset({*_RUNTIME, "workflows.process", "workflows.sweeps"}),
    "workflows.evaluate": frozenset({*_RUNTIME, *_RUN}),
    "workflows.experiment": frozenset({*_RUNTIME, *_RUN, "workflows.evaluate", "sim"}),
    # `hcviz tune` over recordings
    "workflows.tune": frozenset({*_RUNTIME, *_RUN, "workflows.evaluate"}),
    "training": frozenset({"sim", "perception"}),  # the training-data factory, above both
    # never sim, training or the CLI
    "app": frozenset(
        {*_RUNTIME, *_RUN, "export", "workflows.follow", "workflows.floor", "workflows.viewpoints"}
    ),
    "cli": frozenset(STAGES) - {"cli"},
}
LAYER_EXCEPTIONS: dict[tuple[str, str], str] = {
    # (importer, target): why it is allowed
    ("hcviz.perception.tabletops", "hcviz.reasoning"): (
        "apply_table_rules applies the paper's table rules (reasoning.filter_tabletops) to "
        "perception's candidates; lazy, at call time"
    ),
    ("hcviz.params", "hcviz.perception.detector.spec"): (
        "validating the `detector` field with the detector's own spec parser; lazy"
    ),
    ("hcviz.params", "hcviz.perception.detector.onnx"): (
        "validating `detector_classes` with the ONNX class-map parser; lazy"
    ),
    ("hcviz.params", "hcviz.recording.open"): (
        "validating and canonicalising `perception.topics` with the `--topics` parser; lazy"
    ),
}
ONLY_IMPORTER_OF: dict[str, str] = {"viser": "hcviz.app"}
"""Third-party packages only one hcviz package may import."""


def layer_of(module: str) -> str:
    if module in BASE or any(module == p or module.startswith(p + ".") for p in BASE_PACKAGES):
        return "base"
    parts = module.split(".")
    for depth in (3, 2):  # a package's own layers (``workflows.tune``), else the package's
        name = ".".join(parts[1:depth])
        if len(parts) >= depth and name in STAGES:
            return name
    raise KeyError(f"{module} belongs to no layer: add it to BASE or STAGES in {__name__}")


def layer_violations(
    edges: Iterable[ImportEdge], exceptions: dict[tuple[str, str], str] = LAYER_EXCEPTIONS
) -> list[str]:
    """Imports that run (lazy included, ``TYPE_CHECKING`` not) from one layer into a layer it may
    not import. ``TYPE_CHECKING`` imports only name types; they may not name the app or the CLI."""
    out = []
    for e in edges:
        src, dst = layer_of(e.importer), layer_of(e.target)
        if src == dst or dst == "base":
            continue
        if e.type_checking:
            if dst in ("app", "cli"):
                out.append(f"{e.where()}: {src} names {e.target} (the {dst}) even for types")
            continue
        if dst not in MAY_IMPORT[src] and (e.importer, e.target) not in exceptions:
            out.append(f"{e.where()}: {src} imports {e.target} ({dst})")
    return out


@cache
def external_imports(root: Path = ROOT, package: str = PACKAGE) -> tuple[tuple[str, str, int], ...]:
    """(importer, top-level third-party module, line) for every absolute import outside the package."""
    out = []
    for importer, path in modules(root, package).items():
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
        for node, _lazy, _tc in _walk(tree):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif node.level == 0 and node.module:
                names = [node.module]
            else:
                continue
            for name in names:
                top = name.partition(".")[0]
                if top != package:
                    out.append((importer, top, node.lineno))
    return tuple(out)


def sole_importer_violations(
    found: Iterable[tuple[str, str, int]], only: dict[str, str] = ONLY_IMPORTER_OF
) -> list[str]:
    out = []
    for importer, top, line in found:
        owner = only.get(top)
        if owner and importer != owner and not importer.startswith(owner + "."):
            out.append(f"{importer}:{line}: imports {top} (only {owner} may)")
    return out


# ---------------------------------------------------------------------------------------- tests


def test_the_import_collection_sees_the_package() -> None:
    edges = import_edges()
    assert len(modules()) > 20 and len(edges) > 50
    assert any(e.lazy for e in edges), "lazy (function-level) imports must be collected"


def test_no_import_cycles() -> None:
    cycles = import_cycles(import_edges())
    assert not cycles, "import cycles among hcviz modules:\n" + "\n".join(" <-> ".join(c) for c in cycles)


def test_no_private_names_across_modules() -> None:
    found = private_imports(import_edges())
    assert not found, "private names imported across modules:\n" + "\n".join(found)


def test_the_rules_catch_what_they_should(tmp_path: Path) -> None:
    pkg = tmp_path / "pkg"
    (pkg / "sub").mkdir(parents=True)
    files = {
        "__init__.py": "",
        "a.py": "from pkg.b import f\n",
        "b.py": "def f():\n    from pkg import c\n",
        "c.py": "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from pkg.a import x\n"
        "from .sub import _hidden\n",
        "d.py": "import pkg.a\nfrom pkg.sub import _impl\nfrom pkg.sub._impl import thing\n",
        "sub/__init__.py": "from ._impl import thing\n_hidden = 1\n",
        "sub/_impl.py": "from pkg.sub import __doc__\nthing = 1\n",
    }
    for name, text in files.items():
        (pkg / name).write_text(text)
    edges = import_edges(pkg, "pkg")
    assert import_cycles(edges) == [["pkg.sub", "pkg.sub._impl"]]  # c -> a is TYPE_CHECKING only
    assert [e for e in edges if e.importer == "pkg.b"][0].lazy
    found = private_imports(edges)
    assert len(found) == 3, found
    assert any("pkg.c:4: imports _hidden from pkg.sub" in f for f in found)
    assert sum("private module pkg.sub._impl from outside pkg.sub" in f for f in found) == 2


def test_every_module_has_a_layer() -> None:
    for name in modules():
        layer_of(name)


def test_layer_rules() -> None:
    found = layer_violations(import_edges())
    assert not found, "imports against the layer rules (docs/architecture.md):\n" + "\n".join(found)


def test_the_layer_exceptions_are_still_needed() -> None:
    runs = {(e.importer, e.target) for e in import_edges() if not e.type_checking}
    stale = [f"{a} -> {b}" for a, b in LAYER_EXCEPTIONS if (a, b) not in runs]
    assert not stale, "layer exceptions no import needs any more (remove them):\n" + "\n".join(stale)


def test_only_the_app_imports_viser() -> None:
    found = sole_importer_violations(external_imports())
    assert not found, "\n".join(found)
    assert any(top == "viser" for _, top, _ in external_imports()), "the collection must see viser"


def test_the_layer_rules_catch_what_they_should() -> None:
    def edge(a: str, b: str, tc: bool = False) -> ImportEdge:
        return ImportEdge(a, b, (), 1, False, tc)

    edges = [
        edge("hcviz.perception.lifting", "hcviz.sim.render"),  # perception never sees the simulator
        edge("hcviz.perception.lifting", "hcviz.training.data"),
        edge("hcviz.memory.sqlite", "hcviz.reasoning.tables"),  # memory is below reasoning
        edge("hcviz.analysis.density", "hcviz.app.state"),  # no stage imports the app
        edge("hcviz.reasoning.tables", "hcviz.cli", tc=True),  # not even for types
        edge("hcviz.app.state", "hcviz.sim.truth"),
        edge("hcviz.analysis.analyser", "hcviz.memory.store", tc=True),  # fine
        edge("hcviz.training.data", "hcviz.sim.render"),  # fine
        edge("hcviz.recording.reader", "hcviz.errors"),  # fine: base
    ]
    found = layer_violations(edges, exceptions={})
    assert len(found) == 6, found
    assert sole_importer_violations(
        [("hcviz.analysis.density", "viser", 3), ("hcviz.app.server", "viser", 4)]
    ) == ["hcviz.analysis.density:3: imports viser (only hcviz.app may)"]


DOC = Path(__file__).resolve().parents[1] / "docs" / "architecture.md"


def doc_table_layers(cell: str, layer: str, stages: set[str], runtime: set[str]) -> set[str]:
    """A "may import" cell of docs/architecture.md's table as layer names (notes after " — " and
    in parentheses left out; "the stages" and "every layer" expanded)."""
    text = re.sub(r"\([^)]*\)", "", cell).split(" — ")[0].replace("`", "").strip()
    if text in ("—", ""):
        return set()
    if text == "every layer":
        return stages - {layer}
    out: set[str] = set()
    for token in re.split(r",\s*|\s+and\s+", text):
        out |= runtime if token.strip() == "the stages" else {token.strip()}
    return out


def doc_table(text: str) -> dict[str, set[str]]:
    """docs/architecture.md's import-rules table: layer → the layers it may import."""
    rules = text.split("## Import rules", 1)[1].split("\n## ", 1)[0]
    rows = re.findall(r"^\| `([\w.]+)` \| (.*) \|$", rules, re.M)
    return {layer: doc_table_layers(cell, layer, set(STAGES), set(_RUNTIME)) for layer, cell in rows}


def test_the_documented_table_is_the_enforced_one() -> None:
    doc = doc_table(DOC.read_text(encoding="utf-8"))
    enforced = {k: set(v) for k, v in MAY_IMPORT.items() if k != "base"}
    differ = [
        f"{k}: doc {sorted(doc.get(k, set()))} vs MAY_IMPORT {sorted(enforced.get(k, set()))}"
        for k in sorted(set(doc) | set(enforced))
        if doc.get(k) != enforced.get(k)
    ]
    assert not differ, "docs/architecture.md's import-rules table differs from MAY_IMPORT:\n" + "\n".join(
        differ
    )
    text = "## Import rules\n| `a` | the stages, `b` and c (why) — never d |\n| `e` | — (none) |\n| `cli` | every layer |\n"
    assert doc_table(text) == {"a": {*_RUNTIME, "b", "c"}, "e": set(), "cli": set(STAGES) - {"cli"}}
