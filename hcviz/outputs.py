"""Where commands write: one check of every output path, made before any work (DESIGN §6: no
command writes over a file it did not create).

:func:`check_file` and :func:`check_folder` refuse, in one line naming the path:

* an input of the command (the recording, a parameter file, a reference...), and any path named
  like a recording (``.mcap``, ``.bag``, ``.db3``), a memory store (``.hcdb`` and its ``-wal``,
  ``-shm``, ``-journal``), a truth file (``.truth.json``) or the app's reference regions
  (``.reference.geojson``) unless it is that kind of output;
* an existing file that hcviz did not write as this kind of output (each :class:`Output` knows
  how to tell its own files: a marker in the content), a folder where a file goes and vice versa,
  a device, FIFO or socket (``/dev/null``), a symbolic link;
* a parent that is a file, a folder that cannot be written (``os.access``, then a real attempt: a
  read-only file system, permission denied, a full disk), and less free space than the output
  needs (``shutil.disk_usage``).
"""

from __future__ import annotations

import os
import shutil
import stat
import tempfile
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hcviz.errors import HcvizError
from hcviz.inputs import file_kind, read_json

MIN_FREE_BYTES = 1 << 20
"""Free space every output needs at least (1 MiB) unless a command expects more."""
RESERVED = (
    (".hcdb", "a memory store"),
    (".hcdb-wal", "a memory store's journal"),
    (".hcdb-shm", "a memory store's journal"),
    (".hcdb-journal", "a memory store's journal"),
    (".truth.json", "a ground-truth file"),
    (".reference.geojson", "reference regions drawn in the app"),
    (".mcap", "a recording"),
    (".bag", "a recording"),
    (".db3", "a recording"),
)
"""Name endings of files only their own kind of output may take, and what such a file is."""
MAGIC = (
    (b"\x89MCAP", "a recording (MCAP)"),
    (b"#ROSBAG", "a recording (ROS bag)"),
    (b"SQLite format 3\x00", "an SQLite database (a memory store or a rosbag2 recording)"),
)
"""The first bytes of the files that are never another command's output, and what they are."""
Inputs = Iterable[tuple[Path | str | None, str]]
"""A command's inputs: ``(path, what it is)`` pairs, e.g. ``(REC, "the recording")``; None skipped."""


class OutputError(HcvizError):
    """An output path cannot or must not be written; the message names it."""


@dataclass(frozen=True)
class Output:
    """One kind of file hcviz writes, and how to tell an existing file hcviz wrote as one."""

    what: str
    """What the file is, for messages (``a viewpoints report``)."""
    ours: Callable[[Path], bool]
    """Whether the existing regular file at a path is one hcviz wrote as this kind (may be replaced)."""
    suffixes: tuple[str, ...] = ()
    """The :data:`RESERVED` name endings this kind may take (``.mcap`` for a Foxglove sidecar)."""


def _refuse(path: Path, problem: str) -> OutputError:
    return OutputError(f"{path}: {problem}")


def head_bytes(path: Path, n: int = 4096) -> bytes:
    """The first ``n`` bytes of ``path`` (empty when it cannot be read)."""
    try:
        with open(path, "rb") as fh:
            return fh.read(n)
    except OSError:
        return b""


def json_object(path: Path) -> dict[str, Any] | None:
    """The JSON object in ``path`` (read as every untrusted file is), else None."""
    try:
        data = read_json(path, what="JSON", max_bytes=64 << 20)
    except HcvizError:
        return None
    return data if isinstance(data, dict) else None


def has_keys(*keys: str) -> Callable[[Path], bool]:
    """An :attr:`Output.ours` for a JSON object that holds every one of ``keys``."""
    return lambda path: (obj := json_object(path)) is not None and all(k in obj for k in keys)


def png_ours(path: Path) -> bool:
    """A PNG that hcviz wrote (``Software: hcviz`` in its text chunks, before the image data)."""
    head = head_bytes(path)
    return head.startswith(b"\x89PNG") and b"Software\x00hcviz" in head


PNG_METADATA = {"Software": "hcviz"}
"""What hcviz's PNG writers put into each figure (matplotlib ``savefig(metadata=...)``)."""


