"""Small I/O helpers shared by every stage."""

from __future__ import annotations

import json
import math
import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically (temp file in the same folder, fsync, rename)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def atomic_write_text(path: Path, text: str) -> None:
    """Write text atomically (UTF-8)."""
    atomic_write_bytes(path, text.encode("utf-8"))


def json_safe(obj: Any) -> Any:
    """``obj`` with numpy scalars and arrays turned into Python numbers and lists, tuples into
    lists, and every non-finite float (NaN, ±Infinity) into ``None``; other objects unchanged."""
    if isinstance(obj, float):  # np.float64 is a float too
        return float(obj) if math.isfinite(obj) else None
    if isinstance(obj, (str, int, bool)) or obj is None:
        return obj
    if isinstance(obj, dict):
        return {json_safe(k) if isinstance(k, np.generic) else k: json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return json_safe(obj.tolist())
    if isinstance(obj, np.generic):
        return json_safe(obj.item())
    return obj


def dumps_json(obj: Any, **kw: Any) -> str:
    """Strict JSON text of ``obj`` (what hcviz writes into every JSON file and prints): numpy
    values converted, NaN/±Infinity written as ``null`` (the key stays), never a bare ``NaN``.
    Keyword arguments go to :func:`json.dumps` (``indent``, ``default``, ...) except ``allow_nan``,
    which is always False; what ``default`` returns is made safe the same way."""
    if "allow_nan" in kw:
        raise TypeError("dumps_json always writes strict JSON (allow_nan=False)")
    default = kw.pop("default", None)
    if default is not None:
        kw["default"] = lambda o: json_safe(default(o))
    return json.dumps(json_safe(obj), allow_nan=False, **kw)
