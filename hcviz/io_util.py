"""Small I/O helpers shared by every stage."""

from __future__ import annotations

import errno
import json
import math
import os
import re
import stat
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

STALE_TEMP_AGE_S = 600.0
"""A temp file of :func:`atomic_write_bytes` older than this is stale even if its pid is alive
(pids are reused)."""
_TEMP_NAME = re.compile(r"^\..+?(?:\.p(\d+))?\.(?:[a-z0-9_]{8}|[0-9a-f]{12})\.tmp$")
"""``.NAME.p<pid>.XXXXXXXX.tmp`` (tempfile's 8 random characters), the same without the pid
(written before it was added) and the memory store's ``.NAME.<12 hex>.tmp``."""


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically (temp file in the same folder, fsync, rename).

    The temp file is ``.NAME.p<pid>.XXXX.tmp``; one left by a killed writer is removed by
    :func:`remove_stale_temp_files`. A device, FIFO, socket or folder at ``path`` is never
    replaced (the rename would put a file where ``/dev/null`` was): FileExistsError."""
    path = Path(path)
    try:
        mode = os.lstat(path).st_mode
    except (FileNotFoundError, NotADirectoryError):
        mode = None
    if mode is not None and not (stat.S_ISREG(mode) or stat.S_ISLNK(mode)):
        raise FileExistsError(errno.EEXIST, "exists and is not a regular file; not replaced", str(path))
    path.parent.mkdir(parents=True, exist_ok=True)
    remove_stale_temp_files(path.parent, name=path.name)  # a killed writer's, of this very file
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.p{os.getpid()}.", suffix=".tmp", dir=path.parent)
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


def _pid_alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OverflowError, OSError):
        return True  # someone else's process (or an odd pid): assume alive
    return True


def remove_stale_temp_files(
    folder: Path, max_age_s: float = STALE_TEMP_AGE_S, *, name: str | None = None
) -> list[Path]:
    """Remove the temp files :func:`atomic_write_bytes` left in ``folder`` when its writer died
    (SIGKILL, power cut): those whose writer pid no longer runs, or older than ``max_age_s``
    (names without a pid: only by age); with ``name``, only the temp files of that file (what
    :func:`atomic_write_bytes` does before each write, so a rerun's outputs clean up after a
    killed run).
    Files of a writer still running (and younger) and every other file are left alone; errors
    (a read-only folder, a file removed meanwhile) are ignored. Returns what was removed."""
    removed: list[Path] = []
    try:
        entries = list(os.scandir(folder))
    except OSError:
        return removed
    now = time.time()
    prefix = None if name is None else f".{name}."
    for e in entries:
        if prefix is not None and not e.name.startswith(prefix):
            continue
        m = _TEMP_NAME.match(e.name)
        if m is None:
            continue
        try:
            if not e.is_file(follow_symlinks=False):
                continue
            alive = m.group(1) is None or _pid_alive(int(m.group(1)))
            if alive and now - e.stat(follow_symlinks=False).st_mtime < max_age_s:
                continue
            os.unlink(e.path)
            removed.append(Path(e.path))
        except OSError:
            continue
    return removed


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
