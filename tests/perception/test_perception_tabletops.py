"""Tabletop candidate extraction on synthetic raycast scenes (rules applied only afterwards)."""

from __future__ import annotations

import numpy as np
import pytest

from hcviz.geometry import CameraIntrinsics
from hcviz.params import PerceptionParams, TableRules
from hcviz.perception.fusion import fuse_frames, observed_floor_cells
from hcviz.perception.tabletops import (
    apply_table_rules,
    connected_pieces,
    extract_tabletop_candidates,
    pieces_to_observations,
    plain_multiplane_ransac,
)
from hcviz_testkit.box_scenes import office_boxes, synthetic_sweep

PARAMS = PerceptionParams()


@pytest.fixture(scope="module")
def sweep():
    # 34 frames at 320x240 (tilt +30 and 0) are enough to see every surface of the box office
    return synthetic_sweep(intr=CameraIntrinsics.xtion(320, 240), tilts_deg=(30.0, 0.0))


@pytest.fixture(scope="module")
def candidates(sweep):
    return extract_tabletop_candidates(sweep, PerceptionParams(depth_stride=1))


def _near(obs, x, y, z, tol=0.15):
    return [o for o in obs if abs(o.x - x) < tol and abs(o.y - y) < tol and abs(o.z - z) < 0.03]


def test_two_tables_at_the_same_height_are_two_candidates(candidates):
    obs, _ = candidates
    a = _near(obs, 1.6, 1.4, 0.72)
    b = _near(obs, 1.6, 0.0, 0.72)
    assert len(a) == 1 and len(b) == 1
    for o in a + b:
        assert 0.85 < o.area <= 0.96 + 0.02  # 1.2 x 0.8 top, seen from above
        assert o.angle_deg < 2.0
        assert o.n_points > 300
        # polygon is counter-clockwise
        x, y = o.polygon[:, 0], o.polygon[:, 1]
        assert (x * np.roll(y, -1) - np.roll(x, -1) * y).sum() > 0


def test_floor_is_a_candidate_that_the_rules_reject(candidates):
    obs, _ = candidates
    floor = [o for o in obs if abs(o.z) < 0.02]
    assert floor and max(o.area for o in floor) > 10.0
    kept = apply_table_rules(obs, TableRules())
    assert all(abs(o.z) > 0.5 for o in kept)
    heights = sorted(round(o.z, 2) for o in kept)
    assert len(kept) == 3, (
        heights
    )  # two desks + meeting table; safebox (0.5 m) and block (0.9 m, 0.2 m²) rejected
    assert _near(obs, -2.2, 1.9, 0.5), "safebox top is stored as a candidate"


def test_floor_cells(candidates):
    _, cells = candidates
    assert cells.dtype == np.int32 and cells.ndim == 2 and cells.shape[1] == 2
    assert len(np.unique(cells, axis=0)) == len(cells)
    assert len(cells) > 200
    # inside the 6 x 5 m room
    assert cells[:, 0].min() >= -16 and cells[:, 0].max() <= 15
    assert cells[:, 1].min() >= -14 and cells[:, 1].max() <= 13


def test_observed_floor_cells():
    pts = np.array([[0.05, 0.05, 0.0], [0.15, 0.1, 0.01], [-0.1, 0.3, -0.02], [1.0, 1.0, 0.7]])
    cells = observed_floor_cells(pts)
    assert sorted(map(tuple, cells.tolist())) == [(-1, 1), (0, 0)]


def test_connected_pieces_split_by_gap():
    g = np.stack(np.meshgrid(np.arange(0, 1, 0.03), np.arange(0, 1, 0.03)), -1).reshape(-1, 2)
    a = np.c_[g, np.full(len(g), 0.72)]
    far = a + [1.2, 0, 0]  # 0.23 m gap
    close = a + [1.02, 0, 0]  # 0.05 m gap < cluster_distance
    assert len(connected_pieces(np.concatenate([a, far]), 0.08, 10)) == 2
    assert len(connected_pieces(np.concatenate([a, close]), 0.08, 10)) == 1
    # small crumbs are dropped
    crumbs = np.array([[5.0, 5.0, 0.72], [5.01, 5.0, 0.72]])
    assert len(connected_pieces(np.concatenate([a, crumbs]), 0.08, 10)) == 1


def test_baseline_finds_the_same_tables(sweep, candidates):
    obs, _ = candidates
    raw = fuse_frames(sweep.frames, 2, PARAMS.max_range)
    base = pieces_to_observations(plain_multiplane_ransac(raw, PARAMS), 1, "WP1", 0.0)
    rules = TableRules()
    fast_t = sorted((round(o.x, 1), round(o.y, 1)) for o in apply_table_rules(obs, rules))
    base_t = sorted((round(o.x, 1), round(o.y, 1)) for o in apply_table_rules(base, rules))
    assert fast_t == base_t


def test_all_depth_missing():
    sw = synthetic_sweep(intr=CameraIntrinsics.xtion(160, 120), pans_deg=(0.0, 20.0), tilts_deg=(30.0,))
    for f in sw.frames:
        f.depth[:] = np.nan
    obs, cells = extract_tabletop_candidates(sw, PARAMS)
    assert obs == [] and cells.shape == (0, 2)


def test_boxes_fixture_is_sane():
    assert len(office_boxes()) >= 10
