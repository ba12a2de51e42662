"""Reference regions stay valid and stay the user's (issue 20): one parser for the app and the CLI,
repairs with notes, refusals with one line, a broken file never stops the app, hand edits of the
file on disk are merged, never overwritten."""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import pytest
from shapely.geometry import Polygon

from hcviz.analysis.geojson import (
    MAX_FEATURES,
    MAX_TEXT,
    MAX_VERTICES,
    parse_region_features,
    parse_regions,
    read_regions_geojson,
    references_to_geojson,
)
from hcviz.app.references import (
    ReferenceBook,
    RefRegion,
    reference_path,
    regions_from_geojson,
)
from hcviz.app.sources import RecordingSource
from hcviz.app.state import AppState
from hcviz.cli import main
from hcviz.errors import GeoJSONError
from hcviz_testkit.app_fixtures import synthetic_recording_with_store

SQUARE = [[0, 0], [2, 0], [2, 2], [0, 2], [0, 0]]
BOW_TIE = [[0, 0], [2, 2], [2, 0], [0, 2], [0, 0]]


def feature(ring, *, holes=(), props=None, **extra):
    f = {"type": "Feature", "geometry": {"type": "Polygon", "coordinates": [ring, *holes]}}
    f["properties"] = {} if props is None else props
    f.update(extra)
    return f


def fc(*features):
    return {"type": "FeatureCollection", "features": list(features)}


def box(x0, y0, x1, y1):
    return [[x0, y0], [x1, y0], [x1, y1], [x0, y1], [x0, y0]]


def strict_json(text: str):
    def no_constant(name: str):
        raise ValueError(f"not strict JSON: {name}")

    return json.loads(text, parse_constant=no_constant)


