"""Issue 26's faster simulator gives the same pixels as the code before it (same seed, same truth,
same pixels): the frozen baseline renderer against today's, and whole recordings byte for byte."""

from __future__ import annotations

import resource
import sys

import numpy as np
import pytest

from hcviz.geometry import CameraIntrinsics
from hcviz.sim.dynamics import scene_at
from hcviz.sim.patrol import patrol_schedule
from hcviz.sim.render import OfficeRenderer
from hcviz.sim.render_baseline import BaselineRenderer
from hcviz.sim.simulate import RobotModel, keep_freed_memory, planar_pose, robot_poses, simulate
from hcviz.sim.worldfile import load_world

FIELDS = ("color", "depth", "instance", "true_depth")


def _same_bytes(a: np.ndarray, b: np.ndarray) -> bool:
    return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()


@pytest.mark.parametrize(("width", "height"), [(160, 120), (161, 121), (640, 480)])
def test_fast_renderer_same_pixels_as_baseline(width: int, height: int) -> None:
    """Replica frames of a complete sweep (every 9th pose; 640×480: 3 poses), with and without
    noise: colour, depth (NaN bits included), instances and the ideal depth are byte-identical."""
    world = load_world("replica")
    sweep = patrol_schedule(world, 1, 0, pattern="complete")[1]
    intr = CameraIntrinsics.xtion(width, height)
    old, new = BaselineRenderer(world, intr, seed=2), OfficeRenderer(world, intr, seed=2)
    st = scene_at(world, sweep.start_t, 2)
    old.set_state(st)
    new.set_state(st)
    robot = RobotModel()
    true, _, _ = robot_poses(robot, 2, sweep.sweep_id, sweep.waypoint.x, sweep.waypoint.y, 0)
    frames = sweep.frames[::9] if width < 640 else sweep.frames[::20]
    for i, (pan, tilt) in enumerate(frames):
        T = planar_pose(*true) @ robot.T_base_camera(pan, tilt)
        for noise in (True, False):
            a = old.render(T, rng=np.random.default_rng([7, i]), noise=noise)
            b = new.render(T, rng=np.random.default_rng([7, i]), noise=noise)
            for f in FIELDS:
                assert _same_bytes(getattr(a, f), getattr(b, f)), (width, height, i, noise, f)
    assert np.isfinite(a.depth).mean() > 0.3 and a.color.std() > 5  # a real image, not a blank one


def test_simulate_same_bytes_as_baseline(tmp_path) -> None:
    """simulate() of today's path and of the baseline (baseline=True) write the same recording and
    truth, byte for byte (the same file name, two folders)."""
    runs = {}
    for name, baseline in (("old", True), ("new", False)):
        out = tmp_path / name / "rec.mcap"
        summary = simulate(
            "replica",
            1,
            out,
            seed=3,
            pattern="medium",
            width=96,
            height=72,
            max_sweeps=2,
            workers=1,
            progress=False,
            baseline=baseline,
        )
        assert summary["cpu_s"]["render"] > 0
        runs[name] = out
    assert runs["old"].read_bytes() == runs["new"].read_bytes()
    truth = [p.with_suffix(".truth.json").read_bytes() for p in runs.values()]
    assert truth[0] == truth[1]


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's mallopt")
def test_keep_freed_memory_stops_page_faults() -> None:
    """After keep_freed_memory(), frame-sized arrays freed and allocated again (several sizes at
    once, as a frame's do) reuse their pages: with glibc's defaults this loop takes ~60,000 minor
    page faults (a fresh mmap for most blocks), here a few hundred."""
    assert keep_freed_memory()

    def frame_like() -> None:
        a = np.ones(1 << 19)  # 4 MB
        c = np.ones(1 << 18)  # 2 MB
        del a
        np.ones(3 << 18).sum()  # 6 MB
        del c

    frame_like()  # the heap grows once
    before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    for _ in range(40):
        frame_like()
    faults = resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before
    assert faults < 40 * 100, faults
