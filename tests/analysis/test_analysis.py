"""Density map and peaks, scoring against reference regions, region GeoJSON."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from shapely.geometry import Polygon, box

from hcviz.analysis import (
    Grid,
    classify_peaks,
    density_coverage,
    density_map,
    density_map_naive,
    find_peaks,
    observed_mask_from_cells,
    read_regions_geojson,
    regions_geojson_from_polygons,
    score_regions,
    write_geojson,
)
from hcviz.errors import GeoJSONError
from hcviz.params import DensityParams

P = DensityParams()


def closed_form(r2: np.ndarray, sigma2: float = 1.0) -> np.ndarray:
    return np.exp(-r2 / (2 * sigma2)) / (2 * np.pi * sigma2)


# ---------------------------------------------------------------- grid


def test_grid_geometry() -> None:
    g = Grid.from_bounds(0, 0, 40, 30, 0.1)
    assert g.shape == (300, 400)
    xs, ys = g.centers()
    assert xs[0] == pytest.approx(0.05) and ys[-1] == pytest.approx(29.95)
    assert g.cell_of(np.array([[0.05, 0.15]])).tolist() == [[1, 0]]
    assert np.allclose(g.xy_of(np.array([[1, 0]])), [[0.05, 0.15]])


# ---------------------------------------------------------------- density


def test_single_detection_matches_closed_form() -> None:
    g = Grid.from_bounds(0, 0, 10, 10, 0.1)
    p = np.array([[5.05, 4.95]])  # a cell centre
    dm = density_map(p, g, None, P)
    xs, ys = g.centers()
    for r, c in [(49, 50), (49, 55), (60, 40), (49, 75), (10, 90)]:
        r2 = (xs[c] - 5.05) ** 2 + (ys[r] - 4.95) ** 2
        assert dm.values[r, c] == pytest.approx(closed_form(r2), rel=1e-4, abs=1e-9)
    assert dm.values[49, 50] == pytest.approx(1 / (2 * np.pi))
    # one detection integrates to one (all of it inside this grid up to the 5 sigma tail)
    assert dm.values.sum() * 0.01 == pytest.approx(1.0, abs=2e-3)


def test_sigma2_is_the_variance() -> None:
    g = Grid.from_bounds(0, 0, 10, 10, 0.1)
    dm = density_map(np.array([[5.05, 5.05]]), g, None, DensityParams(sigma2=0.25))
    assert dm.values[50, 50] == pytest.approx(1 / (2 * np.pi * 0.25), rel=1e-4)
    assert dm.values[50, 60] == pytest.approx(closed_form(1.0, 0.25), rel=1e-3)


def test_fast_matches_naive_off_centre_and_outside_grid() -> None:
    rng = np.random.default_rng(0)
    g = Grid.from_bounds(0, 0, 8, 6, 0.1)
    pts = np.concatenate([rng.uniform([0, 0], [8, 6], (40, 2)), [[-1.0, 3.0], [9.5, 2.0]]])  # two outside
    fast = density_map(pts, g, None, P).values
    naive = density_map_naive(pts, g, P)
    assert np.abs(fast - naive).max() < 2e-3 * naive.max()
    assert fast[30, 0] > 0.05  # the detection 1 m left of the grid still contributes


def test_unobserved_cells_are_masked() -> None:
    g = Grid.from_bounds(0, 0, 4, 4, 0.1)
    observed = np.ones(g.shape, bool)
    observed[:, :20] = False
    dm = density_map(np.array([[1.0, 2.0]]), g, observed, P)
    assert np.isnan(dm.values[:, :20]).all() and np.isfinite(dm.values[:, 20:]).all()
    assert dm.values[20, 20] > 0  # a detection in an unobserved cell still spreads into observed ones
    with pytest.raises(ValueError, match="shape"):
        density_map(np.zeros((1, 2)), g, np.ones((3, 3), bool), P)


def test_no_detections_gives_zero_map_and_no_peaks() -> None:
    g = Grid.from_bounds(0, 0, 4, 4, 0.1)
    dm = density_map(np.zeros((0, 2)), g, None, P)
    assert (dm.values == 0).all()
    assert find_peaks(dm, P).shape == (0, 2)


def test_observed_mask_from_cells() -> None:
    g = Grid.from_bounds(0, 0, 2, 1, 0.1)  # 10 x 20
    # a coarse lattice (0.5 m): cell (ix=1, iy=0) covers x in [0.5, 1), y in [0, 0.5)
    m = observed_mask_from_cells(np.array([[1, 0]], np.int32), 0.5, g)
    assert m.sum() == 25 and m[:5, 5:10].all()
    # a fine lattice (0.05 m): one lattice cell marks the grid cell it falls in
    m = observed_mask_from_cells(np.array([[3, 5]], np.int32), 0.05, g)  # centre (0.175, 0.275)
    assert m.sum() == 1 and m[2, 1]
    # negative lattice indices and cells off the grid
    g2 = Grid.from_bounds(-1, -1, 1, 1, 0.5)
    m = observed_mask_from_cells(np.array([[-2, -2], [40, 40]], np.int32), 0.5, g2)
    assert m.sum() == 1 and m[0, 0]
    assert not observed_mask_from_cells(np.zeros((0, 2), np.int32), 0.5, g2).any()


# ---------------------------------------------------------------- peaks


def blobs(separation: float, n: int = 50) -> np.ndarray:
    return np.concatenate([np.tile([[5.0, 5.0]], (n, 1)), np.tile([[5.0 + separation, 5.0]], (n, 1))])


def test_peaks_two_blobs_close_make_one_far_make_two() -> None:
    g = Grid.from_bounds(0, 0, 12, 10, 0.1)
    one = find_peaks(density_map(blobs(1.5), g, None, P), P)
    assert len(one) == 1 and one[0] == pytest.approx([5.75, 5.05], abs=0.06)
    two = find_peaks(density_map(blobs(3.0), g, None, P), P)
    assert len(two) == 2
    assert np.linalg.norm(two[0] - two[1]) >= 2.0
    assert sorted(two[:, 0]) == pytest.approx([5.05, 7.95], abs=0.25)


def test_peak_min_distance_and_fraction() -> None:
    g = Grid.from_bounds(0, 0, 12, 10, 0.1)
    dm = density_map(blobs(3.0), g, None, P)
    assert len(find_peaks(dm, DensityParams(peak_min_distance=3.5))) == 1
    weak = np.concatenate([blobs(3.0), np.tile([[5.0, 9.0]], (5, 1))])  # 10 % of a big blob
    dmw = density_map(weak, Grid.from_bounds(0, 0, 12, 14, 0.1), None, P)
    assert len(find_peaks(dmw, P)) == 2
    assert len(find_peaks(dmw, DensityParams(peak_min_fraction=0.05))) == 3


def test_peaks_only_in_observed_cells() -> None:
    g = Grid.from_bounds(0, 0, 12, 10, 0.1)
    observed = np.ones(g.shape, bool)
    observed[:, 65:] = False  # hide the right blob's top
    pk = find_peaks(density_map(blobs(3.0), g, observed, P), P)
    assert all(x < 6.5 for x in pk[:, 0])
    assert len(pk) >= 1


def test_classify_peaks() -> None:
    regions = [box(0, 0, 2, 2), box(10, 0, 12, 2)]
    peaks = np.array([[1, 1], [2.3, 1], [5, 5], [10, 1], [12.5, 2.4]])
    pc = classify_peaks(peaks, regions, 0.5)
    assert pc.labels == ["within", "near", "outside", "within", "outside"]  # last: 0.64 away
    assert (pc.within, pc.near, pc.outside) == (2, 1, 2)
    assert classify_peaks(peaks, [], 0.5).outside == 5
    assert classify_peaks(np.zeros((0, 2)), regions, 0.5).labels == []


def test_density_coverage() -> None:
    g = Grid.from_bounds(0, 0, 20, 20, 0.1)
    dm = density_map(np.array([[10.0, 10.0]]), g, None, P)
    cov = density_coverage(dm, [box(9, 9, 11, 11)])  # ±1 sigma square
    assert cov == pytest.approx(0.6827**2, abs=0.01)
    assert density_coverage(dm, []) == 0.0


# ---------------------------------------------------------------- scoring


def test_iou_of_squares_offset_by_half() -> None:
    s = score_regions([box(0, 0, 1, 1)], [box(0.5, 0, 1.5, 1)])
    assert s.matches == [(0, 0, pytest.approx(1 / 3))]
    assert s.mean_iou == pytest.approx(1 / 3)
    assert (s.reference_covered, s.extra) == (1, 0)


def test_one_to_one_matching_covered_and_extra() -> None:
    gen = [box(5, 5, 6, 6), box(0, 0, 1, 1), box(0.1, 0, 1.1, 1), box(20, 20, 21, 21)]
    ref = [box(0, 0, 1, 1), box(5.5, 5, 6.5, 6), box(30, 30, 31, 31)]
    s = score_regions(gen, ref)
    assert sorted(s.matches) == [(0, 1, pytest.approx(1 / 3)), (1, 0, pytest.approx(1.0))]
    assert s.covered_ids == [0, 1] and s.reference_covered == 2
    assert s.extra_ids == [2, 3] and s.extra == 2
    assert s.mean_iou == pytest.approx((1 + 1 / 3) / 2)
    assert s.iou.shape == (4, 3)


def test_min_iou_threshold() -> None:
    gen, ref = [box(0, 0, 1, 1)], [box(0.95, 0, 1.95, 1)]  # IoU 0.05/1.95
    assert score_regions(gen, ref).reference_covered == 0
    assert score_regions(gen, ref, min_iou=0.01).reference_covered == 1


def test_area_precision_recall_ipa_definition() -> None:
    # generated: A (1 m², half on R1), B (4 m², inside R2 = 8 m²); reference R1 (1 m²), R2 (8 m²)
    gen = [box(0, 0, 1, 1), box(10, 0, 12, 2)]
    ref = [box(0.5, 0, 1.5, 1), box(10, 0, 14, 2)]
    s = score_regions(gen, ref)
    assert s.area_precision == pytest.approx((0.5 + 4) / (1 + 4))
    assert s.area_recall == pytest.approx((0.5 + 4) / (1 + 8))
    assert s.area_precision_mean == pytest.approx((0.5 + 1.0) / 2)
    assert s.area_recall_mean == pytest.approx((0.5 + 0.5) / 2)


def test_scoring_empty_sides() -> None:
    s = score_regions([], [box(0, 0, 1, 1)])
    assert (s.generated, s.reference, s.reference_covered, s.extra) == (0, 1, 0, 0)
    assert s.area_recall == 0.0 and s.mean_iou == 0.0
    s = score_regions([box(0, 0, 1, 1)], [])
    assert s.extra == 1 and s.area_precision == 0.0
    json.dumps(s.to_dict())


# ---------------------------------------------------------------- GeoJSON


def fc(*geoms: dict, props: list[dict] | None = None) -> dict:
    return {
        "type": "FeatureCollection",
        "features": [
            {"type": "Feature", "properties": (props or [{}] * len(geoms))[i], "geometry": g}
            for i, g in enumerate(geoms)
        ],
    }


SQUARE = {"type": "Polygon", "coordinates": [[[0, 0], [1, 0], [1, 1], [0, 1], [0, 0]]]}


def test_geojson_round_trip(tmp_path: Path) -> None:
    items = [
        ("desk-1", box(0, 0, 2, 1), {"label": "desk"}),
        ("meeting", Polygon([(5, 5), (8, 5), (8, 7)], [[(6.5, 5.2), (7.5, 5.2), (7.5, 5.8)]]), {}),
    ]
    path = tmp_path / "sub" / "ref.geojson"
    write_geojson(path, regions_geojson_from_polygons(items))
    back = read_regions_geojson(path)
    assert [i for i, _ in back] == ["desk-1", "meeting"]
    for (_, p, _), (_, q) in zip(items, back):
        assert p.symmetric_difference(q).area < 1e-12
    data = json.loads(path.read_text())
    ring = data["features"][0]["geometry"]["coordinates"][0]
    assert ring[0] == ring[-1] and Polygon(ring).exterior.is_ccw
    assert data["features"][0]["properties"]["area"] == pytest.approx(2.0)
    assert not list(path.parent.glob(".*tmp"))


def test_geojson_ids_from_properties_or_index(tmp_path: Path) -> None:
    path = tmp_path / "r.geojson"
    path.write_text(json.dumps(fc(SQUARE, SQUARE, SQUARE, props=[{"label": "a"}, {"id": 7}, {}])))
    assert [i for i, _ in read_regions_geojson(path)] == ["a", "7", "2"]


@pytest.mark.parametrize(
    ("content", "message"),
    [
        ("{not json", "not a GeoJSON file (not JSON"),
        (json.dumps([1, 2]), "not a GeoJSON FeatureCollection"),
        (json.dumps({"type": "Feature"}), "not a GeoJSON FeatureCollection"),
        (json.dumps({"type": "FeatureCollection"}), "no 'features' list"),
        (
            json.dumps(fc(SQUARE, SQUARE, SQUARE, {"type": "LineString", "coordinates": [[0, 0], [1, 1]]})),
            "feature 3: geometry is LineString, expected Polygon",
        ),
        (
            json.dumps(fc({"type": "MultiPolygon", "coordinates": []})),
            "feature 0: geometry is MultiPolygon, expected Polygon",
        ),
        (json.dumps(fc({"type": "Point", "coordinates": [0, 0]})), "geometry is Point, expected Polygon"),
        (
            json.dumps({"type": "FeatureCollection", "features": [{"type": "Feature", "geometry": None}]}),
            "has no geometry",
        ),
        (json.dumps(fc({"type": "Polygon", "coordinates": []})), "no coordinates"),
        (json.dumps(fc({"type": "Polygon", "coordinates": [[[0, 0], [1, 1]]]})), "at least 3 positions"),
        (
            json.dumps(fc({"type": "Polygon", "coordinates": [[[0, 0], [1, 1], [2, 2], [0, 0]]]})),
            "degenerate",
        ),
        # a bow-tie is repaired (tests/app/test_references.py); a spike with no area left is refused
        (
            json.dumps(fc({"type": "Polygon", "coordinates": [[[0, 0], [1, 0], [1, 1], [1, 0], [0, 0]]]})),
            "not valid",
        ),
        (
            json.dumps(fc({"type": "Polygon", "coordinates": [[[0, 0], ["a", 1], [1, 0], [0, 0]]]})),
            "not [x, y]",
        ),
        (
            '{"type": "FeatureCollection", "features": [{"type": "Feature", "geometry": {"type": "Polygon", '
            '"coordinates": [[[0, 0], [NaN, 1], [1, 0], [0, 0]]]}}]}',
            "non-finite",
        ),
    ],
)
def test_bad_geojson_gives_one_line_error(tmp_path: Path, content: str, message: str) -> None:
    path = tmp_path / "bad.geojson"
    path.write_text(content)
    with pytest.raises(GeoJSONError) as exc:
        read_regions_geojson(path)
    text = str(exc.value)
    assert message in text and text.startswith(str(path)) and "\n" not in text


def test_missing_geojson_file(tmp_path: Path) -> None:
    with pytest.raises(GeoJSONError, match="cannot read"):
        read_regions_geojson(tmp_path / "nope.geojson")


def test_writer_rejects_non_polygons() -> None:
    with pytest.raises(GeoJSONError, match="not a Polygon"):
        regions_geojson_from_polygons([("x", box(0, 0, 1, 1).boundary, {})])  # type: ignore[list-item]


def test_sweep_precision_recall_counts_repeated_person_detections_as_correct():
    from hcviz.workflows.evaluate import sweep_precision_recall

    truth = np.array([[0.0, 0.0], [3.0, 0.0]])
    # the first person seen in three frames, plus one detection far from anybody
    found = np.array([[0.1, 0.0], [0.0, 0.2], [-0.1, 0.1], [6.0, 6.0]])
    p_people, r_people = sweep_precision_recall(found, truth, one_to_one=False)
    assert p_people == pytest.approx(3 / 4) and r_people == pytest.approx(1 / 2)
    # chairs are matched one-to-one: a duplicate left after τd is a false detection
    p_chairs, r_chairs = sweep_precision_recall(found, truth, one_to_one=True)
    assert p_chairs == pytest.approx(1 / 4) and r_chairs == pytest.approx(1 / 2)
    assert sweep_precision_recall(np.zeros((0, 2)), truth) == (None, 0.0)
    assert sweep_precision_recall(found, np.zeros((0, 2)), one_to_one=False) == (0.0, None)
