"""Reference regions: what the user draws in the app, persisted beside the recording (no viser).

The rules for what a region may be are those of :mod:`hcviz.analysis.geojson` (one parser for
the app and the CLI): this module wraps them into :class:`RefRegion` objects and keeps a
:class:`ReferenceBook` that never holds an invalid polygon, writes every edit at once
(atomically), and merges the file when something else changes it on disk.
"""

from __future__ import annotations

import copy
import hashlib
import json
import logging
import os
import shutil
import threading
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any

from shapely.geometry import Polygon

from hcviz.analysis.geojson import (
    clean_text,
    loads_geojson,
    one_line,
    parse_region_features,
    references_to_geojson,
    region_kind,
    region_polygon,
)
from hcviz.errors import GeoJSONError
from hcviz.io_util import atomic_write_text

log = logging.getLogger("hcviz.app")

Ring = list[tuple[float, float]]


@dataclass
class RefRegion:
    """A manual reference region: an exterior ring (not closed) and optional holes."""

    id: str
    label: str
    coords: Ring
    holes: list[Ring] = field(default_factory=list)
    kind: str | None = None
    """The true kind of the place (:data:`hcviz.analysis.labels.LABELS`; a label correction) that the
    labels are scored against; None: not scored."""

    def polygon(self) -> Polygon:
        return Polygon(self.coords, self.holes)

    @property
    def area(self) -> float:
        return float(self.polygon().area) if len(self.coords) >= 3 else 0.0


def reference_path(recording: Path) -> Path:
    """PATH.mcap → PATH.reference.geojson (beside the recording)."""
    recording = Path(recording)
    return recording.with_name(recording.stem + ".reference.geojson")


def regions_from_geojson(
    data: Any, source: str = "GeoJSON", *, notes: list[str] | None = None, drop_invalid: bool = False
) -> list[RefRegion]:
    """Reference regions of a parsed FeatureCollection, by :mod:`hcviz.analysis.geojson`'s rules.

    Raises :class:`GeoJSONError` (one line naming ``source`` and the feature) for what is refused;
    repairs (and, with ``drop_invalid``, left-out features) are lines appended to ``notes``.
    Ids missing or repeated become ``ref-N`` / ``ID-N``; the label defaults to the id.
    """
    out: list[RefRegion] = []
    seen: set[str] = set()
    for f in parse_region_features(data, source, notes=notes, drop_invalid=drop_invalid):
        rid = f.id or f"ref-{f.index + 1}"
        base, n = rid[:190], f.index + 1
        while rid in seen:
            rid = f"{base}-{n}"
            n += 1
        seen.add(rid)
        out.append(RefRegion(rid, f.label or rid, list(f.shell), [list(h) for h in f.holes], f.kind))
    return out


SETTLE_NS = 2_000_000_000
"""A file that does not parse and changed less than this long ago (ns) may be half-written: a
periodic :meth:`ReferenceBook.refresh` looks again later instead of putting it aside."""


class _Unsettled(Exception):
    pass


def _key(r: RefRegion) -> tuple[Any, ...]:
    return (r.id, r.label, [tuple(p) for p in r.coords], [[tuple(p) for p in h] for h in r.holes], r.kind)


def _keys(regions: Iterable[RefRegion]) -> list[tuple[Any, ...]]:
    return [_key(r) for r in regions]


def _same(a: RefRegion | None, b: RefRegion | None) -> bool:
    if a is None or b is None:
        return a is b
    return _key(a) == _key(b)


