"""One reader for every JSON file (or upload) hcviz is handed: parameter files, reference GeoJSON,
truth files, frames files. Nothing a user gives is trusted:

* only a regular file is read (opened without blocking, then checked: a FIFO, a device such as
  ``/dev/zero`` or a folder is refused before a byte is read), and at most its size limit;
* the text must be UTF-8 JSON, nested at most :data:`MAX_DEPTH` deep (deeper documents would
  exhaust the parser's or a later walker's recursion);
* its shape is checked against a small declarative spec (:class:`Num`, :class:`Text`,
  :class:`Flag`, :class:`Seq`, :class:`Obj`, :class:`Dict`, :class:`Either`): a table of the
  expected type per field, every number finite and within its bounds.

Every problem raises the caller's error class (an :class:`~hcviz.errors.HcvizError`) with one
line that names the file and, for a shape problem, the field: ``truth.json: tables[2].polygon:
must be a list (got NaN)``. NaN and ±Infinity are parsed (as floats) only so that the spec can
name the field that holds one; no :class:`Num` accepts them.
"""

from __future__ import annotations

import json
import math
import os
import stat
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hcviz.errors import HcvizError

MAX_DEPTH = 64
"""Deepest nesting of lists and objects accepted in any JSON input (hcviz's own files need < 10)."""


def _show(value: Any) -> str:
    """A short description of a bad value for a one-line message."""
    if isinstance(value, float) and not math.isfinite(value):
        return "NaN" if math.isnan(value) else ("Infinity" if value > 0 else "-Infinity")
    if isinstance(value, dict):
        return "an object"
    if isinstance(value, list):
        return "a list"
    if value is None:
        return "null"
    text = json.dumps(value) if isinstance(value, (str, bool, int, float)) else repr(value)
    return text if len(text) <= 40 else text[:37] + "..."


def read_bytes(
    path: str | Path,
    *,
    what: str,
    max_bytes: int,
    error: type[HcvizError] = HcvizError,
    nofollow: bool = False,
    source: str | None = None,
) -> bytes:
    """The bytes of ``path`` when it is a regular file of at most ``max_bytes`` (``nofollow``: not
    a symbolic link either). Opened with ``O_NONBLOCK`` and checked with ``fstat``, so a FIFO or a
    device never blocks or streams; every problem is one line naming the file (``source``, default
    the path) and ``what`` it should be (``"a truth file"``)."""
    path = Path(path)
    shown = path if source is None else source
    flags = os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | (getattr(os, "O_NOFOLLOW", 0) if nofollow else 0)
    try:
        fd = os.open(path, flags)
    except OSError as exc:
        if nofollow and path.is_symlink():
            raise error(f"{shown}: is a symbolic link; not read (expected {what})") from None
        raise error(f"{shown}: cannot read {what} ({exc.strerror or exc})") from None
    try:
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode):
            raise error(f"{shown}: not {what} (not a regular file but {file_kind(info.st_mode)})")
        if info.st_size > max_bytes:
            raise error(f"{shown}: not {what} ({info.st_size} bytes; at most {max_bytes})")
        os.set_blocking(fd, True)
        with os.fdopen(fd, "rb", closefd=False) as fh:
            raw = fh.read(max_bytes + 1)
    except OSError as exc:
        raise error(f"{shown}: cannot read {what} ({exc.strerror or exc})") from None
    finally:
        os.close(fd)
    if len(raw) > max_bytes:  # grew while being read
        raise error(f"{shown}: not {what} (over {max_bytes} bytes)")
    return raw


def file_kind(mode: int) -> str:
    """What a non-regular file is, for a message: ``a folder``, ``a FIFO``, ``a device``..."""
    if stat.S_ISDIR(mode):
        return "a folder"
    if stat.S_ISFIFO(mode):
        return "a FIFO"
    if stat.S_ISCHR(mode) or stat.S_ISBLK(mode):
        return "a device"
    if stat.S_ISSOCK(mode):
        return "a socket"
    return "a symbolic link" if stat.S_ISLNK(mode) else "a regular file"


