"""Parameter files the app saves and loads: by *name*, inside one folder, never by a path.

The page only ever sends a name (``office-a``); the file is ``FOLDER/office-a.params.json``. A
name is letters, digits, ``.``, ``_`` and ``-`` (at most 64, not starting with a dot), so it can
neither climb out of the folder nor name a hidden file. Symbolic links are refused, for reading
and for writing. An existing file is replaced only when it is itself an hcviz parameter file
(it parses as one); anything else in the folder is never overwritten.
"""

from __future__ import annotations

import json
import os
import re
import stat
from pathlib import Path

from hcviz.errors import HcvizError
from hcviz.inputs import loads_json, read_bytes
from hcviz.params import Params

SUFFIX = ".params.json"
MAX_PARAMS_BYTES = 1_000_000
"""A parameter file (or upload) larger than this is not one."""
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,63}$")


def params_from_bytes(content: bytes, source: str) -> Params:
    """Parse (:func:`hcviz.inputs.loads_json`: bounded size and nesting) and validate the bytes of
    a parameter file; every problem is one line naming ``source``."""
    data = loads_json(content, source, what="a parameter file", max_bytes=MAX_PARAMS_BYTES)
    if not isinstance(data, dict):
        raise HcvizError(f"{source}: not a parameter file (a JSON object of sections is expected)")
    try:
        return Params.from_dict(data)
    except (TypeError, ValueError) as exc:
        raise HcvizError(f"{source}: {exc}") from exc


class ParamFolder:
    """The one folder the app keeps parameter files in."""

    def __init__(self, folder: Path) -> None:
        self.folder = Path(folder)

    @staticmethod
    def clean_name(name: str) -> str:
        """The file stem for a name the page sent (``office-a``, ``office-a.params.json``)."""
        text = str(name).strip(" ")
        if text.endswith(SUFFIX):
            text = text[: -len(SUFFIX)]
        if not _NAME.fullmatch(text) or ".." in text:
            shown = text if len(text) <= 40 else text[:40] + "…"
            raise HcvizError(
                f"parameter file name {shown!r}: use letters, digits, '.', '_' and '-' only "
                "(at most 64, no folders); files stay in the recording's folder"
            )
        return text

    def path_for(self, name: str) -> Path:
        """The file a name stands for (checked to lie directly in the folder)."""
        path = self.folder / f"{self.clean_name(name)}{SUFFIX}"
        if path.parent.resolve() != self.folder.resolve():
            raise HcvizError(f"{path.name}: not inside {self.folder}")
        return path

    def names(self) -> list[str]:
        """The names of the parameter files in the folder (regular files only)."""
        try:
            entries = sorted(self.folder.iterdir())
        except OSError:
            return []
        out = []
        for p in entries:
            if p.name.endswith(SUFFIX) and _NAME.fullmatch(p.name[: -len(SUFFIX)] or "-"):
                try:
                    if stat.S_ISREG(p.lstat().st_mode):
                        out.append(p.name[: -len(SUFFIX)])
                except OSError:
                    continue
        return out

    def _regular(self, path: Path) -> os.stat_result | None:
        try:
            st = path.lstat()
        except FileNotFoundError:
            return None
        if stat.S_ISLNK(st.st_mode):
            raise HcvizError(f"{path.name}: is a symbolic link; hcviz reads and writes only plain files here")
        if not stat.S_ISREG(st.st_mode):
            raise HcvizError(f"{path.name}: is not a plain file")
        return st

    def load(self, name: str) -> tuple[Params, Path]:
        """The parameters of the named file."""
        path = self.path_for(name)
        if self._regular(path) is None:
            raise HcvizError(f"{path.name}: no such parameter file in {self.folder}")
        content = read_bytes(
            path, what="a parameter file", max_bytes=MAX_PARAMS_BYTES, nofollow=True, source=path.name
        )
        return params_from_bytes(content, path.name), path

    def save(self, name: str, params: Params) -> Path:
        """Write ``params`` to the named file (atomically); refuse to replace a file that is not one."""
        from hcviz.io_util import atomic_write_text

        path = self.path_for(name)
        st = self._regular(path)
        if st is not None:
            try:
                self.load(name)
            except HcvizError as exc:
                raise HcvizError(
                    f"{path.name}: exists and is not an hcviz parameter file; not replaced"
                ) from exc
        atomic_write_text(path, json.dumps(params.to_dict(), indent=2, allow_nan=False))
        return path
