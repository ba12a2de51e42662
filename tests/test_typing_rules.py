"""Typing rules of the core packages (issue 27), checked from the source (``ast``; nothing is imported).

``Any`` is counted in every **public signature** of the five core packages — recording, perception,
memory, reasoning and analysis: the parameter and return annotations of public functions and of
the public methods of public classes (dunder methods included), the annotated class-level
attributes of public classes (dataclass fields, NamedTuple and Protocol members) and public
module-level annotated names and type aliases. Public means: no name on the way from the module
down (module, class, function) starts with ``_`` (dunders excepted); private modules
(``pkg/_mod.py``) are left out. Both ``Any`` and ``typing.Any`` count, inside string annotations too.

``ALLOWED_ANY`` holds what is still to do per package, or per module where a module's owner is
another piece of work: a count above its allowance fails (a new ``Any``), and so does one below it
(lower the allowance: it is no longer needed). Each module counts towards its longest key.
"""

from __future__ import annotations

import ast
from dataclasses import dataclass
from pathlib import Path

import hcviz

ROOT = Path(hcviz.__file__).resolve().parent
CORE = ("recording", "perception", "memory", "reasoning", "analysis")

ALLOWED_ANY: dict[str, int] = {
    "hcviz.recording": 0,
    "hcviz.analysis": 0,
    "hcviz.reasoning": 0,
    "hcviz.memory": 0,
    "hcviz.perception": 0,
}


@dataclass(frozen=True)
class AnyUse:
    """One ``Any`` in a public signature."""

    module: str
    line: int
    where: str
    """The qualified name and the part: ``Class.method(arg)``, ``function -> return``, ``Class.field``."""

    def __str__(self) -> str:
        return f"{self.module}:{self.line} {self.where}"


def _public(name: str) -> bool:
    return not name.startswith("_") or (name.startswith("__") and name.endswith("__"))


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(["hcviz", *parts])


def count_any(annotation: ast.expr | None) -> int:
    """The ``Any``s in one annotation (string annotations parsed)."""
    if annotation is None:
        return 0
    n = 0
    for node in ast.walk(annotation):
        if isinstance(node, ast.Name) and node.id == "Any":
            n += 1
        elif isinstance(node, ast.Attribute) and node.attr == "Any":
            n += 1
        elif isinstance(node, ast.Constant) and isinstance(node.value, str):
            try:
                n += count_any(ast.parse(node.value, mode="eval").body)
            except SyntaxError:
                pass
    return n


def _function_uses(module: str, qual: str, fn: ast.FunctionDef | ast.AsyncFunctionDef) -> list[AnyUse]:
    a = fn.args
    params = [*a.posonlyargs, *a.args, *a.kwonlyargs]
    params += [p for p in (a.vararg, a.kwarg) if p is not None]
    out = [
        AnyUse(module, p.lineno, f"{qual}({p.arg})") for p in params for _ in range(count_any(p.annotation))
    ]
    out += [AnyUse(module, fn.lineno, f"{qual} -> return") for _ in range(count_any(fn.returns))]
    return out


def _assign_uses(module: str, qual: str, node: ast.stmt) -> list[AnyUse]:
    """A public annotated name, ``type X = ...``, or an alias whose value names ``Any``."""
    if isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name) and _public(node.target.id):
        alias = isinstance(node.annotation, ast.Name | ast.Attribute) and ast.unparse(node.annotation) in (
            "TypeAlias",
            "typing.TypeAlias",
        )
        n = count_any(node.value) if alias else count_any(node.annotation)
        return [AnyUse(module, node.lineno, f"{qual}{node.target.id}")] * n
    type_alias = getattr(ast, "TypeAlias", None)  # ``type X = ...`` (Python 3.12)
    if type_alias is not None and isinstance(node, type_alias) and _public(node.name.id):
        return [AnyUse(module, node.lineno, f"{qual}{node.name.id}")] * count_any(node.value)
    if isinstance(node, ast.Assign) and not qual:  # module level: ``Json = dict[str, Any]``
        names = [t.id for t in node.targets if isinstance(t, ast.Name) and _public(t.id)]
        if names and isinstance(node.value, ast.Subscript | ast.BinOp | ast.Name | ast.Attribute):
            return [AnyUse(module, node.lineno, names[0])] * count_any(node.value)
    return []


def _body_uses(module: str, qual: str, body: list[ast.stmt]) -> list[AnyUse]:
    out: list[AnyUse] = []
    for node in body:
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef) and _public(node.name):
            out += _function_uses(module, qual + node.name, node)
        elif isinstance(node, ast.ClassDef) and _public(node.name):
            out += _body_uses(module, f"{qual}{node.name}.", node.body)
        elif isinstance(node, ast.If):  # ``if TYPE_CHECKING:`` / version branches at module level
            out += _body_uses(module, qual, node.body) + _body_uses(module, qual, node.orelse)
        else:
            out += _assign_uses(module, qual, node)
    return out


def public_any_uses(path: Path) -> list[AnyUse]:
    """Every ``Any`` in the public signatures of one source file."""
    return _body_uses(_module_name(path), "", ast.parse(path.read_text(), str(path)).body)


def core_modules() -> list[Path]:
    """The public modules of the five core packages."""
    paths = [p for pkg in CORE for p in sorted((ROOT / pkg).rglob("*.py"))]
    return [p for p in paths if all(_public(part) for part in p.relative_to(ROOT).with_suffix("").parts)]


def allowance_key(module: str) -> str:
    keys = [k for k in ALLOWED_ANY if module == k or module.startswith(k + ".")]
    assert keys, f"{module} counts towards no key of ALLOWED_ANY"
    return max(keys, key=len)