def too_deep(value: Any, limit: int = MAX_DEPTH) -> bool:
    """Whether lists and objects nest deeper than ``limit`` in ``value`` (walked without recursion)."""
    stack = [(value, 1)]
    while stack:
        v, depth = stack.pop()
        children = v.values() if isinstance(v, dict) else v if isinstance(v, list) else None
        if children is None:
            continue
        if depth > limit:
            return True
        stack.extend((c, depth + 1) for c in children)
    return False


def loads_json(
    content: bytes | str,
    source: str,
    *,
    what: str,
    max_bytes: int,
    error: type[HcvizError] = HcvizError,
    spec: Spec | None = None,
) -> Any:
    """The parsed JSON of ``content`` (a file's bytes or an upload), at most ``max_bytes`` and
    :data:`MAX_DEPTH` deep, checked against ``spec`` when given; one line naming ``source``
    otherwise."""
    if len(content) > max_bytes:
        raise error(f"{source}: not {what} ({len(content)} bytes; at most {max_bytes})")
    try:
        text = content.decode("utf-8") if isinstance(content, bytes) else content
        data = json.loads(text, parse_constant=float)
    except UnicodeDecodeError:
        raise error(f"{source}: not {what} (not UTF-8 JSON)") from None
    except RecursionError:
        raise error(f"{source}: not {what} (JSON nested too deeply)") from None
    except json.JSONDecodeError as exc:
        raise error(
            f"{source}: not {what} (not JSON: {exc.msg} at line {exc.lineno} column {exc.colno})"
        ) from None
    except ValueError as exc:  # integers of over 4300 digits
        raise error(f"{source}: not {what} (not JSON: {str(exc).splitlines()[0][:120]})") from None
    if too_deep(data):
        raise error(f"{source}: not {what} (JSON nested more than {MAX_DEPTH} deep)")
    if spec is not None:
        check_shape(data, spec, source, error)
    return data


def read_json(
    path: str | Path,
    *,
    what: str,
    max_bytes: int,
    error: type[HcvizError] = HcvizError,
    spec: Spec | None = None,
    nofollow: bool = False,
) -> Any:
    """:func:`read_bytes` then :func:`loads_json`: the one way hcviz reads a JSON file it is handed."""
    raw = read_bytes(path, what=what, max_bytes=max_bytes, error=error, nofollow=nofollow)
    return loads_json(raw, str(path), what=what, max_bytes=max_bytes, error=error, spec=spec)


# ------------------------------------------------------------------------------ the shape spec


class Spec:
    """What one value must be; :meth:`problem` says what is wrong with a value (None: nothing)."""

    def problem(self, value: Any, where: str) -> tuple[str, str] | None:
        """``(where, what is wrong)`` for the first problem in ``value`` (at field ``where``), else None."""
        raise NotImplementedError


@dataclass(frozen=True)
class Num(Spec):
    """A finite number (not ``bool``) within the bounds (``ge``/``gt`` below, ``le`` above);
    ``integer``: a whole number."""

    ge: float | None = None
    le: float | None = None
    integer: bool = False
    gt: float | None = None

    def problem(self, value: Any, where: str) -> tuple[str, str] | None:
        kind = "an integer" if self.integer else "a number"
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            return where, f"must be {kind} (got {_show(value)})"
        if isinstance(value, float) and not math.isfinite(value):
            return where, f"must be a finite number (got {_show(value)})"
        if self.integer and not float(value).is_integer():
            return where, f"must be an integer (got {_show(value)})"
        if self.ge is not None and value < self.ge:
            return where, f"must be >= {self.ge:g} (got {_show(value)})"
        if self.gt is not None and value <= self.gt:
            return where, f"must be > {self.gt:g} (got {_show(value)})"
        if self.le is not None and value > self.le:
            return where, f"must be <= {self.le:g} (got {_show(value)})"
        return None


@dataclass(frozen=True)
class Text(Spec):
    """A string of at most ``max_len`` characters."""

    max_len: int = 10_000

    def problem(self, value: Any, where: str) -> tuple[str, str] | None:
        if not isinstance(value, str):
            return where, f"must be a string (got {_show(value)})"
        if len(value) > self.max_len:
            return where, f"is {len(value)} characters long (at most {self.max_len})"
        return None