def _is(path: Path) -> str:
    """What an existing file that is not this kind of output is, for the refusal ("" unknown)."""
    head = head_bytes(path, 16)
    for magic, what in MAGIC:
        if head.startswith(magic):
            return what
    for suffix, what in RESERVED:
        if path.name.endswith(suffix):
            return what
    return ""


def _same(a: Path, b: Path) -> bool:
    try:
        return os.path.samefile(a, b)
    except OSError:
        return a.resolve() == b.resolve()


def _check_inputs(path: Path, inputs: Inputs, flag: str) -> None:
    for given, what in inputs:
        if given is not None and str(given) and _same(path, Path(given)):
            raise _refuse(
                path, f"{flag} would overwrite {what} (an input of this command); choose another path"
            )


def _writable_folder(path: Path, folder: Path, need_bytes: int, create: bool) -> None:
    """``folder`` (where ``path`` goes: its parent, or itself for a folder) can be written, or
    created (``create``), and has room; messages name ``path``."""
    wanted = folder
    while not os.path.lexists(folder) and folder != folder.parent:
        folder = folder.parent
    if not folder.is_dir():
        raise _refuse(path, f"cannot write ({folder} is a file, not a folder)")
    if not create and folder != wanted:
        raise _refuse(path, f"cannot write (folder {wanted} does not exist)")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise _refuse(path, f"cannot write (folder {folder} is not writable)")
    try:  # os.access says yes to root everywhere: a real attempt finds read-only or full disks
        fd, probe = tempfile.mkstemp(
            prefix=f".{path.name[:60] or 'out'}.p{os.getpid()}.", suffix=".tmp", dir=folder
        )
        try:
            os.write(fd, b"\0")
        finally:
            os.close(fd)
            os.unlink(probe)
    except OSError as exc:
        raise _refuse(path, f"cannot write in {folder} ({exc.strerror or exc})") from None
    free = shutil.disk_usage(folder).free
    if free < need_bytes:
        raise _refuse(
            path, f"cannot write ({folder} has {_size(free)} free; about {_size(need_bytes)} needed)"
        )


def _size(n: float) -> str:
    for unit in ("bytes", "KiB", "MiB", "GiB"):
        if n < 1024 or unit == "GiB":
            return f"{n:.0f} {unit}" if unit == "bytes" else f"{n:.1f} {unit}"
        n /= 1024
    return f"{n:.1f} TiB"


def _check_existing(path: Path, kind: Output, flag: str) -> None:
    """Refuse an existing ``path`` that is not a regular file hcviz wrote as ``kind``."""
    for suffix, what in RESERVED:
        if path.name.endswith(suffix) and suffix not in kind.suffixes:
            raise _refuse(
                path, f"is named as {what}; hcviz writes {kind.what} elsewhere (choose another {flag})"
            )
    try:
        st = os.stat(path)
    except (FileNotFoundError, NotADirectoryError):
        return
    except OSError as exc:
        raise _refuse(path, f"cannot be checked ({exc.strerror or exc})") from None
    if stat.S_ISDIR(st.st_mode):
        raise _refuse(path, f"is a folder; {flag} names a file here")
    if not stat.S_ISREG(st.st_mode):
        raise _refuse(path, f"is {file_kind(st.st_mode)}; hcviz writes only regular files")
    if path.is_symlink():
        raise _refuse(path, "is a symbolic link; hcviz does not write through links")
    if not kind.ours(path):
        what = _is(path)
        raise _refuse(
            path,
            f"exists and is {what + ', ' if what else ''}not {kind.what} hcviz wrote; not written over "
            f"(remove it or choose another {flag})",
        )


def check_file(
    path: Path | str,
    kind: Output,
    *,
    inputs: Inputs = (),
    need_bytes: int = MIN_FREE_BYTES,
    flag: str = "--out",
    create_folder: bool = True,
) -> Path:
    """``path`` when ``kind`` may be written there (module docstring), else :class:`OutputError`.
    ``create_folder``: a missing parent folder may be created (else it must exist)."""
    path = Path(path)
    _check_inputs(path, inputs, flag)
    _check_existing(path, kind, flag)
    _writable_folder(path, path.parent, need_bytes, create_folder)
    return path


