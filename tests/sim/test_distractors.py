"""The detector's training scenes: distractors, extra chair kinds, textures (issue 14)."""

from __future__ import annotations

import numpy as np
import pytest

from hcviz.geometry import CameraIntrinsics
from hcviz.sim.distractors import (
    FLOOR_DISTRACTORS,
    WALL_DISTRACTORS,
    camera_effects,
    distractor_meshes,
    retexture,
)
from hcviz.sim.dynamics import scene_at
from hcviz.sim.meshes import CHAIR_STYLES, TRAINING_CHAIR_STYLES, chair_mesh, chair_style, footprint
from hcviz.sim.render import OfficeRenderer
from hcviz.sim.worldfile import load_world


def test_distractors_are_unlabelled_clutter_of_every_kind_clear_of_tables() -> None:
    from shapely.geometry import Polygon

    kinds: set[str] = set()
    for seed in range(1000, 1004):
        world = load_world(f"random:{seed}")
        meshes = distractor_meshes(world, np.random.default_rng(seed))
        assert meshes and all(m.kind == "clutter" for m in meshes)
        kinds |= {m.meta["clutter"] for m in meshes}
        tables = [Polygon(t.polygon) for t in world.tables]
        for m in meshes:
            if m.meta["clutter"] in FLOOR_DISTRACTORS:
                foot = footprint(m)
                assert not any(foot.intersects(t) for t in tables), m.meta
    assert kinds >= set(WALL_DISTRACTORS) | {"bookshelf", "coat_rack"}


def test_recordings_never_get_training_variety() -> None:
    world = load_world("random:3")
    plain = OfficeRenderer(world, CameraIntrinsics.xtion(160, 120), seed=5)
    varied = OfficeRenderer(world, CameraIntrinsics.xtion(160, 120), seed=5, variety=True)
    n_plain = len(plain.labels)
    assert not any(oid.startswith("distractor") for _, oid in plain.labels.values())
    assert sum(oid.startswith("distractor") for _, oid in varied.labels.values()) > 0
    assert len(varied.labels) > n_plain
    styles = {chair_style(f"c{i}", 0).style for i in range(200)}
    assert styles == set(CHAIR_STYLES)
    styles_t = {chair_style(f"c{i}", 0, TRAINING_CHAIR_STYLES).style for i in range(200)}
    assert styles_t == set(TRAINING_CHAIR_STYLES)


def test_armchairs_and_stools_are_chair_sized() -> None:
    for style in ("armchair", "stool"):
        for i in range(20):
            st = chair_style(f"{style}{i}", i, (style,))
            m = chair_mesh("x", 0.0, 0.0, 0.3, st)
            top = float(m.vertices[:, 2].max())
            assert 0.4 <= top <= 1.2, (style, top)
            assert 0.05 < footprint(m).area < 1.0, style  # a stool seat is ~0.3 m across
            assert m.kind == "chair"


def test_retexture_changes_only_chosen_instances_and_keeps_their_silhouette() -> None:
    world = load_world("random:1001")
    r = OfficeRenderer(world, CameraIntrinsics.xtion(320, 240), seed=2, variety=True)
    r.set_state(scene_at(world, 1.7734e9, 1001))  # 2026-03-13, a working day
    wp = world.waypoints[0]
    from hcviz.geometry import pan_tilt_camera_pose

    res = r.render(pan_tilt_camera_pose(wp.x, wp.y, 1.6, 0.3, 0.2), rng=np.random.default_rng(0))
    rng = np.random.default_rng(4)
    out = retexture(res.color, res.instance, res.labels, rng, share=1.0)
    changed = np.any(out != res.color, axis=2)
    # every changed pixel belongs to a labelled instance; background (no hit) never changes
    assert not changed[res.instance < 0].any()
    assert changed.mean() > 0.2
    # share 0 changes nothing
    same = retexture(res.color, res.instance, res.labels, np.random.default_rng(4), share=0.0)
    assert np.array_equal(same, res.color)
    eff = camera_effects(res.color, np.random.default_rng(1))
    assert eff.shape == res.color.shape and eff.dtype == np.uint8


def test_training_data_versions() -> None:
    """Generator 4 (the shipped weights' data) stays as it was, without any of the widening;
    generator 5 adds it; each is deterministic; an unknown version is refused."""
    from hcviz.training.data import DATASET_VERSION, render_training_chunk

    assert DATASET_VERSION == 4  # `hcviz train-detector` reproduces the shipped weights' data
    v4, _ = render_training_chunk(1003, 0, 2, version=4)
    again, _ = render_training_chunk(1003, 0, 2, version=4)
    v5, _ = render_training_chunk(1003, 0, 2, version=5)
    assert np.array_equal(v4, again)
    assert v4.shape == v5.shape and not np.array_equal(v4, v5)
    with pytest.raises(ValueError, match="training data version"):
        render_training_chunk(1003, 0, 1, version=3)
