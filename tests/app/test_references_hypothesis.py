"""Property-based checks over reference GeoJSON (issue 20): whatever a file or an upload holds,
parsing gives valid polygons or one GeoJSONError, an import never breaks the next recompute, and
what is saved is strict JSON that reloads to the same regions."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hcviz.analysis.geojson import MAX_COORD, parse_region_features, parse_regions
from hcviz.app.references import ReferenceBook, reference_path, regions_from_geojson
from hcviz.app.sources import RecordingSource
from hcviz.app.state import AppState
from hcviz.errors import GeoJSONError
from hcviz_testkit.app_fixtures import synthetic_recording_with_store

SETTINGS = settings(
    max_examples=100,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)

junk = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(-(10**30), 10**30)
    | st.floats(allow_nan=True, allow_infinity=True)
    | st.text(max_size=8),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=5), inner, max_size=4),
    max_leaves=12,
)

sane = st.floats(-20, 20, allow_nan=False, allow_infinity=False)
number = (
    sane
    | st.integers(-20, 20)
    | st.sampled_from([math.nan, math.inf, -math.inf, 1e300, -1e300, MAX_COORD * 2, 10**400, 0.0])
    | st.booleans()
    | st.text(max_size=3)
    | st.none()
)
position = st.one_of(
    st.tuples(sane, sane).map(list),
    st.tuples(number, number).map(list),
    st.lists(number, max_size=4),
    junk,
)
ring = st.one_of(
    st.lists(st.tuples(sane, sane).map(list), min_size=3, max_size=8),  # often self-intersecting
    st.lists(position, max_size=7),
    st.builds(
        lambda x, y, s: [[x, y], [x + s, y + s], [x + s, y], [x, y + s], [x, y]],
        sane,
        sane,
        st.floats(0.01, 5),
    ),  # bow-tie
    st.builds(
        lambda x, y, w, h: [[x, y], [x + w, y], [x + w, y + h], [x, y + h], [x, y]],
        sane,
        sane,
        st.floats(0, 5),
        st.floats(0, 5),
    ),  # box, zero area when w or h is 0
    junk,
)
geometry = st.one_of(
    st.builds(
        lambda rings: {"type": "Polygon", "coordinates": rings}, st.lists(ring, min_size=1, max_size=3)
    ),
    st.builds(
        lambda t, c: {"type": t, "coordinates": c},
        st.sampled_from(["Point", "LineString", "MultiPolygon"]),
        junk,
    ),
    junk,
)
name = st.none() | st.text(max_size=250) | st.integers() | st.floats() | st.booleans() | junk
properties = st.one_of(
    st.none(),
    st.fixed_dictionaries({}, optional={"id": name, "label": name, "name": name, "area": junk, "x": junk}),
    junk,
)
good_ring = st.one_of(
    st.builds(
        lambda x, y, w, h: [[x, y], [x + w, y], [x + w, y + h], [x, y + h], [x, y]],
        sane,
        sane,
        st.floats(0.1, 5),
        st.floats(0.1, 5),
    ),
    st.builds(
        lambda x, y, s: [[x, y], [x + s, y + s], [x + s, y], [x, y + s], [x, y]],
        sane,
        sane,
        st.floats(0.1, 5),
    ),  # bow-tie: repaired
    st.lists(st.tuples(sane, sane).map(list), min_size=3, max_size=8),
)
good_polygon = st.builds(
    lambda shell, holes: {"type": "Polygon", "coordinates": [shell, *holes]},
    good_ring,
    st.lists(good_ring, max_size=1),
)
good_properties = st.one_of(
    st.none(),
    st.fixed_dictionaries(
        {},
        optional={
            "id": st.text(max_size=250) | st.integers(-5, 5),
            "label": st.text(max_size=250),
            "kind": st.just("reference"),
        },
    ),
)
good_feature = st.builds(
    lambda g, p: {"type": "Feature", "geometry": g, "properties": p}, good_polygon, good_properties
)
feature = st.one_of(
    good_feature,
    good_feature,
    st.builds(lambda g, p: {"type": "Feature", "geometry": g, "properties": p}, geometry, properties),
    st.builds(
        lambda g, p, i: {"type": "Feature", "geometry": g, "properties": p, "id": i},
        geometry,
        properties,
        name,
    ),
    junk,
)
collection = st.one_of(
    st.builds(lambda fs: {"type": "FeatureCollection", "features": fs}, st.lists(good_feature, max_size=4)),
    st.builds(lambda fs: {"type": "FeatureCollection", "features": fs}, st.lists(feature, max_size=5)),
    st.builds(lambda fs: {"type": "FeatureCollection", "features": fs}, junk),
    junk,
)


def strict_json(text: str):
    def no_constant(name: str):
        raise ValueError(f"not strict JSON: {name}")

    return json.loads(text, parse_constant=no_constant)


def key(regions):
    return [(r.id, r.label, r.coords, r.holes) for r in regions]


@SETTINGS
@given(collection)
def test_parsing_gives_valid_polygons_or_one_geojson_error(data) -> None:
    for drop in (False, True):
        notes: list[str] = []
        try:
            feats = parse_region_features(data, "h.geojson", notes=notes, drop_invalid=drop)
        except GeoJSONError as exc:
            assert str(exc).startswith("h.geojson: ") and "\n" not in str(exc)
            continue
        for f in feats:
            assert f.polygon.is_valid and math.isfinite(f.polygon.area) and f.polygon.area > 0
        assert all(n.startswith("h.geojson: ") and "\n" not in n for n in notes)
    try:  # the same through JSON text (NaN literals and all), and the CLI's view
        parse_regions(json.loads(json.dumps(data)), "h.geojson")
    except GeoJSONError:
        pass


@pytest.fixture(scope="module")
def app(tmp_path_factory: pytest.TempPathFactory):
    rec = synthetic_recording_with_store(tmp_path_factory.mktemp("hyp") / "rec.mcap", 20, seed=1)
    state = AppState(RecordingSource(rec))
    state._load_processed()
    yield state
    state.stop()


@SETTINGS
@given(collection, st.booleans())
def test_an_import_never_breaks_recompute_and_what_is_saved_reloads(
    app: AppState, data, replace: bool
) -> None:
    before = key(app.book.snapshot())
    try:
        app.import_reference(json.dumps(data), replace=replace, source="upload.geojson")
    except GeoJSONError:
        assert key(app.book.snapshot()) == before  # a refused upload changes nothing
    app.recompute_now()  # raises on a broken reference polygon
    for r in app.book.snapshot():
        assert r.polygon().is_valid and r.area > 0
    path = reference_path(app.source.recording)
    if path.exists():
        notes: list[str] = []
        saved = regions_from_geojson(strict_json(path.read_text()), notes=notes)
        assert key(saved) == key(app.book.snapshot()) and not notes
        assert key(ReferenceBook(path).regions) == key(saved)
    if len(app.book.regions) > 40:
        app.book.replace([])


@SETTINGS
@given(st.lists(st.tuples(st.integers(0, 5), sane, sane), max_size=12))
def test_vertex_moves_never_leave_an_invalid_polygon(tmp_path: Path, moves) -> None:
    path = tmp_path / "moves.reference.geojson"
    path.unlink(missing_ok=True)
    book = ReferenceBook(path)
    r = book.add([(0, 0), (4, 0), (4, 3), (2, 5), (0, 3)], "pentagon")
    for index, x, y in moves:
        try:
            book.move_vertex(r.id, index % 5, (x, y))
        except GeoJSONError:
            pass
        poly = book.get(r.id).polygon()
        assert poly.is_valid and poly.area > 0
    assert key(ReferenceBook(path).regions) == key(book.regions)


def test_a_vertex_merged_away_by_a_move_cannot_be_moved(tmp_path: Path) -> None:
    """Found by the property above: moving vertex 4 onto vertex 0 merges them, and a second move of
    vertex 4 then named a vertex that no longer exists (an IndexError, not a refusal)."""
    book = ReferenceBook(tmp_path / "m.reference.geojson")
    r = book.add([(0, 0), (4, 0), (4, 3), (2, 5), (0, 3)], "pentagon")
    book.move_vertex(r.id, 4, (0.0, 0.0))
    n = len(book.get(r.id).coords)
    with pytest.raises(GeoJSONError, match=f"has no vertex {n}"):
        book.move_vertex(r.id, n, (1.0, 1.0))
    assert book.get(r.id).polygon().is_valid