def check_folder(
    path: Path | str,
    files: Mapping[str, Output],
    *,
    inputs: Inputs = (),
    need_bytes: int = MIN_FREE_BYTES,
    flag: str = "--out",
) -> Path:
    """``path`` when it is (or can be created as) a folder the ``files`` (name → kind) may be
    written into, else :class:`OutputError`."""
    path = Path(path)
    _check_inputs(path, inputs, flag)
    try:
        st = os.stat(path)
    except (FileNotFoundError, NotADirectoryError):
        st = None
    except OSError as exc:
        raise _refuse(path, f"cannot be checked ({exc.strerror or exc})") from None
    if st is not None and not stat.S_ISDIR(st.st_mode):
        what = "a file" if stat.S_ISREG(st.st_mode) else file_kind(st.st_mode)
        raise _refuse(path, f"is {what}; {flag} names a folder here")
    if st is not None:
        for name, kind in files.items():
            _check_inputs(path / name, inputs, flag)
            _check_existing(path / name, kind, flag)
    _writable_folder(path, path, need_bytes, True)
    return path


# ------------------------------------------------------------------------ hcviz's kinds of output


def _tuned_params(path: Path) -> bool:
    """A parameter file that ``hcviz tune`` wrote (valid, with its provenance block)."""
    from hcviz.params import PROVENANCE_KEY, Params

    obj = json_object(path)
    if obj is None or not isinstance(obj.get(PROVENANCE_KEY), dict):
        return False
    try:
        Params.from_dict(obj)
    except HcvizError:
        return False
    return True


def _regions(path: Path) -> bool:
    obj = json_object(path)
    return obj is not None and isinstance(obj.get("hcviz"), dict) and obj["hcviz"].get("kind") == "regions"


def truth_of(recording: Path) -> Output:
    """The simulator's truth of ``recording``: it replaces a truth file that says it is that very
    recording's (``"recording": NAME``: a preliminary one, or one of an earlier simulation into the
    same file), never another truth or file."""

    def ours(path: Path) -> bool:
        obj = json_object(path)
        return obj is not None and obj.get("recording") == Path(recording).name

    return Output(f"the ground-truth file of {Path(recording).name}", ours, suffixes=(".truth.json",))


def _beside(name: str, kind: Output) -> Callable[[Path], bool]:
    """Ours when the file ``name`` beside it is ``kind``'s own (files written together)."""
    return lambda path: kind.ours(path.with_name(name))


PARAMS = Output("a parameter file written by hcviz tune", _tuned_params)
VIEWPOINTS = Output("a viewpoints report", has_keys("recording", "selected_sweeps", "cover"))
REGIONS = Output("a regions GeoJSON", _regions)
SUMMARY = Output("a summary.json", has_keys("params", "regions"))
PROFILES = Output("a profiles.csv", lambda p: head_bytes(p, 64).startswith(b"region_id,weekday,hour,"))
PNG = Output("a PNG figure", png_ours)
RECORDING = Output("a recording", lambda p: False, suffixes=(".mcap", ".bag", ".db3"))
"""A recording that is never written over (``record-stream``'s output is a new file)."""
PROCESS_FILES = {"regions.geojson": REGIONS, "summary.json": SUMMARY, "profiles.csv": PROFILES}
"""What ``hcviz process`` writes into its folder."""
REPORT_MD = Output("an experiment report", lambda p: head_bytes(p, 8).startswith(b"# hcviz"))
REPORT_FILES = {
    "report.md": REPORT_MD,
    "report.json": Output("an experiment report", _beside("report.md", REPORT_MD)),
    **{f"{run}_{fig}.png": PNG for run in ("subset", "month") for fig in ("rooms", "density")},
}
"""What ``hcviz experiment`` writes into its folder."""
METRICS = Output("detector metrics", has_keys("model", "classes", "training"))
DETECTOR_FILES = {
    "metrics.json": METRICS,
    "weights.pt": Output("detector weights", _beside("metrics.json", METRICS)),
}
"""What ``hcviz train-detector`` writes into its folder."""
