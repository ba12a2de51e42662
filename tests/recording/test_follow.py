"""Following a recording that is still being written (hcviz.recording.follow): a real MCAP grows
on disk (its bytes copied a slice at a time by a writer thread, chunks cut in half on the way, or a
RecordingWriter writing sweeps whose marker and frames come out of order) and is read as it grows."""

from __future__ import annotations

import threading
from pathlib import Path

import numpy as np
import pytest

from hcviz.recording.follow import RecordingFollower, final_name, is_closed_mcap, is_growing_recording
from hcviz.recording.reader import RecordingReader
from hcviz.recording.writer import RecordingWriter
from hcviz_testkit.growing import GrowingCopy
from hcviz_testkit.recordings import (
    SyntheticSpec,
    dynamic_chain,
    static_chain,
    synthetic_images,
    write_synthetic_recording,
)

SPEC = SyntheticSpec(n_sweeps=4, frames_per_sweep=5, width=64, height=48)


@pytest.fixture(scope="module")
def finished(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("follow") / "synthetic.mcap"
    write_synthetic_recording(path, SPEC)
    return path


def _same_sweeps(a, b) -> None:
    assert (a.sweep_id, a.waypoint, a.start_ns, a.end_ns) == (b.sweep_id, b.waypoint, b.start_ns, b.end_ns)
    assert len(a.frames) == len(b.frames) > 0
    for fa, fb in zip(a.frames, b.frames):
        assert fa.stamp_ns == fb.stamp_ns
        assert np.array_equal(fa.color, fb.color)
        assert np.array_equal(fa.depth, fb.depth, equal_nan=True)
        assert np.allclose(fa.T_map_camera, fb.T_map_camera)


def test_a_growing_file_is_followed_to_the_end(finished: Path, tmp_path: Path) -> None:
    dst = tmp_path / "growing.mcap"
    writer = GrowingCopy(finished, dst, piece=3001, pause_s=0.004)  # slices cut chunks in half
    writer.start()
    follower = RecordingFollower(dst, writer_alive=writer.alive, poll_s=0.02)
    seen_while_writing = []
    got = []
    for info in follower.follow():
        seen_while_writing.append(writer.alive())
        got.append(follower.read_sweep(info.sweep_id))
    writer.join()
    assert follower.closed and follower.ended and follower.truncation is None
    assert follower.warnings == [] and follower.damage == []
    assert any(seen_while_writing), "the first sweeps were read while the file was still growing"
    ref = RecordingReader(finished)
    assert [i.sweep_id for i in follower.index] == [i.sweep_id for i in ref.sweep_index()]
    for a, b in zip(got, ref.sweeps()):
        _same_sweeps(a, b)
    assert is_closed_mcap(dst) and not is_growing_recording(dst)


def test_a_writer_that_stops_mid_file_leaves_every_complete_sweep(finished: Path, tmp_path: Path) -> None:
    full = RecordingReader(finished).sweep_index()
    dst = tmp_path / "cut.mcap"
    size = finished.stat().st_size
    writer = GrowingCopy(finished, dst, piece=5000, pause_s=0.002, stop_at=int(size * 0.6))
    writer.start()
    follower = RecordingFollower(dst, writer_alive=writer.alive, poll_s=0.02)
    ids = [i.sweep_id for i in follower.follow()]
    assert not follower.closed and follower.ended and "writer stopped" in (follower.truncation or "")
    assert is_growing_recording(dst) and not is_closed_mcap(dst)
    assert 0 < len(ids) < len(full) and ids == [i.sweep_id for i in full[: len(ids)]]
    # what the reader of a truncated file reads is what the follower gave
    cut = RecordingReader(dst)
    assert [i.sweep_id for i in cut.sweep_index()] == ids
    _same_sweeps(follower.read_sweep(ids[-1]), RecordingReader(finished).read_sweep(ids[-1]))


def _frame(w: RecordingWriter, t: int, s: int, i: int, rng: np.random.Generator) -> None:
    k = w_intrinsics()
    w.write_transforms(dynamic_chain(t, (1.0 + s, 0.5), 0.2 * s, np.deg2rad(-160 + 20 * i), -0.5))
    color, depth = synthetic_images(k.width, k.height, rng, phase=0.3 * i + s)
    w.write_frame(t, color, depth, k)


def w_intrinsics():
    from hcviz.geometry import CameraIntrinsics

    return CameraIntrinsics.xtion(64, 48)


def test_sweeps_whose_frames_come_late_or_never_are_set_aside(tmp_path: Path) -> None:
    """Sweep 1's marker comes before its last two frames (held, then complete); sweep 2's marker
    announces 17 frames of which 10 come (finished with a warning once the stream passed it); the
    five frames after the last marker have none when the file closes (dropped with a warning)."""
    path = tmp_path / "odd.mcap"
    rng = np.random.default_rng(0)
    dt, gap = 500_000_000, 60_000_000_000
    stamps = [[10**18 + s * gap + i * dt for i in range(17)] for s in range(4)]
    go = threading.Event()
    follower = RecordingFollower(path, poll_s=0.02)
    seen: list[tuple[int, int]] = []

    def follow() -> None:
        go.wait()
        for info in follower.follow():
            seen.append((info.sweep_id, len(follower.read_sweep(info.sweep_id).frames)))

    reader = threading.Thread(target=follow)
    reader.start()
    with RecordingWriter(path) as w:
        w.write_static_transforms(static_chain())
        for i in range(17):
            _frame(w, stamps[0][i], 0, i, rng)
        w.write_sweep_marker(0, "WayPoint1", stamps[0][0], stamps[0][-1], "medium")
        go.set()
        for i in range(15):
            _frame(w, stamps[1][i], 1, i, rng)
        w.write_sweep_marker(1, "WayPoint2", stamps[1][0], stamps[1][-1], "medium")
        for i in (15, 16):
            _frame(w, stamps[1][i], 1, i, rng)
        for i in range(10):
            _frame(w, stamps[2][i], 2, i, rng)
        w.write_sweep_marker(2, "WayPoint3", stamps[2][0], stamps[2][-1], "medium")
        for i in range(5):
            _frame(w, stamps[3][i], 3, i, rng)
    reader.join(timeout=60)
    assert not reader.is_alive()
    assert seen == [(0, 17), (1, 17), (2, 10)]
    assert follower.closed and follower.ended
    assert len(follower.warnings) == 2, follower.warnings
    assert "sweep 2: 10 of 17 frames arrived" in follower.warnings[0]
    assert "5 frames after the last sweep marker" in follower.warnings[1]


def test_a_recording_without_markers_is_split_at_time_gaps_as_the_reader_splits_it(tmp_path: Path) -> None:
    src = tmp_path / "nomarkers.mcap"
    write_synthetic_recording(src, SPEC, with_markers=False)
    dst = tmp_path / "growing.mcap"
    writer = GrowingCopy(src, dst, piece=4000, pause_s=0.002)
    writer.start()
    follower = RecordingFollower(dst, writer_alive=writer.alive, poll_s=0.02)
    got = [(i.sweep_id, i.start_ns, i.end_ns) for i in follower.follow()]
    assert got == [(i.sweep_id, i.start_ns, i.end_ns) for i in RecordingReader(src).sweep_index()]
    assert len(got) == SPEC.n_sweeps


def test_a_part_file_is_read_on_through_its_rename(finished: Path, tmp_path: Path) -> None:
    part = tmp_path / ".office.mcap.part"
    assert final_name(part) == tmp_path / "office.mcap" and final_name(tmp_path / "office.mcap") is None
    part.write_bytes(finished.read_bytes()[: finished.stat().st_size // 2])
    follower = RecordingFollower(part, poll_s=0.02)
    first = [i.sweep_id for i in follower.poll()]
    assert first and not follower.ended
    part.write_bytes(finished.read_bytes())  # the rest, then the rename the simulator does
    part.rename(tmp_path / "office.mcap")
    rest = []
    while not follower.ended:
        rest += [i.sweep_id for i in follower.poll()]
    assert first + rest == [i.sweep_id for i in RecordingReader(finished).sweep_index()]
    assert follower.current_path() == tmp_path / "office.mcap"
    _same_sweeps(follower.read_sweep(rest[-1]), RecordingReader(finished).read_sweep(rest[-1]))
