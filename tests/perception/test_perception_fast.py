"""The fast perception path (issue 26) gives what the reference path gives, bit for bit."""

from __future__ import annotations

import numpy as np
import pytest

from hcviz.geometry import CameraIntrinsics
from hcviz.params import PerceptionParams
from hcviz.perception import Detection, SweepPerception
from hcviz.perception.fusion import fuse_frames, voxel_downsample, voxel_downsample_fast
from hcviz.perception.tabletops import extract_tabletop_candidates
from hcviz_testkit.box_scenes import synthetic_sweep
from hcviz_testkit.comparisons import same_observations

INTR = CameraIntrinsics.xtion(320, 240)


@pytest.fixture(scope="module")
def sweep():
    return synthetic_sweep(intr=INTR, tilts_deg=(30.0, 0.0))


@pytest.mark.parametrize(
    "n, voxel, spread, offset", [(1, 0.03, 1.0, 0.0), (50, 0.5, 1.0, -3.0), (20_000, 0.05, 2.0, 7.5)]
)
def test_fast_voxel_grid_is_open3ds_bit_for_bit_on_random_clouds(n, voxel, spread, offset):
    rng = np.random.default_rng(n)
    pts = (rng.normal(size=(n, 3)) * spread + offset).astype(np.float32)
    ref = voxel_downsample(pts, voxel)
    fast = voxel_downsample_fast(pts, voxel)
    assert fast.dtype == ref.dtype and fast.shape == ref.shape
    assert np.array_equal(fast, ref)  # same centroids, same order


def test_fast_voxel_grid_is_open3ds_bit_for_bit_on_a_fused_sweep(sweep):
    raw = fuse_frames(sweep.frames, 1, 5.0)
    ref = voxel_downsample(raw, 0.03)
    assert len(ref) > 10_000
    assert np.array_equal(voxel_downsample_fast(raw, 0.03), ref)


def test_fast_voxel_grid_without_the_dense_grid_is_the_same(monkeypatch):
    import hcviz.perception.fusion as fusion

    pts = (np.random.default_rng(3).normal(size=(5000, 3)) * 4).astype(np.float32)
    monkeypatch.setattr(fusion, "DENSE_GRID_CELLS", 0)  # the np.unique branch
    assert np.array_equal(fusion.voxel_downsample_fast(pts, 0.1), voxel_downsample(pts, 0.1))


def test_empty_cloud_and_no_voxel():
    empty = np.zeros((0, 3), np.float32)
    assert voxel_downsample_fast(empty, 0.03).shape == (0, 3)
    pts = np.ones((4, 3), np.float32)
    assert np.array_equal(voxel_downsample_fast(pts, 0.0), voxel_downsample(pts, 0.0))


def test_tabletop_candidates_fast_equal_reference(sweep):
    params = PerceptionParams()
    ref, ref_cells = extract_tabletop_candidates(sweep, params, reference=True)
    fast, cells = extract_tabletop_candidates(sweep, params)
    assert len(ref) >= 3
    assert same_observations(fast, ref)
    assert np.array_equal(cells, ref_cells)


class BoxDetector:
    """A chair box in the middle of every image (the lifting and verification run on it)."""

    classes = ("chair", "person")

    def detect(self, rgb: np.ndarray, depth: np.ndarray | None = None) -> list[Detection]:
        h, w = rgb.shape[:2]
        return [Detection("chair", 0.9, (0.4 * w, 0.4 * h, 0.6 * w, 0.8 * h))]


def test_sweep_perception_fast_equals_reference(sweep):
    params = PerceptionParams()
    ref = SweepPerception(params, BoxDetector(), reference=True).process(sweep)
    fast = SweepPerception(params, BoxDetector()).process(sweep)
    assert any(o.kind == "chair" for o in ref.observations)
    assert same_observations(fast.observations, ref.observations)
    assert np.array_equal(fast.coverage_cells, ref.coverage_cells)
    assert fast.warnings == ref.warnings
    for k in ("tabletops", "detector", "lifting", "total"):
        assert fast.timings[k] >= 0.0


class FailingDetector:
    classes = ("chair", "person")

    def detect(self, rgb: np.ndarray, depth: np.ndarray | None = None) -> list[Detection]:
        raise RuntimeError("boom")


def test_a_detector_failing_in_its_thread_is_a_warning(sweep):
    res = SweepPerception(PerceptionParams(), FailingDetector()).process(sweep)
    assert any("detector failed (RuntimeError: boom)" in w for w in res.warnings)
    assert any(o.kind == "tabletop" for o in res.observations)


def test_fused_columns_are_the_fused_cloud(sweep):
    from hcviz.perception.fusion import fuse_frames_columns, voxel_downsample_columns

    raw = fuse_frames(sweep.frames, 2, 5.0)
    cols = fuse_frames_columns(sweep.frames, 2, 5.0)
    assert cols.shape == (3, len(raw)) and np.array_equal(cols, raw.T.astype(np.float64))
    assert np.array_equal(voxel_downsample_columns(cols, 0.03), voxel_downsample(raw, 0.03))


@pytest.mark.parametrize("n", [0, 1, 500, 50_000])
def test_fast_floor_cells_are_the_same_array(n):
    from hcviz.perception.fusion import observed_floor_cells, observed_floor_cells_fast

    rng = np.random.default_rng(n)
    pts = np.column_stack([rng.uniform(-30, 40, n), rng.uniform(-5, 60, n), rng.uniform(-0.1, 0.1, n)])
    ref, fast = observed_floor_cells(pts), observed_floor_cells_fast(pts)
    assert fast.dtype == ref.dtype == np.int32 and np.array_equal(fast, ref)