class ReferenceBook:
    """The reference regions of one recording; every edit is written at once, atomically.

    **Always valid.** Every way in (the file, :meth:`add`, :meth:`move_vertex`, :meth:`rename`,
    :meth:`replace`) goes through the rules of :mod:`hcviz.analysis.geojson`: an invalid polygon is
    repaired (largest part of ``make_valid``) with a note, or refused with :class:`GeoJSONError`
    and nothing changes; a vertex move that would make the outline cross itself is refused.
    Notes (``(level, text)``) collect in :meth:`take_notes`; those of the first read are also in
    :attr:`problems`.

    **Never loses the file.** A file that does not parse at all is renamed to
    ``*.broken-<time>`` and the book starts empty. A file with some bad features keeps the good
    ones; the bad ones are left out with a note and a copy of the file is kept as
    ``*.broken-<time>`` (the next edit rewrites the file).

    **Merge with the file on disk.** The file may change while the app runs (a hand edit, another
    tool). :meth:`refresh` — called before every edit and by the app periodically — re-reads it
    when its (mtime, size) or, before an edit, its SHA-256 differs from what the book last read
    or wrote (a periodic refresh leaves a file that does not parse and changed in the last
    :data:`SETTLE_NS` alone, as it may be half-written), and merges region by region, by id. With *base* = the file's regions at the last
    sync (the last read or merge) and *edited* = the ids the app created, changed or deleted
    since then:

    * an id the app did not edit: the disk's version wins (changed, added, or deleted on disk);
    * an id the app edited, that the disk left as in *base*: the app's version wins (also a
      deletion in the app, and a region the disk never had, e.g. a stale writer's file);
    * an id both changed: equal versions are kept once; an app deletion against a disk change
      keeps the disk's version, a disk deletion against an app change keeps the app's (an edit
      beats a deletion); two different versions keep the app's under the id and the disk's as a
      new region ``ID-disk`` (label "… (from disk)");
    * order: the app's regions in their order, then the disk's new ones in the file's order.

    Every change a merge makes is reported as a note; the merged result is written back (when it
    differs from the file) and becomes the new *base*. A file that vanishes is written again from
    the book; one that no longer parses is kept aside as above and replaced by the book's regions.
    """

    def __init__(self, path: Path | None) -> None:
        self.path = None if path is None else Path(path)
        self.regions: list[RefRegion] = []
        self.problems: list[str] = []
        self._notes: list[tuple[str, str]] = []
        self._lock = threading.RLock()
        self._base: dict[str, RefRegion] = {}
        self._edited: set[str] = set()
        self._stat: tuple[int, int] | None = None
        self._digest: str | None = None
        if self.path is not None and self.path.exists():
            self._load()
            self.problems = [text for _, text in self.take_notes()]

    # -- notes ----------------------------------------------------------------------------------

    def _note(self, level: str, text: str) -> None:
        text = one_line(text, 400)
        (log.warning if level != "info" else log.info)("%s", text)
        self._notes.append((level, text))

    def take_notes(self) -> list[tuple[str, str]]:
        """The ``(level, text)`` notes since the last call (repairs, refusals, merges)."""
        with self._lock:
            out, self._notes = self._notes, []
            return out

    # -- the file -------------------------------------------------------------------------------

    def _aside(self, *, move: bool) -> str:
        """Rename (``move``) or copy the file to ``*.broken-<time>``; the new name."""
        assert self.path is not None
        stamp = datetime.now().strftime("%Y%m%dT%H%M%S")
        aside = self.path.with_name(f"{self.path.name}.broken-{stamp}")
        n = 1
        while aside.exists():
            aside = self.path.with_name(f"{self.path.name}.broken-{stamp}-{n}")
            n += 1
        if move:
            self.path.rename(aside)
        else:
            shutil.copy2(self.path, aside)
        return aside.name

    def _read_disk(
        self, data: bytes, instead: str, *, settle_after_ns: int | None = None
    ) -> list[RefRegion] | None:
        """The regions of the file's bytes (bad features left out, noted); None when it does not parse
        (then it has been renamed aside and reported). With ``settle_after_ns``, a file that does not
        parse and was modified after that time may be half-written: :class:`_Unsettled` is raised."""
        assert self.path is not None
        notes: list[str] = []
        try:
            regions = regions_from_geojson(
                loads_geojson(data, str(self.path)), str(self.path), notes=notes, drop_invalid=True
            )
        except GeoJSONError as exc:
            if settle_after_ns is not None and self._mtime_ns() > settle_after_ns:
                raise _Unsettled from exc
            aside = self._aside(move=True)
            self._stat = self._digest = None
            self._note("warning", f"{exc}; kept aside as {aside}, {instead}")
            return None
        for text in notes:
            self._note("warning", text)
        if any(text.endswith("; left out") for text in notes):
            aside = self._aside(move=False)
            self._note("warning", f"{self.path.name}: a copy of the file as it was is kept as {aside}")
        return regions

    def _load(self) -> None:
        assert self.path is not None
        try:
            data = self.path.read_bytes()
            st = os.stat(self.path)
        except OSError as exc:
            self._note(
                "warning",
                f"{self.path}: cannot read ({exc.strerror or exc}); starting with no reference regions",
            )
            return
        regions = self._read_disk(data, "starting with no reference regions")
        if regions is None:
            return
        self.regions = regions
        self._base = {r.id: copy.deepcopy(r) for r in regions}
        self._remember(st, data)

    def _mtime_ns(self) -> int:
        try:
            return os.stat(self.path).st_mtime_ns if self.path is not None else 0
        except OSError:
            return 0

    def _remember(self, st: os.stat_result | None, data: bytes) -> None:
        self._digest = hashlib.sha256(data).hexdigest()
        self._stat = None if st is None or st.st_size != len(data) else (st.st_mtime_ns, st.st_size)

    def _write(self) -> bytes:
        assert self.path is not None
        text = json.dumps(references_to_geojson(self.regions), indent=1, allow_nan=False)
        data = text.encode("utf-8")
        atomic_write_text(self.path, text)
        try:
            st: os.stat_result | None = os.stat(self.path)
        except OSError:
            st = None
        self._remember(st, data)
        return data

    def save(self) -> None:
        """Merge what changed on disk (see the class docstring), then write the book atomically."""
        if self.path is None:
            return
        with self._lock:
            self.refresh(check_content=True)
            try:
                self._write()
            except OSError as exc:
                self._note(
                    "error",
                    f"{self.path}: cannot save the reference regions ({exc.strerror or exc});"
                    " they are kept in the app and saved at the next edit",
                )

    def refresh(self, *, check_content: bool = False) -> bool:
        """Re-read and merge the file when it changed on disk; True when the regions changed.

        Cheap when nothing changed (one ``stat``); ``check_content`` also hashes the file, which
        catches a change that kept the size and the modification time.
        """
        if self.path is None:
            return False
        with self._lock:
            before = copy.deepcopy(self.regions)
            try:
                st = os.stat(self.path)
            except FileNotFoundError:
                if self._digest is not None or self._stat is not None:
                    self._stat = self._digest = None
                    if self.regions:
                        self._note(
                            "warning",
                            f"{self.path.name} disappeared from disk; writing the app's "
                            f"{len(self.regions)} reference region(s) again",
                        )
                        self._try_write()
                return False
            except OSError:
                return False
            if not check_content and (st.st_mtime_ns, st.st_size) == self._stat:
                return False
            try:
                data = self.path.read_bytes()
            except OSError as exc:
                self._note("warning", f"{self.path}: cannot read ({exc.strerror or exc})")
                return False
            if hashlib.sha256(data).hexdigest() == self._digest:
                self._remember(st, data)
                return False
            try:
                disk = self._read_disk(
                    data,
                    "the app's regions are written back",
                    settle_after_ns=None if check_content else time.time_ns() - SETTLE_NS,
                )
            except _Unsettled:  # perhaps being written right now: look again at the next refresh
                return False
            if disk is None:  # kept aside; the book's regions go back to disk
                self._try_write()
                return False
            merged = self._merge(disk)
            self.regions = merged
            self._base = {r.id: copy.deepcopy(r) for r in disk}
            self._remember(st, data)
            ours, theirs = {r.id: r for r in merged}, {r.id: r for r in disk}
            self._edited = {i for i in set(ours) | set(theirs) if not _same(ours.get(i), theirs.get(i))}
            if self._edited and self._try_write():
                self._base = {r.id: copy.deepcopy(r) for r in merged}
                self._edited = set()
            return _keys(before) != _keys(merged)

    def _try_write(self) -> bool:
        try:
            self._write()
            return True
        except OSError as exc:
            self._note("error", f"{self.path}: cannot save the reference regions ({exc.strerror or exc})")
            return False

    def _merge(self, disk: list[RefRegion]) -> list[RefRegion]:
        """Three-way merge of the app's regions with the disk's, by id (see the class docstring)."""
        name = self.path.name if self.path is not None else "the reference file"
        mine = {r.id: r for r in self.regions}
        theirs = {r.id: r for r in disk}
        base = self._base
        out: list[RefRegion] = []
        extra: list[RefRegion] = []
        for r in self.regions:
            d = theirs.get(r.id)
            if r.id not in self._edited:
                if d is None:
                    self._note(
                        "info", f"{name}: reference region {r.id!r} was removed on disk; removed here too"
                    )
                else:
                    out.append(copy.deepcopy(d))
                    if not _same(d, r):
                        self._note("info", f"{name}: reference region {r.id!r} was changed on disk; updated")
            elif _same(d, base.get(r.id)) or _same(d, r):
                out.append(r)
            elif d is None:
                out.append(r)
                self._note(
                    "warning",
                    f"{name}: reference region {r.id!r} was removed on disk but edited in "
                    "the app; kept the app's",
                )
            else:
                out.append(r)
                used = set(mine) | set(theirs) | {x.id for x in extra}
                new_id, n = f"{r.id[:190]}-disk", 2
                while new_id in used:
                    new_id, n = f"{r.id[:190]}-disk{n}", n + 1
                copy_ = copy.deepcopy(d)
                copy_.id, copy_.label = (
                    new_id,
                    clean_text(f"{d.label} (from disk)", name, "label", []) or new_id,
                )
                extra.append(copy_)
                self._note(
                    "warning",
                    f"{name}: reference region {r.id!r} was changed both in the app and on "
                    f"disk; kept the app's, the disk's is now {new_id!r}",
                )
        for d in disk:
            if d.id in mine:
                continue
            if d.id not in self._edited:
                if not _same(d, base.get(d.id)):  # new on disk (or changed while absent here)
                    self._note("info", f"{name}: reference region {d.id!r} was added on disk; added here too")
                    extra.append(copy.deepcopy(d))
                else:  # unchanged in base but not here: cannot happen without an edit; keep it
                    extra.append(copy.deepcopy(d))
            elif not _same(d, base.get(d.id)):  # deleted in the app, changed on disk: keep the disk's
                extra.append(copy.deepcopy(d))
                self._note(
                    "warning",
                    f"{name}: reference region {d.id!r} was deleted in the app but changed "
                    "on disk; kept the disk's",
                )
        return out + extra

    # -- edits ----------------------------------------------------------------------------------

    def get(self, rid: str) -> RefRegion:
        for r in self.regions:
            if r.id == rid:
                return r
        raise KeyError(rid)

    def _new_id(self) -> str:
        used = {r.id for r in self.regions} | set(self._base) | self._edited
        n = len(self.regions) + 1
        while f"ref-{n}" in used:
            n += 1
        return f"ref-{n}"

    def _checked(self, region: RefRegion, where: str) -> RefRegion:
        """A valid copy of ``region`` (repaired with a note) or GeoJSONError."""
        notes: list[str] = []
        rid = clean_text(region.id, where, "id", notes) or ""
        if not rid:
            raise GeoJSONError(f"{where}: id is empty")
        label = clean_text(region.label, where, "label", notes) or rid
        shell, holes, _ = region_polygon(list(region.coords), [list(h) for h in region.holes], where, notes)
        kind = region_kind(region.kind, where)
        for text in notes:
            self._note("warning", text)
        return RefRegion(rid, label, shell, holes, kind)

    def add(
        self,
        coords: Sequence[tuple[float, float]],
        label: str = "",
        holes: Sequence[Sequence[tuple[float, float]]] = (),
        kind: str | None = None,
    ) -> RefRegion:
        """A new region (repaired with a note when its outline crosses itself); GeoJSONError if refused."""
        if len(coords) < 3:
            raise GeoJSONError("a reference region needs at least 3 points")
        with self._lock:
            self.refresh(check_content=True)
            rid = self._new_id()
            region = self._checked(
                RefRegion(
                    rid,
                    label.strip() or rid,
                    [(float(x), float(y)) for x, y in coords],
                    [[(float(x), float(y)) for x, y in h] for h in holes],
                    kind,
                ),
                f"new reference region {rid}",
            )
            self.regions.append(region)
            self._edited.add(rid)
            self.save()
            return region

    def rename(self, rid: str, label: str) -> None:
        with self._lock:
            self.refresh(check_content=True)
            r = self.get(rid)
            notes: list[str] = []
            r.label = (clean_text(label.strip(), f"reference region {rid}", "label", notes) or "") or rid
            for text in notes:
                self._note("warning", text)
            self._edited.add(rid)
            self.save()

    def set_kind(self, rid: str, kind: str | None) -> None:
        """Set the true kind of a region (a label correction; GeoJSONError for an unknown kind)."""
        with self._lock:
            self.refresh(check_content=True)
            r = self.get(rid)
            r.kind = region_kind(kind, f"reference region {rid}")
            self._edited.add(rid)
            self.save()

    def kinds(self) -> list[str | None]:
        """The kind of each region of :meth:`polygons` (same order)."""
        with self._lock:
            return [r.kind for r in self.regions if len(r.coords) >= 3]

    def delete(self, rid: str) -> None:
        with self._lock:
            self.refresh(check_content=True)
            self.regions = [r for r in self.regions if r.id != rid]
            self._edited.add(rid)
            self.save()

    def move_vertex(self, rid: str, index: int, xy: tuple[float, float]) -> None:
        """Move one vertex of the exterior ring; refused (GeoJSONError, nothing changes) when the
        outline would cross itself, lose its area or leave the map extent."""
        with self._lock:
            self.refresh(check_content=True)
            r = self.get(rid)
            coords = list(r.coords)
            where = f"reference region {rid}"
            if not 0 <= index < len(coords):  # e.g. a vertex merged into its neighbour by a move
                raise GeoJSONError(f"{where}: has no vertex {index} (it has {len(coords)}); not moved")
            coords[index] = (float(xy[0]), float(xy[1]))
            notes: list[str] = []
            shell, holes, _ = region_polygon(coords, [list(h) for h in r.holes], where, notes)
            if notes:
                raise GeoJSONError(
                    f"{where}: moving vertex {index} to ({xy[0]:.2f}, {xy[1]:.2f}) would make "
                    "the outline cross itself; not moved"
                )
            r.coords, r.holes = shell, holes
            self._edited.add(rid)
            self.save()

    def replace(self, regions: list[RefRegion]) -> None:
        """Replace every region (each checked: repaired with a note, or GeoJSONError and nothing changes)."""
        with self._lock:
            self.refresh(check_content=True)
            checked: list[RefRegion] = []
            seen: set[str] = set()
            for r in regions:
                c = self._checked(r, f"reference region {r.id}")
                if c.id in seen:
                    raise GeoJSONError(f"reference region {c.id}: id is used twice")
                seen.add(c.id)
                checked.append(c)
            old = {r.id: r for r in self.regions}
            self._edited |= {
                i
                for i in set(old) | seen
                if not _same(old.get(i), next((c for c in checked if c.id == i), None))
            }
            self.regions = checked
            self.save()

    def polygons(self) -> list[Polygon]:
        with self._lock:
            return [r.polygon() for r in self.regions if len(r.coords) >= 3]

    def snapshot(self) -> list[RefRegion]:
        with self._lock:
            return copy.deepcopy(self.regions)