def messages(st: AppState, level: str | None = None) -> list[str]:
    return [t for lv, t in st.messages if level is None or lv == level]


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A real recording of 40 synthetic sweeps with its store already filled."""
    return synthetic_recording_with_store(tmp_path_factory.mktemp("refs") / "rec.mcap", 40, seed=0)


@pytest.fixture
def rec(tmp_path: Path, recording: Path) -> Path:
    from hcviz_testkit.app_fixtures import copy_recording

    return copy_recording(recording, tmp_path)


def started(rec: Path) -> AppState:
    st = AppState(RecordingSource(rec))
    st.start(process=False)
    assert st.wait_idle(30)
    return st


# -- the shared parser ---------------------------------------------------------------------------


def test_bow_tie_is_repaired_with_a_note_by_the_shared_parser() -> None:
    notes: list[str] = []
    [(ident, poly)] = parse_regions(fc(feature(BOW_TIE, props={"id": "x"})), "up.geojson", notes=notes)
    assert ident == "x" and poly.is_valid and poly.area == pytest.approx(1.0)
    assert len(notes) == 1 and notes[0].startswith("up.geojson: feature 0: polygon was not valid")
    assert "repaired" in notes[0] and "largest part" in notes[0]


@pytest.mark.parametrize(
    ("ring", "message"),
    [
        ([[0, 0], [1, 0], [2, 0], [0, 0]], "degenerate"),
        ([[0, 0], [0, 0], [0, 0], [0, 0]], "degenerate"),
        ([[0, 0], [1e300, 0], [0, 1e300], [0, 0]], "outside the map extent"),
        ([[0, 0], [10**400, 0], [0, 1], [0, 0]], "outside the map extent"),
        ([[0, 0], [2e5, 0], [0, 1], [0, 0]], "outside the map extent"),
        ([[0, 0], [True, 0], [0, 1], [0, 0]], "not [x, y]"),
        ([[0, 0], [1, 0], [1, 1], [1, 0], [0, 0]], "no area left"),
    ],
)
def test_refused_polygons_name_the_source_and_feature(ring, message: str) -> None:
    with pytest.raises(GeoJSONError) as exc:
        parse_regions(fc(feature(SQUARE), feature(ring)), "ref.geojson")
    text = str(exc.value)
    assert text.startswith("ref.geojson: feature 1: ") and message in text and "\n" not in text


@pytest.mark.parametrize(
    ("feat", "message"),
    [
        (feature(SQUARE, props=[1, 2]), "properties must be an object or null (got list)"),
        (feature(SQUARE, props="desk"), "properties must be an object or null (got str)"),
        (feature(SQUARE, props={"id": {"a": 1}}), "id must be a string or a number (got dict)"),
        (feature(SQUARE, props={"label": [1]}), "label must be a string or a number (got list)"),
        (feature(SQUARE, props={"id": True}), "id must be a string or a number (got bool)"),
        (feature(SQUARE, id=float("nan")), "id is not a finite number"),
        (feature([[i * 1e-3, (i % 2) * 1e-3] for i in range(MAX_VERTICES + 5)]), f"more than {MAX_VERTICES}"),
    ],
)
def test_bad_properties_and_limits_are_one_line(feat, message: str) -> None:
    with pytest.raises(GeoJSONError) as exc:
        parse_regions(fc(feat), "ref.geojson")
    assert str(exc.value).startswith("ref.geojson: feature 0: ") and message in str(exc.value)


def test_too_many_features_and_null_properties() -> None:
    with pytest.raises(GeoJSONError, match=f"more than {MAX_FEATURES}"):
        parse_regions(fc(*[feature(SQUARE)] * (MAX_FEATURES + 1)), "big.geojson")
    [(ident, _)] = parse_regions(fc(feature(SQUARE, props=None) | {"properties": None}), "n.geojson")
    assert ident == "0"


def test_long_label_is_truncated_with_a_note() -> None:
    notes: list[str] = []
    [f] = parse_region_features(
        fc(feature(SQUARE, props={"label": "x" * 300, "id": "a\nb"})), "r", notes=notes
    )
    assert f.label == "x" * MAX_TEXT and f.id == "a b"
    assert any("truncated" in n for n in notes) and any("control characters" in n for n in notes)


def test_holes_are_kept_everywhere(tmp_path: Path) -> None:
    data = fc(feature(box(0, 0, 4, 4), holes=[box(1, 1, 2, 2)], props={"id": "ring"}))
    [(_, poly)] = parse_regions(data)
    assert len(poly.interiors) == 1 and poly.area == pytest.approx(15.0)
    [r] = regions_from_geojson(data)
    assert len(r.holes) == 1 and r.area == pytest.approx(15.0)
    book = ReferenceBook(tmp_path / "r.reference.geojson")
    book.replace([r])
    saved = strict_json(book.path.read_text())
    assert len(saved["features"][0]["geometry"]["coordinates"]) == 2
    assert saved["features"][0]["properties"]["area"] == pytest.approx(15.0)
    assert ReferenceBook(book.path).regions == [r]
    # a hole outside the shell is a repair (the largest part: the shell), with a note
    notes: list[str] = []
    [(_, poly)] = parse_regions(fc(feature(box(0, 0, 4, 4), holes=[box(5, 5, 6, 6)])), "h", notes=notes)
    assert (
        poly.area == pytest.approx(16.0)
        and len(poly.interiors) == 0
        and "Hole lies outside shell" in notes[0]
    )


def test_cli_evaluate_with_a_bad_reference_gives_one_line(tmp_path: Path, capsys) -> None:
    rec = synthetic_recording_with_store(tmp_path / "rec.mcap", 3, seed=0)
    bad = tmp_path / "bad.geojson"
    bad.write_text(json.dumps(fc(feature(SQUARE), feature(SQUARE, props=[1, 2]))))
    rc = main(["evaluate", str(rec), "--reference", str(bad), "--json"])
    err = capsys.readouterr().err
    assert rc == 2 and len(err.strip().splitlines()) == 1
    assert "bad.geojson: feature 1: properties must be an object or null" in err
    # a repairable polygon: the note goes to stderr before anything else runs
    fixable = tmp_path / "fixable.geojson"
    fixable.write_text(json.dumps(fc(feature(BOW_TIE))))
    rc = main(
        ["evaluate", str(rec), "--reference", str(fixable), "--truth", str(tmp_path / "none.json"), "--json"]
    )
    lines = capsys.readouterr().err.strip().splitlines()
    assert (
        rc == 2 and "fixable.geojson: feature 0: polygon was not valid" in lines[0] and "repaired" in lines[0]
    )
    assert "none.json" in lines[-1]
    assert [p.area for _, p in read_regions_geojson(fixable)] == [pytest.approx(1.0)]


# -- the app -------------------------------------------------------------------------------------


def test_self_intersecting_import_is_repaired_and_recompute_works_after_restart(rec: Path) -> None:
    st = started(rec)
    try:
        assert (
            st.import_reference(json.dumps(fc(feature(BOW_TIE, props={"label": "bow"}))), source="up.geojson")
            == 1
        )
        assert any("up.geojson: feature 0: polygon was not valid" in t for t in messages(st, "warning"))
        [r] = st.book.snapshot()
        assert r.polygon().is_valid and r.area == pytest.approx(1.0)
        assert st.wait_idle(30) and not st.recompute_errors
        assert st.analysis is not None and st.analysis.summary["regions"]["reference"] == 1
    finally:
        st.stop()
    saved = strict_json(reference_path(rec).read_text())
    assert Polygon(saved["features"][0]["geometry"]["coordinates"][0]).is_valid
    st2 = started(rec)  # a restart reads the saved file: still valid, recompute still works
    try:
        assert not st2.recompute_errors and not messages(st2, "warning")
        assert st2.analysis.summary["regions"]["reference"] == 1
    finally:
        st2.stop()


def test_a_self_intersecting_file_from_main_is_repaired_on_start(rec: Path) -> None:
    # what today's main saved: a bow-tie in the reference file
    reference_path(rec).write_text(json.dumps(fc(feature(BOW_TIE, props={"id": "ref-1"}), feature(SQUARE))))
    st = started(rec)
    try:
        assert not st.recompute_errors and len(st.book.regions) == 2
        assert any("feature 0: polygon was not valid" in t for t in messages(st, "warning"))
    finally:
        st.stop()


def test_properties_list_in_the_reference_file_the_app_starts_with_a_warning(rec: Path) -> None:
    ref = reference_path(rec)
    ref.write_text(
        json.dumps(
            fc(
                feature(box(0, 0, 1, 1), props=[1, 2]),
                feature(box(3, 3, 5, 5), props={"id": "good", "label": "kept"}),
            )
        )
    )
    st = AppState(RecordingSource(rec))
    warnings = messages(st, "warning")
    assert any("feature 0: properties must be an object or null" in t and "left out" in t for t in warnings)
    assert [(r.id, r.label) for r in st.book.regions] == [("good", "kept")]
    copies = list(rec.parent.glob("rec.reference.geojson.broken-*"))
    assert len(copies) == 1 and json.loads(copies[0].read_text())["features"][0]["properties"] == [1, 2]
    assert ref.exists()  # the good region stays in its file
    st.start(process=False)
    try:
        assert st.wait_idle(30) and not st.recompute_errors
    finally:
        st.stop()


def test_a_file_that_does_not_parse_never_stops_the_app(rec: Path) -> None:
    ref = reference_path(rec)
    for content in ("[1, 2]", '{"type": "FeatureCollection", "features": "no"}', "\xff\xfe", "[" * 100_000):
        ref.write_bytes(content.encode("latin-1"))
        st = AppState(RecordingSource(rec))
        assert st.book.regions == [] and any("kept aside" in t for t in messages(st, "warning"))
        assert not ref.exists()


def test_zero_area_and_huge_polygons_are_refused(rec: Path) -> None:
    st = AppState(RecordingSource(rec))
    for ring, message in [
        ([[0, 0], [1, 1], [2, 2], [0, 0]], "degenerate"),
        ([[0, 0], [1e300, 0], [0, 1e300], [0, 0]], "outside the map extent"),
    ]:
        with pytest.raises(GeoJSONError, match=message):
            st.import_reference(fc(feature(ring)), source="u.geojson")
        assert st.book.regions == [] and any(message in t for t in messages(st, "error"))
    for x, y in [(0, 0), (1, 1), (2, 2)]:
        st.add_draft_point(x, y)
    assert (
        st.finish_draft("line") is None
        and st.draft
        and any("degenerate" in t for t in messages(st, "warning"))
    )
    assert not reference_path(rec).exists()


def test_a_drawn_bow_tie_is_repaired_and_a_bow_tie_drag_is_refused(rec: Path) -> None:
    st = AppState(RecordingSource(rec))
    for x, y in [(0, 0), (2, 2), (2, 0), (0, 2)]:
        st.add_draft_point(x, y)
    region = st.finish_draft("tie")
    assert region is not None and region.polygon().is_valid and region.area == pytest.approx(1.0)
    assert any("repaired" in t for t in messages(st, "warning"))
    st.book.replace([RefRegion("sq", "square", [(0, 0), (2, 0), (2, 2), (0, 2)])])
    before = reference_path(rec).read_text()
    assert st.move_vertex("sq", 1, -1.0, 2.0) is False  # (2,0) → (-1,2): the outline crosses itself
    assert st.book.get("sq").coords == [(0, 0), (2, 0), (2, 2), (0, 2)]
    assert reference_path(rec).read_text() == before
    assert any("cross itself; not moved" in t for t in messages(st, "warning"))
    assert st.move_vertex("sq", 1, 3.0, 0.0) is True and st.book.get("sq").coords[1] == (3.0, 0.0)
    assert st.move_vertex("gone", 0, 0.0, 0.0) is False  # no traceback for a region merged away
    with pytest.raises(GeoJSONError, match="degenerate"):
        st.book.add([(0, 0), (1, 0), (2, 0)])
    assert all(r.polygon().is_valid for r in st.book.regions)


def test_a_region_added_by_hand_survives_the_next_edit_and_appears(rec: Path) -> None:
    ref = reference_path(rec)
    st = started(rec)
    try:
        for x, y in [(1, 1), (3, 1), (3, 3)]:
            st.add_draft_point(x, y)
        mine = st.finish_draft("drawn")
        assert mine is not None
        seen: list[list[str]] = []
        st.on("reference", lambda regions: seen.append([r.id for r in regions]))
        data = json.loads(ref.read_text())
        data["features"].append(feature(box(10, 10, 12, 12), props={"id": "hand", "label": "by hand"}))
        ref.write_text(json.dumps(data))
        # it appears without an edit (the recompute worker checks the file while idle) ...
        deadline = time.monotonic() + 20
        while not any("hand" in ids for ids in seen) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert any("hand" in ids for ids in seen)
        assert {r.id for r in st.book.regions} == {mine.id, "hand"}
        assert any("'hand' was added on disk" in t for t in messages(st, "info"))
        # ... and survives the next edit in the app
        for x, y in [(5, 5), (7, 5), (7, 7)]:
            st.add_draft_point(x, y)
        other = st.finish_draft("second")
        assert other is not None and other.id not in ("hand", mine.id)
        saved = regions_from_geojson(strict_json(ref.read_text()))
        assert [r.id for r in saved] == [mine.id, "hand", other.id]
        assert st.wait_idle(30) and not st.recompute_errors
        assert st.analysis.summary["regions"]["reference"] == 3
    finally:
        st.stop()


# -- the merge, region by region ----------------------------------------------------------------


def write_regions(path: Path, regions: list[RefRegion]) -> None:
    path.write_text(json.dumps(references_to_geojson(regions)))
    st = os.stat(path)
    os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns + 1_000_000))  # even on a coarse clock


def sq(rid: str, x: float, label: str | None = None) -> RefRegion:
    return RefRegion(rid, label or rid, [(x, 0.0), (x + 1, 0.0), (x + 1, 1.0), (x, 1.0)])


def test_merge_disk_wins_for_regions_the_app_did_not_edit(tmp_path: Path) -> None:
    path = tmp_path / "r.reference.geojson"
    write_regions(path, [sq("a", 0), sq("b", 2), sq("c", 4)])
    book = ReferenceBook(path)
    write_regions(path, [sq("a", 0, "renamed on disk"), sq("c", 4), sq("d", 6)])  # b deleted, d added
    assert book.refresh() is True
    assert [(r.id, r.label) for r in book.regions] == [("a", "renamed on disk"), ("c", "c"), ("d", "d")]
    notes = " | ".join(t for _, t in book.take_notes())
    assert (
        "'a' was changed on disk" in notes and "'b' was removed on disk" in notes and "'d' was added" in notes
    )
    assert book.refresh() is False  # nothing new


def test_merge_keeps_the_apps_edits_against_a_stale_writer(tmp_path: Path) -> None:
    path = tmp_path / "r.reference.geojson"
    write_regions(path, [sq("a", 0), sq("b", 2), sq("c", 4)])
    stale = path.read_text()
    book = ReferenceBook(path)
    book.rename("a", "mine")  # edited in the app
    book.delete("b")  # deleted in the app
    new = book.add([(8, 0), (9, 0), (9, 1)], "drawn")
    # another tool writes its old copy of the file plus one region of its own
    data = json.loads(stale)
    data["features"].append(feature(box(20, 0, 21, 1), props={"id": "tool"}))
    path.write_text(json.dumps(data))
    book.rename("c", "c2")  # the next edit merges first
    assert [(r.id, r.label) for r in book.regions] == [
        ("a", "mine"),
        ("c", "c2"),
        (new.id, "drawn"),
        ("tool", "tool"),
    ]
    on_disk = regions_from_geojson(strict_json(path.read_text()))
    assert [(r.id, r.label) for r in on_disk] == [(r.id, r.label) for r in book.regions]


def test_merge_conflicts_keep_both_versions(tmp_path: Path) -> None:
    path = tmp_path / "r.reference.geojson"
    write_regions(path, [sq("a", 0), sq("b", 2), sq("c", 4)])
    book = ReferenceBook(path)
    # the app edits a, b and c; the file is then changed behind its back from the original
    book._edited |= {"a", "b", "c"}
    book.regions = [sq("a", 0, "app's a"), sq("c", 4, "app's c")]  # b deleted in the app
    write_regions(path, [sq("a", 0, "disk's a"), sq("b", 2, "disk's b")])  # c deleted on disk
    book.refresh()
    got = [(r.id, r.label) for r in book.regions]
    assert got == [("a", "app's a"), ("c", "app's c"), ("a-disk", "disk's a (from disk)"), ("b", "disk's b")]
    notes = " | ".join(t for _, t in book.take_notes())
    assert (
        "changed both in the app and on disk" in notes
        and "kept the app's" in notes
        and "kept the disk's" in notes
    )
    assert [(r.id, r.label) for r in regions_from_geojson(strict_json(path.read_text()))] == got


def test_merge_same_size_same_mtime_change_is_seen_before_an_edit(tmp_path: Path) -> None:
    path = tmp_path / "r.reference.geojson"
    write_regions(path, [sq("a", 0, "aaaa")])
    book = ReferenceBook(path)
    st = os.stat(path)
    path.write_text(path.read_text().replace("aaaa", "bbbb"))
    os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns))
    assert book.refresh() is False  # a stat alone cannot tell
    book.add([(5, 5), (6, 5), (6, 6)], "x")  # an edit hashes the file
    assert book.get("a").label == "bbbb"


def test_a_vanished_or_broken_file_is_written_again(tmp_path: Path) -> None:
    path = tmp_path / "r.reference.geojson"
    book = ReferenceBook(path)
    book.add([(0, 0), (1, 0), (1, 1)], "x")
    path.unlink()
    book.refresh()
    assert [r.label for r in regions_from_geojson(strict_json(path.read_text()))] == ["x"]
    path.write_text('{"type": "FeatureCollection", "features": [')  # an editor saving half a file
    os.utime(path, ns=(0, 1))
    book.refresh()
    assert [r.label for r in regions_from_geojson(strict_json(path.read_text()))] == ["x"]
    aside = list(tmp_path.glob("r.reference.geojson.broken-*"))
    assert len(aside) == 1 and aside[0].read_text().endswith("[")


def test_a_half_written_file_is_left_to_settle_by_the_periodic_refresh(tmp_path: Path) -> None:
    path = tmp_path / "r.reference.geojson"
    book = ReferenceBook(path)
    book.add([(0, 0), (1, 0), (1, 1)], "x")
    path.write_text('{"type": "FeatureCollection", "features": [')  # being written right now
    assert book.refresh() is False
    assert path.read_text().endswith("[") and not list(tmp_path.glob("*.broken-*"))
    data = fc(
        *strict_json(json.dumps(references_to_geojson(book.regions)))["features"],
        feature(box(5, 5, 6, 6), props={"id": "later"}),
    )
    path.write_text(json.dumps(data))  # ... and finished
    assert book.refresh() is True and [r.id for r in book.regions] == ["ref-1", "later"]
    path.write_text("{")  # an edit cannot wait: the half file is kept aside
    book.rename("later", "y")
    assert len(list(tmp_path.glob("*.broken-*"))) == 1
    assert [r.label for r in regions_from_geojson(strict_json(path.read_text()))] == ["x", "y"]
