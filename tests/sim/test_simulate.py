"""simulate(): a tiny replica recording that reads back, with poses matching the truth."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from hcviz.geometry import make_pose, rot_z
from hcviz.recording.reader import RecordingReader
from hcviz.sim.patrol import PAN_TILT_PATTERNS
from hcviz.sim.simulate import RobotModel, simulate
from hcviz.sim.truth import read_truth

W, H = 160, 120


@pytest.fixture(scope="module")
def tiny(tmp_path_factory) -> tuple[Path, dict]:
    out = tmp_path_factory.mktemp("sim") / "tiny.mcap"
    summary = simulate(
        "replica",
        1,
        out,
        seed=4,
        pattern="medium",
        width=W,
        height=H,
        max_sweeps=2,
        workers=2,
        progress=False,
    )
    return out, summary


def _angle(Ra: np.ndarray, Rb: np.ndarray) -> float:
    c = (np.trace(Ra.T @ Rb) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def test_recording_reads_back_with_truth_poses(tiny) -> None:
    out, summary = tiny
    assert summary["sweeps"] == 2 and summary["frames"] == 2 * 17
    assert summary["bytes"] == out.stat().st_size > 0
    truth = read_truth(out.with_suffix(".truth.json"))
    reader = RecordingReader(out)
    assert reader.read_map() is not None
    sweeps = list(reader.sweeps())
    assert [s.sweep_id for s in sweeps] == [0, 1]
    robot = RobotModel()
    for sw, ts in zip(sweeps, truth["sweeps"]):
        assert sw.waypoint == ts["waypoint"] and len(sw.frames) == 17 and not sw.warnings
        x, y, yaw = ts["robot_true_pose"]
        T_map_base = make_pose(rot_z(yaw), [x, y, 0.0])
        dists, angles = [], []
        for fr, (pan, tilt) in zip(sw.frames, PAN_TILT_PATTERNS["medium"]):
            assert fr.color.shape == (H, W, 3) and fr.depth.shape == (H, W)
            true_cam = T_map_base @ robot.T_base_camera(pan, tilt)
            dists.append(np.linalg.norm(fr.T_map_camera[:3, 3] - true_cam[:3, 3]))
            angles.append(_angle(fr.T_map_camera[:3, :3], true_cam[:3, :3]))
            assert abs(fr.T_map_camera[2, 3] - 1.65) < 0.1  # camera height ~1.7 m at tilt -30
        # published (AMCL-like) pose: off by a few cm and under a degree or so, never exact
        assert 0.005 < max(dists) < 0.12
        assert 0.3 < np.mean(angles) < 1.5
        frame = sw.frames[0]
        assert np.isfinite(frame.depth).mean() > 0.5
        assert frame.color.std() > 5
    vis = truth["visibility"]["0"]
    assert set(vis) >= {"chairs", "people", "tables", "chairs_occluded"}
    assert vis["tables"] and all(v > 0 for v in vis["tables"].values())
    assert all(0.0 <= f <= 1.0 for f in vis["chairs_occluded"].values())


def test_same_seed_same_bytes_any_workers(tiny, tmp_path) -> None:
    out, _ = tiny
    again = tmp_path / out.name  # the metadata record names the file: same name, another folder
    simulate(
        "replica",
        1,
        again,
        seed=4,
        pattern="medium",
        width=W,
        height=H,
        max_sweeps=2,
        workers=1,
        progress=False,
    )
    assert again.read_bytes() == out.read_bytes()
    from mcap.reader import make_reader

    with open(out, "rb") as fh:
        record = next(m for m in make_reader(fh).iter_metadata() if m.name == "rosbag2")
    assert (
        f'  - "{out.name}"' in record.metadata["serialized_metadata"]
    )  # the final name, not the temp file's
    ta = json.loads(out.with_suffix(".truth.json").read_text())
    tb = json.loads(again.with_suffix(".truth.json").read_text())
    ta.pop("recording")
    tb.pop("recording")
    assert ta == tb
    other = tmp_path / "other.mcap"
    simulate(
        "replica",
        1,
        other,
        seed=5,
        pattern="medium",
        width=W,
        height=H,
        max_sweeps=1,
        workers=1,
        progress=False,
    )
    tc = read_truth(other.with_suffix(".truth.json"))
    assert tc["sweeps"][0]["robot_true_pose"] != ta["sweeps"][0]["robot_true_pose"]
    a = next(RecordingReader(out).sweeps()).frames[0].color
    c = next(RecordingReader(other).sweeps()).frames[0].color
    assert not np.array_equal(a, c)


def test_bad_input(tmp_path) -> None:
    with pytest.raises(ValueError, match="too small"):
        simulate("replica", 1, tmp_path / "x.mcap", width=8, height=6, progress=False)
    with pytest.raises(ValueError, match="pattern"):
        simulate("replica", 1, tmp_path / "x.mcap", pattern="spiral", progress=False)
    with pytest.raises(ValueError, match="no sweep"):
        simulate("replica", 0, tmp_path / "x.mcap", progress=False)
    assert not (tmp_path / "x.mcap").exists()
