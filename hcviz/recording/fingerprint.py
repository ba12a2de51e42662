"""The fingerprint of a recording: what its memory (the SQLite store beside it, or its part of a
shared PostGIS memory) was made from, cheap enough to take on every open, for every reader kind.

* A file (MCAP, ROS 1 ``.bag``, a rosbag2 ``.db3``): its size, its mtime and the sha256 of the
  size and of the blocks a file of that size is sampled at — the first and the last
  :data:`EDGE_BYTES` (the header; the MCAP summary and footer, a bag's index) and
  :data:`INNER_BLOCKS` blocks of :data:`INNER_BYTES` evenly between: at most 192 KiB read,
  whatever the size of the file.
* A folder (a rosbag2 folder, KTH/STRANDS metric rooms): the number of files, their total size,
  the newest mtime and the sha256 of the list of every file under it, recursively (relative path,
  size, mtime in ns); SQLite's transient side files (``-wal``, ``-shm``, ``-journal``) left out.

:func:`compare` tells how the recording on disk stands to a stored fingerprint:

* ``same``: the digests are equal. For a file the mtime is not in the digest: a file touched, or
  copied without keeping its mtime, with the same bytes sampled is the same recording (kept).
* ``grown``: a file longer than it was whose blocks sampled at the old size are still the same: a
  recording written by appending (``--follow``, a live writer, a truncated copy completed). Kept.
* ``changed``: anything else — replaced, re-simulated, re-recorded, copied over; in a folder a
  file added, removed, resized or touched (a re-recorded KTH room has PCDs of the same sizes, so
  the mtime is all there is to go by).

:func:`reconcile` applies the rule to a store: a changed recording's rows go to the shelf (under
their parameters' hash tagged ``@`` + the old fingerprint's tag, so they are never taken for the
new file's) and perception runs again; a store without a fingerprint (made before fingerprints
existed) is given the recording's as it is now, its rows kept.
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING, BinaryIO, Literal

from hcviz.errors import RecordingError

if TYPE_CHECKING:
    from hcviz.memory.store import Store

__all__ = ["Fingerprint", "compare", "fingerprint", "reconcile"]

EDGE_BYTES = 64 << 10
"""Bytes hashed at each end of a file."""
INNER_BYTES = 4 << 10
"""Bytes of each block sampled between the ends."""
INNER_BLOCKS = 16
"""Blocks sampled between the ends."""
VERSION = 1
_SIDE_FILES = ("-wal", "-shm", "-journal")

Verdict = Literal["same", "grown", "changed"]


@dataclass(frozen=True)
class Fingerprint:
    """A recording's size, mtime and digest (see the module docstring); ``files``: 1 for a file."""

    kind: Literal["file", "folder"]
    size: int
    mtime_ns: int
    digest: str
    files: int = 1

    @property
    def tag(self) -> str:
        """A short name of the content (what the shelf labels a replaced recording's rows with)."""
        return self.digest[:12]

    def to_json(self) -> str:
        """The text a store keeps."""
        return json.dumps({"version": VERSION, **asdict(self)}, sort_keys=True)

    @classmethod
    def from_json(cls, text: str | None) -> Fingerprint | None:
        """The fingerprint a store kept (None: none, or one this hcviz cannot read)."""
        try:
            d = json.loads(text) if text else None
            if not isinstance(d, dict) or d.pop("version", None) != VERSION:
                return None
            fp = cls(**d)
        except (TypeError, ValueError):
            return None
        return fp if fp.kind in ("file", "folder") else None


def fingerprint(path: str | os.PathLike[str]) -> Fingerprint:
    """The fingerprint of the recording at ``path`` (a file or a folder); RecordingError (one
    line) when it cannot be read."""
    p = Path(path)
    try:
        if p.is_dir():
            return _folder(p)
        st = p.stat()
        if not p.is_file():  # a FIFO or a device would block or never end
            raise RecordingError(f"{p}: not a recording (not a regular file)")
        with open(p, "rb") as fh:
            digest = _sampled_digest(fh, st.st_size)
    except OSError as exc:
        raise RecordingError(f"{p}: cannot read the recording ({exc.strerror or exc})") from None
    return Fingerprint("file", st.st_size, st.st_mtime_ns, digest)