def any_uses_by_key() -> dict[str, list[AnyUse]]:
    out: dict[str, list[AnyUse]] = {k: [] for k in ALLOWED_ANY}
    for path in core_modules():
        uses = public_any_uses(path)
        out[allowance_key(_module_name(path))] += uses
    return out


def test_no_new_any_in_public_signatures() -> None:
    uses = any_uses_by_key()
    over = {k: v for k, v in uses.items() if len(v) > ALLOWED_ANY[k]}
    msg = "\n".join(
        f"{k}: {len(v)} > {ALLOWED_ANY[k]} allowed:\n  " + "\n  ".join(map(str, v)) for k, v in over.items()
    )
    assert not over, "Any in public signatures (give the concrete type):\n" + msg


def test_every_any_allowance_is_needed() -> None:
    uses = any_uses_by_key()
    under = {k: (len(v), ALLOWED_ANY[k]) for k, v in uses.items() if len(v) < ALLOWED_ANY[k]}
    assert not under, "lower these allowances of ALLOWED_ANY to the count (no longer needed): " + ", ".join(
        f"{k}: {n} < {a}" for k, (n, a) in under.items()
    )


def test_recording_and_analysis_have_no_any() -> None:
    assert ALLOWED_ANY["hcviz.recording"] == 0
    assert ALLOWED_ANY["hcviz.analysis"] == 0


def test_the_counter_sees_every_kind_of_signature(tmp_path: Path) -> None:
    src = tmp_path / "m.py"
    src.write_text(
        "from typing import Any\nimport typing\n"
        "def f(a: Any, *b: 'list[Any]', c: int = 0, **d: typing.Any) -> dict[str, Any]: ...\n"
        "def _private(a: Any) -> Any: ...\n"
        "class C:\n    x: Any\n    _y: Any\n    def m(self, v: int) -> Any: ...\n"
        "    def __call__(self, v: Any) -> None: ...\n    def _p(self, v: Any) -> None: ...\n"
        "    class Inner:\n        z: tuple[Any, Any]\n"
        "class _Hidden:\n    def m(self, v: Any) -> Any: ...\n"
        "Json = dict[str, Any]\nN: Any = 1\nT: TypeAlias = 'list[Any]'\n"
        "def g() -> None:\n    def inner(x: Any) -> Any: ...\n    y: Any = 1\n"
    )
    got = [u.where for u in _body_uses("m", "", ast.parse(src.read_text()).body)]
    assert got == [
        "f(a)",
        "f(b)",
        "f(d)",
        "f -> return",
        "C.x",
        "C.m -> return",
        "C.__call__(v)",
        "C.Inner.z",
        "C.Inner.z",
        "Json",
        "N",
        "T",
    ]


# The type checker's configuration (pyproject.toml's [tool.mypy]; `make lint` runs it).
GLOBAL_FLAGS = ("check_untyped_defs", "disallow_any_generics", "warn_return_any")
STRICT_FLAGS = (
    "disallow_subclassing_any",
    "disallow_untyped_calls",
    "disallow_untyped_defs",
    "disallow_incomplete_defs",
    "disallow_untyped_decorators",
    "no_implicit_reexport",
    "strict_equality",
    "extra_checks",
)
"""``strict = true`` spelled out per module (mypy reads ``strict`` in the global section only)."""
STRICT_PACKAGES = ("hcviz.recording", "hcviz.analysis", "hcviz.reasoning", "hcviz.memory")
STRICT_TO_DO: set[str] = set()
"""Modules of the strict packages still let off (issue 27, wave 2)."""


def _mypy_config() -> dict[str, object]:
    import tomllib

    with open(ROOT.parent / "pyproject.toml", "rb") as fh:
        config: dict[str, object] = tomllib.load(fh)["tool"]["mypy"]
    return config


def _overrides() -> list[tuple[list[str], dict[str, object]]]:
    raw = _mypy_config().get("overrides", [])
    assert isinstance(raw, list)
    out = []
    for o in raw:
        mods = o["module"] if isinstance(o["module"], list) else [o["module"]]
        out.append((mods, {k: v for k, v in o.items() if k != "module"}))
    return out


def test_mypy_checks_the_whole_package_with_the_stricter_flags() -> None:
    config = _mypy_config()
    assert config.get("files") == ["hcviz"]
    assert all(config.get(flag) is True for flag in GLOBAL_FLAGS), {f: config.get(f) for f in GLOBAL_FLAGS}


def test_the_core_layers_are_strict() -> None:
    for pkg in STRICT_PACKAGES:
        strict = [flags for mods, flags in _overrides() if f"{pkg}.*" in mods]
        assert strict, f"no override for {pkg}.* in [tool.mypy]"
        missing = [f for f in STRICT_FLAGS if not any(flags.get(f) is True for flags in strict)]
        assert not missing, f"{pkg}.* is not strict: {missing}"
    let_off = {
        m
        for mods, flags in _overrides()
        if any(v is False for v in flags.values())
        for m in mods
        if any(m == p or m.startswith(p + ".") for p in STRICT_PACKAGES)
    }
    assert let_off == STRICT_TO_DO, f"modules of the strict packages let off: {sorted(let_off)}"


def test_no_module_is_let_off_the_package_wide_flags() -> None:
    """The wave-2 to-do list (hcviz.sim, hcviz.training) is done: no override turns a global flag off."""
    let_off = {
        (m, flag)
        for mods, flags in _overrides()
        for flag in GLOBAL_FLAGS
        if flags.get(flag) is False
        for m in mods
    }
    assert not let_off, f"modules let off the package-wide mypy flags: {sorted(let_off)}"
