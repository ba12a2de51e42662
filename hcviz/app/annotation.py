"""The reference regions the user draws and what the regions are scored against (no viser; a
part of :class:`hcviz.app.state.AppState`): the polygon being drawn, the selected region, edits
of the reference book, GeoJSON in and out, the truth file's reference regions."""

from __future__ import annotations

import threading
import uuid
from collections.abc import Callable
from typing import Any

from shapely.geometry import Point, Polygon

from hcviz.analysis.geojson import loads_geojson, one_line, references_to_geojson
from hcviz.analysis.truth_references import TruthReference
from hcviz.app.events import Events
from hcviz.app.references import ReferenceBook, RefRegion, regions_from_geojson
from hcviz.errors import GeoJSONError, HcvizError

SCORE_SETS = ("mine", "truth")
"""What the regions are scored against: the user's reference regions (the reference book) or the
truth file's reference regions (a simulated recording)."""


class Annotation:
    """The reference book with its draft polygon and selection, and the score set. Every edit is
    saved at once (the book), emits ``reference`` (and ``selection``/``draft``) and asks for a
    recompute (``changed``)."""

    def __init__(
        self,
        book: ReferenceBook,
        truth_references: list[TruthReference],
        events: Events,
        lock: threading.RLock,
        changed: Callable[[], None],
    ) -> None:
        self.book = book
        self.truth_references = truth_references
        """The reference regions of the truth file beside the recording (none for a real one)."""
        self.draft: list[tuple[float, float]] = []
        self.draft_label = ""
        self.selected: str | None = None
        self.score_set = "mine"
        """One of :data:`SCORE_SETS`."""
        self._events = events
        self._lock = lock
        self._changed = changed

    # -- the polygon being drawn ------------------------------------------------------------------

    def add_draft_point(self, x: float, y: float) -> None:
        with self._lock:
            self.draft.append((float(x), float(y)))
        self._events.emit("draft", list(self.draft))

    def undo_draft_point(self) -> None:
        with self._lock:
            if self.draft:
                self.draft.pop()
        self._events.emit("draft", list(self.draft))

    def cancel_draft(self) -> None:
        with self._lock:
            self.draft = []
        self._events.emit("draft", [])

    def finish_draft(self, label: str | None = None) -> RefRegion | None:
        """Close the polygon being drawn into a reference region (saved at once).

        An outline that crosses itself is repaired (its largest part kept) with a warning; one
        that cannot be (no area) is refused with a warning and the draft stays for an undo.
        """
        with self._lock:
            pts = list(self.draft)
            if len(pts) < 3:
                self._events.notify("warning", "a reference region needs at least 3 points")
                return None
            try:
                region = self.book.add(pts, label if label is not None else self.draft_label)
            except GeoJSONError as exc:
                self._book_notes()
                self._events.notify("warning", f"{exc}; undo a point and try again")
                return None
            self.draft = []
            self.selected = region.id
        self._book_notes()
        self._events.emit("draft", [])
        self._reference_changed()
        self._events.emit("selection", self.selected)
        return region

    # -- selection and edits ----------------------------------------------------------------------

    def select_reference(self, rid: str | None) -> None:
        with self._lock:
            if rid is not None:
                self.book.get(rid)
            if rid == self.selected:
                return
            self.selected = rid
        self._events.emit("selection", rid)

    def select_at(self, x: float, y: float) -> str | None:
        """Select the reference region under a floor point (the smallest one), or none."""
        hits = [
            (r.area, r.id)
            for r in self.book.snapshot()
            if len(r.coords) >= 3 and r.polygon().buffer(0.05).contains(Point(x, y))
        ]
        rid = min(hits)[1] if hits else None
        self.select_reference(rid)
        return rid

    def _book_edit(self, what: str, edit: Callable[[], None]) -> bool:
        """Run one edit of the book; a refusal or a region gone (merged away) is a warning, not a raise."""
        try:
            edit()
            ok = True
        except GeoJSONError as exc:
            self._events.notify("warning", str(exc))
            ok = False
        except (KeyError, IndexError) as exc:
            self._events.notify("warning", f"cannot {what}: no such reference region or vertex ({exc})")
            ok = False
        self._book_notes()
        self._reference_changed()
        return ok

    def rename_reference(self, rid: str, label: str) -> None:
        self._book_edit(f"rename {rid}", lambda: self.book.rename(rid, label))

    def delete_reference(self, rid: str) -> None:
        self._book_edit(f"delete {rid}", lambda: self.book.delete(rid))

    def move_vertex(self, rid: str, index: int, x: float, y: float) -> bool:
        """Move one vertex (saved at once); False, with a warning, when the move is refused (the
        outline would cross itself or lose its area): the region stays as it was."""
        return self._book_edit(f"move a vertex of {rid}", lambda: self.book.move_vertex(rid, index, (x, y)))

    # -- GeoJSON in and out, the file on disk -----------------------------------------------------

    def import_reference(
        self, data: bytes | str | dict[str, Any], *, replace: bool = False, source: str = "upload"
    ) -> int:
        """Add (or replace with) the regions of a GeoJSON; returns how many were imported.

        The rules are those of :mod:`hcviz.analysis.geojson`: a refused upload raises
        :class:`GeoJSONError` (also shown as an error) and changes nothing; repairs are warnings.
        """
        source = one_line(source, 200)
        notes: list[str] = []
        try:
            obj = data if isinstance(data, dict) else loads_geojson(data, source)
            regions = regions_from_geojson(obj, source, notes=notes)
            with self._lock:
                current = [] if replace else self.book.snapshot()
                used = {r.id for r in current}
                for r in regions:
                    if r.id in used:
                        r.id = f"{r.id[:180]}-imp{uuid.uuid4().hex[:4]}"
                    used.add(r.id)
                self.book.replace(current + regions)
        except GeoJSONError as exc:
            self._book_notes()
            self._events.notify("error", str(exc))
            raise
        for text in notes:
            self._events.notify("warning", text)
        self._book_notes()
        self._reference_changed()
        self._events.notify("info", f"imported {len(regions)} reference region(s) from {source}")
        return len(regions)

    def export_reference(self) -> dict[str, Any]:
        return references_to_geojson(self.book.snapshot())

    def refresh_reference(self) -> bool:
        """Merge the reference file when it changed on disk (see :class:`ReferenceBook`); True when
        the regions changed. Cheap (one ``stat``) when it did not; the recompute worker calls it
        while idle, every edit does too."""
        changed = self.book.refresh()
        self._book_notes()
        if changed:
            self._reference_changed()
        return changed

    def _book_notes(self) -> None:
        for level, text in self.book.take_notes():
            self._events.notify(level, text)

    def _reference_changed(self) -> None:
        regions = self.book.snapshot()
        with self._lock:
            gone = self.selected is not None and all(r.id != self.selected for r in regions)
            if gone:
                self.selected = None
        self._events.emit("reference", regions)
        if gone:
            self._events.emit("selection", None)
        self._changed()

    # -- scoring against the user's or the truth's reference regions ------------------------------

    def reference_polygons(self) -> list[Polygon]:
        """The polygons the regions are scored against (see :attr:`score_set`)."""
        if self.score_set == "truth":
            return [r.polygon for r in self.truth_references]
        return list(self.book.polygons())

    def reference_kinds(self) -> list[str | None]:
        """The kind of each polygon of :meth:`reference_polygons` (None: its label is not scored)."""
        if self.score_set == "truth":
            return [r.kind for r in self.truth_references]
        return self.book.kinds()

    def correct_label(
        self,
        coords: list[tuple[float, float]],
        kind: str,
        covers: str | None = None,
        region: str = "",
        holes: list[list[tuple[float, float]]] | None = None,
    ) -> RefRegion | None:
        """Save the true ``kind`` of a generated region with the reference regions (at once): on the
        reference region it covers (``covers``, a region of the book) when there is one, else as a
        new reference region with the generated region's outline ``coords``. The labels are then
        scored against it. None, with a warning, when refused."""
        try:
            if covers is not None:
                self.book.set_kind(covers, kind)
                saved = self.book.get(covers)
            else:
                label = f"{kind} (region {region})" if region else kind
                saved = self.book.add(coords, label, holes or (), kind=kind)
        except (GeoJSONError, KeyError) as exc:
            self._book_notes()
            self._events.notify("warning", f"label correction not saved: {exc}")
            return None
        self._book_notes()
        self._reference_changed()
        self._events.notify("info", f"saved: reference region {saved.id} is a {kind}")
        return saved

    def set_score_set(self, which: str) -> None:
        """Score against the user's reference regions (``mine``) or the truth's (``truth``); the
        user's regions are kept as they are either way (nothing is copied into the book)."""
        if which not in SCORE_SETS:
            raise ValueError(f"score against: one of {', '.join(SCORE_SETS)} (got {which!r})")
        if which == "truth" and not self.truth_references:
            raise HcvizError("this recording has no truth file with reference regions beside it")
        with self._lock:
            if which == self.score_set:
                return
            self.score_set = which
        self._events.emit("scoring", which)
        self._changed()