def _sampled_digest(fh: BinaryIO, size: int) -> str:
    """sha256 of ``size`` and of the blocks a file of ``size`` bytes is sampled at."""
    h = hashlib.sha256(f"{VERSION}:{size}:".encode())
    spans = [(0, min(size, EDGE_BYTES))]
    lo, hi = EDGE_BYTES, size - EDGE_BYTES - INNER_BYTES  # where the inner blocks may start
    if hi > lo:
        starts = (lo + (hi - lo) * k // (INNER_BLOCKS - 1) for k in range(INNER_BLOCKS))
        spans += [(a, a + INNER_BYTES) for a in starts]
    spans.append((max(0, size - EDGE_BYTES), size))
    for a, b in spans:
        fh.seek(a)
        block = fh.read(b - a)
        if len(block) != b - a:
            raise OSError(f"shorter than {size} bytes")
        h.update(block)
    return h.hexdigest()


def _folder(root: Path) -> Fingerprint:
    entries = []
    for dirpath, dirnames, filenames in os.walk(root):
        dirnames.sort()
        for name in sorted(filenames):
            if name.endswith(_SIDE_FILES):
                continue
            full = Path(dirpath) / name
            st = full.stat()
            entries.append((full.relative_to(root).as_posix(), st.st_size, st.st_mtime_ns))
    entries.sort()
    h = hashlib.sha256(f"{VERSION}:folder\n".encode())
    for rel, size, mtime in entries:
        h.update(f"{rel}\0{size}\0{mtime}\n".encode())
    size = sum(e[1] for e in entries)
    mtime = max((e[2] for e in entries), default=0)
    return Fingerprint("folder", size, mtime, h.hexdigest(), files=len(entries))


def compare(old: Fingerprint, now: Fingerprint, path: str | os.PathLike[str]) -> Verdict:
    """How the recording at ``path`` (fingerprint ``now``) stands to ``old`` (module docstring)."""
    if old.kind == now.kind and old.digest == now.digest:
        return "same"
    if old.kind == now.kind == "file" and now.size > old.size:
        try:
            with open(path, "rb") as fh:
                if _sampled_digest(fh, old.size) == old.digest:
                    return "grown"
        except OSError:
            pass
    return "changed"


def differences(old: Fingerprint, now: Fingerprint) -> str:
    """What differs, for the message: ``size/mtime/content`` (or ``files/…`` for a folder)."""
    parts = [
        name
        for name, differs in (
            ("kind", old.kind != now.kind),
            ("files", old.files != now.files),
            ("size", old.size != now.size),
            ("mtime", old.mtime_ns != now.mtime_ns),
        )
        if differs
    ]
    if old.kind == now.kind == "file" or not parts:
        parts.append("content")
    return "/".join(parts)


def reconcile(store: Store, path: str | os.PathLike[str]) -> str | None:
    """Check ``store`` against the recording at ``path`` and act (module docstring): the line to
    tell the user when the recording changed (its rows went to the shelf), else None.

    Nothing is done for a read-only store or a recording not on this machine. The store's change
    is one compare-and-set transaction: of two processes opening a replaced recording at once,
    one shelves the rows, the other finds the new fingerprint recorded already."""
    p = Path(path)
    if getattr(store, "readonly", False) or not p.exists():
        return None
    now = fingerprint(p)
    text = store.recording_fingerprint()
    old = Fingerprint.from_json(text)
    if old is None:  # made before fingerprints (or unreadable): this recording, as it is now
        store.record_fingerprint(now.to_json(), expect=text)
        return None
    verdict = compare(old, now, p)
    if verdict != "changed":
        if now != old:
            store.record_fingerprint(now.to_json(), expect=text)
        return None
    n = store.record_fingerprint(now.to_json(), expect=text, shelve_as=old.tag, unshelve=now.tag)
    if n is None:  # another process recorded it meanwhile
        return None
    return (
        f"{p} changed since its memory was made ({differences(old, now)}): re-perceiving; "
        f"the old observations ({n} sweeps) are on the shelf"
    )