@dataclass(frozen=True)
class Flag(Spec):
    """``true`` or ``false``."""

    def problem(self, value: Any, where: str) -> tuple[str, str] | None:
        return None if isinstance(value, bool) else (where, f"must be true or false (got {_show(value)})")


@dataclass(frozen=True)
class Null(Spec):
    """``null``."""

    def problem(self, value: Any, where: str) -> tuple[str, str] | None:
        return None if value is None else (where, f"must be null (got {_show(value)})")


@dataclass(frozen=True)
class Anything(Spec):
    """Any JSON value (already bounded in size and depth)."""

    def problem(self, value: Any, where: str) -> tuple[str, str] | None:
        return None


@dataclass(frozen=True)
class Seq(Spec):
    """A list of ``min_len`` to ``max_len`` items, each an ``item``."""

    item: Spec
    min_len: int = 0
    max_len: int | None = None

    def problem(self, value: Any, where: str) -> tuple[str, str] | None:
        if not isinstance(value, list):
            return where, f"must be a list (got {_show(value)})"
        if len(value) < self.min_len:
            return (
                where,
                f"must have at least {self.min_len} item{'s' * (self.min_len != 1)} (got {len(value)})",
            )
        if self.max_len is not None and len(value) > self.max_len:
            return where, f"must have at most {self.max_len} items (got {len(value)})"
        for i, v in enumerate(value):
            found = self.item.problem(v, f"{where}[{i}]")
            if found:
                return found
        return None


@dataclass(frozen=True)
class Obj(Spec):
    """An object whose listed ``fields`` have their spec (other keys are allowed and ignored);
    ``required`` must be present. ``equal``: fields that must hold exactly that value."""

    fields: Mapping[str, Spec]
    required: tuple[str, ...] = ()
    equal: Mapping[str, Any] = field(default_factory=dict)

    def problem(self, value: Any, where: str) -> tuple[str, str] | None:
        if not isinstance(value, dict):
            return where, f"must be an object (got {_show(value)})"
        for key in self.required:
            if key not in value:
                return _join(where, key), "is missing"
        for key, want in self.equal.items():
            if key in value and value[key] != want:
                return _join(where, key), f"must be {_show(want)} (got {_show(value[key])})"
        for key, spec in self.fields.items():
            if key in value:
                found = spec.problem(value[key], _join(where, key))
                if found:
                    return found
        return None


@dataclass(frozen=True)
class Dict(Spec):
    """An object of any keys (``integer_keys``: each the text of an integer, as ``"12"``), each
    value a ``value``."""

    value: Spec
    integer_keys: bool = False

    def problem(self, value: Any, where: str) -> tuple[str, str] | None:
        if not isinstance(value, dict):
            return where, f"must be an object (got {_show(value)})"
        for k, v in value.items():
            if self.integer_keys and not (k.isascii() and k.lstrip("-").isdigit() and len(k) < 20):
                return where, f"keys must be integers (got {_show(k)})"
            found = self.value.problem(v, _join(where, str(k)[:40]))
            if found:
                return found
        return None


@dataclass(frozen=True)
class Either(Spec):
    """One of ``options`` (the first one's problem is reported when none fits)."""

    options: tuple[Spec, ...]

    def problem(self, value: Any, where: str) -> tuple[str, str] | None:
        problems = [o.problem(value, where) for o in self.options]
        return None if any(p is None for p in problems) else problems[0]


def _join(where: str, key: str) -> str:
    return f"{where}.{key}" if where else key


def check_shape(value: Any, spec: Spec, source: str, error: type[HcvizError] = HcvizError) -> None:
    """Raise ``error`` with one line ``SOURCE: FIELD: what is wrong`` when ``value`` does not fit ``spec``."""
    found = spec.problem(value, "")
    if found:
        where, what = found
        raise error(f"{source}: {where + ': ' if where else ''}{what}")


def point(max_coord: float) -> Seq:
    """``[x, y, ...]``: at least two finite numbers within ``±max_coord``."""
    return Seq(Num(ge=-max_coord, le=max_coord), min_len=2)


def polygon(max_coord: float, max_vertices: int = 10_000) -> Seq:
    """A ring of at least 3 points (:func:`point`)."""
    return Seq(point(max_coord), min_len=3, max_len=max_vertices)
