"""Recording layer: write-then-read round trips, an independent reader (rosbags), bad input."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from mcap.reader import make_reader

from hcviz.errors import RecordingError
from hcviz.geometry import CameraIntrinsics
from hcviz.recording import images, msgdefs
from hcviz.recording.reader import RecordingReader, RecordingTopics
from hcviz.recording.types import CAMERA_OPTICAL_FRAME, StampedTransform
from hcviz.recording.writer import (
    CAMERA_INFO_TOPIC,
    COLOR_TOPIC,
    DEPTH_TOPIC,
    RecordingWriter,
    camera_info_msg,
    header_msg,
)
from hcviz_testkit.recordings import SyntheticSpec, synthetic_images, write_synthetic_recording

SPEC = SyntheticSpec(n_sweeps=3, frames_per_sweep=3, width=64, height=48)


@pytest.fixture(scope="module")
def default_rec(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, object]:
    path = tmp_path_factory.mktemp("rec") / "rec.mcap"
    truth = write_synthetic_recording(path, SPEC)
    return path, truth


def _check_against_truth(
    sweeps, truth, *, color_exact: bool = False, depth_tol: float = 0.0005 + 1e-6
) -> None:
    assert sweeps
    for sw in sweeps:
        info = truth.sweeps[sw.sweep_id]
        assert (sw.waypoint, sw.start_ns, sw.end_ns, sw.pattern) == (
            info.waypoint,
            info.start_ns,
            info.end_ns,
            info.pattern,
        )
        assert sw.warnings == []
        assert [f.stamp_ns for f in sw.frames] == truth.stamps[sw.sweep_id]
        for i, f in enumerate(sw.frames):
            c0, d0, p0 = (
                truth.colors[sw.sweep_id][i],
                truth.depths[sw.sweep_id][i],
                truth.poses[sw.sweep_id][i],
            )
            assert f.index == i and f.camera_frame == CAMERA_OPTICAL_FRAME
            assert f.color.shape == c0.shape and f.color.dtype == np.uint8
            err = np.abs(f.color.astype(np.int16) - c0.astype(np.int16))
            if color_exact:
                assert err.max() == 0
            else:
                assert err.mean() < 8.0
                psnr = 10 * np.log10(255.0**2 / np.mean(err.astype(np.float64) ** 2))
                assert psnr > 25.0
            assert f.depth.dtype == np.float32 and f.depth.shape == d0.shape
            np.testing.assert_array_equal(np.isnan(f.depth), np.isnan(d0))
            ok = ~np.isnan(d0)
            assert np.abs(f.depth[ok] - d0[ok]).max() <= depth_tol
            assert f.intrinsics == truth.intrinsics
            np.testing.assert_allclose(f.T_map_camera, p0, atol=1e-9)


def test_round_trip_jpeg_png(default_rec) -> None:
    path, truth = default_rec
    r = RecordingReader(path)
    assert r.has_index
    assert r.sweep_index() == truth.sweeps
    sweeps = list(r.sweeps())
    assert [s.sweep_id for s in sweeps] == [0, 1, 2]
    _check_against_truth(sweeps, truth)


def test_read_sweep_random_access_and_subset(default_rec) -> None:
    path, truth = default_rec
    r = RecordingReader(path)
    _check_against_truth([r.read_sweep(1)], truth)
    got = list(r.sweeps({2, 0}))
    assert [s.sweep_id for s in got] == [0, 2]
    _check_against_truth(got, truth)
    with pytest.raises(RecordingError, match="no sweep 7"):
        r.read_sweep(7)


def test_read_map(default_rec) -> None:
    path, truth = default_rec
    occ = RecordingReader(path).read_map()
    assert occ is not None
    np.testing.assert_array_equal(occ.data, truth.occupancy.data)
    assert occ.origin_xy == truth.occupancy.origin_xy
    assert occ.resolution == pytest.approx(truth.occupancy.resolution)


@pytest.mark.parametrize(
    ("color_encoding", "depth_encoding", "depth_tol"),
    [
        ("raw", "raw16", 0.0005 + 1e-6),
        ("raw", "raw32", 0.0),
        ("jpeg", "raw32", 0.0),
        ("raw", "png", 0.0005 + 1e-6),
    ],
)
def test_raw_variants(tmp_path: Path, color_encoding: str, depth_encoding: str, depth_tol: float) -> None:
    path = tmp_path / "raw.mcap"
    spec = SyntheticSpec(n_sweeps=2, frames_per_sweep=2, width=40, height=30)
    truth = write_synthetic_recording(
        path, spec, color_encoding=color_encoding, depth_encoding=depth_encoding
    )
    r = RecordingReader(path)
    want_color = "/head_xtion/rgb/image_color" + ("/compressed" if color_encoding == "jpeg" else "")
    assert want_color in r.topics
    _check_against_truth(list(r.sweeps()), truth, color_exact=color_encoding == "raw", depth_tol=depth_tol)


def _write_one_frame_file(
    path: Path,
    color_msg: dict,
    depth_msg: dict,
    k: CameraIntrinsics,
    stamp: int,
    *,
    with_tf: bool = True,
    with_info: bool = True,
) -> None:
    """A one-sweep recording whose colour/depth Image messages are given verbatim."""
    with RecordingWriter(path) as w:
        if with_tf:
            w.write_static_transforms([StampedTransform("map", CAMERA_OPTICAL_FRAME, np.eye(4), stamp)])
        w.write_message(COLOR_TOPIC, msgdefs.IMAGE, color_msg, stamp)
        w.write_message(DEPTH_TOPIC, msgdefs.IMAGE, depth_msg, stamp)
        if with_info:
            w.write_message(
                CAMERA_INFO_TOPIC, msgdefs.CAMERA_INFO, camera_info_msg(stamp, CAMERA_OPTICAL_FRAME, k), stamp
            )
        w.write_sweep_marker(0, "WayPoint1", stamp, stamp, "custom")


def _image_msg(stamp: int, enc: str, arr: np.ndarray, big_endian: bool = False) -> dict:
    h, w = arr.shape[:2]
    data = arr.astype(arr.dtype.newbyteorder(">" if big_endian else "<")).tobytes()
    return {
        "header": header_msg(stamp, CAMERA_OPTICAL_FRAME),
        "height": h,
        "width": w,
        "encoding": enc,
        "is_bigendian": int(big_endian),
        "step": len(data) // h,
        "data": data,
    }


def test_bgr8_and_big_endian_16uc1(tmp_path: Path) -> None:
    rng = np.random.default_rng(3)
    color, depth = synthetic_images(32, 24, rng)
    k = CameraIntrinsics.xtion(32, 24)
    mm = np.where(np.isnan(depth), 0, np.rint(depth * 1000)).astype(np.uint16)
    path = tmp_path / "bgr.mcap"
    stamp = 1_700_000_000_000_000_000
    _write_one_frame_file(
        path,
        _image_msg(stamp, "bgr8", color[:, :, ::-1].copy()),
        _image_msg(stamp, "16UC1", mm, big_endian=True),
        k,
        stamp,
    )
    (sw,) = list(RecordingReader(path).sweeps())
    (f,) = sw.frames
    np.testing.assert_array_equal(f.color, color)
    np.testing.assert_array_equal(np.isnan(f.depth), mm == 0)
    np.testing.assert_allclose(f.depth[mm > 0], mm[mm > 0] / 1000.0, atol=1e-6)
    np.testing.assert_allclose(f.T_map_camera, np.eye(4))


def test_unknown_encoding_is_named(tmp_path: Path) -> None:
    k = CameraIntrinsics.xtion(16, 12)
    stamp = 1_700_000_000_000_000_000
    yuv = np.zeros((12, 32), np.uint8)
    path = tmp_path / "yuv.mcap"
    _write_one_frame_file(
        path,
        _image_msg(stamp, "yuv422", yuv),
        _image_msg(stamp, "32FC1", np.ones((12, 16), np.float32)),
        k,
        stamp,
    )
    with pytest.raises(RecordingError, match=r"yuv422.*image_color") as ei:
        list(RecordingReader(path).sweeps())
    assert str(path) in str(ei.value)


def test_missing_topics_listed(tmp_path: Path) -> None:
    k = CameraIntrinsics.xtion(16, 12)
    stamp = 1_700_000_000_000_000_000
    path = tmp_path / "missing.mcap"
    with RecordingWriter(path) as w:
        w.write_message(
            COLOR_TOPIC, msgdefs.IMAGE, _image_msg(stamp, "rgb8", np.zeros((12, 16, 3), np.uint8)), stamp
        )
        w.write_message("/other", msgdefs.CAMERA_INFO, camera_info_msg(stamp, "x", k), stamp)
    with pytest.raises(RecordingError) as ei:
        RecordingReader(path)
    msg = str(ei.value)
    assert str(path) in msg and "missing topics" in msg
    assert "depth" in msg and "camera_info" in msg and "/tf" in msg
    assert "colour" not in msg.split("topics found")[0]
    assert "topics found: " in msg and "/other" in msg and COLOR_TOPIC in msg.split("topics found")[1]


def test_configurable_topic_names(tmp_path: Path) -> None:
    rng = np.random.default_rng(1)
    color, depth = synthetic_images(16, 12, rng)
    k = CameraIntrinsics.xtion(16, 12)
    stamp = 1_700_000_000_000_000_000
    path = tmp_path / "names.mcap"
    with RecordingWriter(path) as w:
        w.write_static_transforms([StampedTransform("map", "cam", np.eye(4), stamp)])
        c = _image_msg(stamp, "rgb8", color)
        c["header"]["frame_id"] = "cam"
        d = _image_msg(stamp, "32FC1", np.nan_to_num(depth, nan=0.0))
        d["header"]["frame_id"] = "cam"
        w.write_message("/camera/color/image_raw", msgdefs.IMAGE, c, stamp)
        w.write_message("/camera/depth/image_rect_raw", msgdefs.IMAGE, d, stamp)
        w.write_message(
            "/camera/color/camera_info", msgdefs.CAMERA_INFO, camera_info_msg(stamp, "cam", k), stamp
        )
    with pytest.raises(RecordingError, match="missing topics"):
        RecordingReader(path)
    topics = RecordingTopics(
        color="/camera/color/image_raw",
        depth="/camera/depth/image_rect_raw",
        camera_info="/camera/color/camera_info",
    )
    r = RecordingReader(path, topics=topics)
    # no marker topic: sweeps are grouped by time gaps
    (info,) = r.sweep_index()
    assert (info.start_ns, info.end_ns, info.waypoint) == (stamp, stamp, "")
    (sw,) = list(r.sweeps())
    assert sw.frames[0].camera_frame == "cam"
    np.testing.assert_array_equal(sw.frames[0].color, color)


def test_missing_transform_skips_frame(tmp_path: Path) -> None:
    path = tmp_path / "notf.mcap"
    truth = write_synthetic_recording(
        path, SyntheticSpec(n_sweeps=2, frames_per_sweep=3, width=32, height=24), drop_tf_for={(1, 1)}
    )
    r = RecordingReader(path, tf_tolerance_s=0.1, tf_max_interp_gap_s=0.4)
    sweeps = list(r.sweeps())
    assert [len(s.frames) for s in sweeps] == [3, 2]
    assert sweeps[0].warnings == []
    (warning,) = sweeps[1].warnings
    assert "frame 1" in warning and "no transform" in warning and "skipped" in warning
    assert [f.stamp_ns for f in sweeps[1].frames] == [truth.stamps[1][0], truth.stamps[1][2]]
    np.testing.assert_allclose(sweeps[1].frames[1].T_map_camera, truth.poses[1][2], atol=1e-9)
    # with the default tolerances the gap is bridged by interpolating between the neighbours
    sweeps = list(RecordingReader(path).sweeps())
    assert [len(s.frames) for s in sweeps] == [3, 3]


def _cut_in_sweep(path: Path, sweep: int, truth) -> bytes:
    """Bytes of ``path`` cut in the middle of the chunk holding sweep ``sweep``'s frames."""
    data = path.read_bytes()
    with open(path, "rb") as fh:
        summary = make_reader(fh).get_summary()
    info = truth.sweeps[sweep]
    chunks = [
        c
        for c in summary.chunk_indexes
        if c.message_start_time <= info.end_ns
        and c.message_end_time >= info.start_ns
        and c.compressed_size > 1000
    ]
    c = chunks[len(chunks) // 2]
    return data[: c.chunk_start_offset + c.chunk_length // 2]


def test_truncated_file_yields_complete_sweeps_then_error(tmp_path: Path, default_rec) -> None:
    src, truth = default_rec
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(_cut_in_sweep(src, 2, truth))
    r = RecordingReader(cut)
    assert not r.has_index
    got = []
    with pytest.raises(RecordingError, match=r"truncated at byte \d+ after 2 complete sweeps") as ei:
        for sw in r.sweeps():
            got.append(sw)
    assert str(cut) in str(ei.value)
    assert [s.sweep_id for s in got] == [0, 1]
    _check_against_truth(got, truth)
    # the sweep index and random access still work up to the break
    r2 = RecordingReader(cut)
    assert r2.sweep_index() == truth.sweeps[:2]
    assert r2.truncation is not None
    _check_against_truth([r2.read_sweep(1)], truth)
    with pytest.raises(RecordingError, match="truncated"):
        r2.read_sweep(2)


def test_truncated_in_first_sweep(tmp_path: Path, default_rec) -> None:
    src, truth = default_rec
    cut = tmp_path / "cut0.mcap"
    cut.write_bytes(_cut_in_sweep(src, 0, truth))
    # the cut falls before the first image: the reader says what is missing and why
    with pytest.raises(
        RecordingError,
        match=r"truncated before the first complete sweep \(the file ends at byte \d+.*missing topics: colour",
    ):
        RecordingReader(cut)


def test_skipped_sweeps_are_not_decoded(tmp_path: Path, default_rec, monkeypatch: pytest.MonkeyPatch) -> None:
    src, truth = default_rec
    calls = {"color": 0, "depth": 0}
    orig_c, orig_d = images.color_from_compressed, images.depth_from_compressed

    def count_c(*a):
        calls["color"] += 1
        return orig_c(*a)

    def count_d(*a):
        calls["depth"] += 1
        return orig_d(*a)

    monkeypatch.setattr(images, "color_from_compressed", count_c)
    monkeypatch.setattr(images, "depth_from_compressed", count_d)
    (sw,) = list(RecordingReader(src).sweeps({1}))  # indexed path
    assert sw.sweep_id == 1 and calls == {"color": 3, "depth": 3}
    # streaming path (no summary): a copy without its summary section
    cut = tmp_path / "nosummary.mcap"
    cut.write_bytes(_cut_in_sweep(src, 2, truth))
    calls.update(color=0, depth=0)
    got = []
    with pytest.raises(RecordingError, match="truncated"):
        for s in RecordingReader(cut).sweeps({1}):
            got.append(s.sweep_id)
    assert got == [1] and calls == {"color": 3, "depth": 3}


def test_not_an_mcap(tmp_path: Path) -> None:
    bad = tmp_path / "notes.mcap"
    bad.write_text("hello, this is not a recording\n")
    with pytest.raises(RecordingError, match="not an MCAP file") as ei:
        RecordingReader(bad)
    assert str(bad) in str(ei.value)
    with pytest.raises(RecordingError, match="no such recording"):
        RecordingReader(tmp_path / "absent.mcap")
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    with pytest.raises(RecordingError, match="not an MCAP file"):
        RecordingReader(empty)


def test_writer_validates_input(tmp_path: Path) -> None:
    k = CameraIntrinsics.xtion(16, 12)
    with RecordingWriter(tmp_path / "v.mcap") as w:
        with pytest.raises(ValueError, match="uint8"):
            w.write_frame(0, np.zeros((12, 16, 3), np.float32), np.zeros((12, 16), np.float32), k)
        with pytest.raises(ValueError, match="intrinsics"):
            w.write_frame(
                0,
                np.zeros((12, 16, 3), np.uint8),
                np.zeros((12, 16), np.float32),
                CameraIntrinsics.xtion(32, 24),
            )
        with pytest.raises(ValueError, match="end_ns"):
            w.write_sweep_marker(0, "w", 10, 5, "complete")
    with pytest.raises(ValueError, match="depth_encoding"):
        RecordingWriter(tmp_path / "x.mcap", depth_encoding="jpeg")


def test_compressed_depth_transport_formats() -> None:
    mm = np.array([[0, 1000, 2500], [65535, 10, 0]], np.uint16)
    ok, png = cv2.imencode(".png", mm)
    assert ok
    header = np.array([0], "<i4").tobytes() + np.array([0.0, 0.0], "<f4").tobytes()
    for fmt, payload in (
        ("16UC1; png compressed", png.tobytes()),
        ("16UC1; compressedDepth png", header + png.tobytes()),
    ):
        d = images.depth_from_compressed(fmt, payload)
        np.testing.assert_array_equal(np.isnan(d), mm == 0)
        np.testing.assert_allclose(d[mm > 0], mm[mm > 0] / 1000.0, rtol=1e-6)
    # 32FC1 compressedDepth: inverse depth quantisation d = A / (v - B)
    qa, qb = 100.0, 10.0
    v = np.array([[0, 110, 210]], np.uint16)
    ok, png = cv2.imencode(".png", v)
    hdr = np.array([0], "<i4").tobytes() + np.array([qa, qb], "<f4").tobytes()
    d = images.depth_from_compressed("32FC1; compressedDepth png", hdr + png.tobytes())
    assert np.isnan(d[0, 0])
    np.testing.assert_allclose(d[0, 1:], [1.0, 0.5], rtol=1e-6)
    with pytest.raises(images.UnknownEncodingError, match="rvl"):
        images.depth_from_compressed("16UC1; compressedDepth rvl", b"123456789012345")


def test_without_markers_sweeps_come_from_time_gaps(tmp_path: Path) -> None:
    path = tmp_path / "nomarker.mcap"
    truth = write_synthetic_recording(
        path, SyntheticSpec(n_sweeps=3, frames_per_sweep=2, width=32, height=24), with_markers=False
    )
    r = RecordingReader(path)
    assert "/hcviz/sweep" not in r.topics
    index = r.sweep_index()
    assert [(i.sweep_id, i.start_ns, i.end_ns) for i in index] == [
        (s.sweep_id, s.start_ns, s.end_ns) for s in truth.sweeps
    ]
    assert {i.waypoint for i in index} == {""}
    sweeps = list(r.sweeps())
    assert [len(s.frames) for s in sweeps] == [2, 2, 2]
    np.testing.assert_allclose(sweeps[2].frames[1].T_map_camera, truth.poses[2][1], atol=1e-9)
    assert [len(s.frames) for s in r.sweeps({1})] == [2]
    assert [f.stamp_ns for f in r.read_sweep(2).frames] == truth.stamps[2]


def test_empty_sweep_has_a_warning(tmp_path: Path) -> None:
    path = tmp_path / "empty_sweep.mcap"
    with RecordingWriter(path) as w:
        k = CameraIntrinsics.xtion(16, 12)
        w.write_static_transforms([StampedTransform("map", CAMERA_OPTICAL_FRAME, np.eye(4), 5)])
        w.write_frame(10, np.zeros((12, 16, 3), np.uint8), np.ones((12, 16), np.float32), k)
        w.write_sweep_marker(0, "WayPoint1", 10, 10, "custom")
        w.write_sweep_marker(1, "WayPoint2", 20, 30, "custom")
    sweeps = list(RecordingReader(path).sweeps())
    assert [len(s.frames) for s in sweeps] == [1, 0]
    assert "no colour frames" in sweeps[1].warnings[0]


def test_package_exports() -> None:
    import hcviz.recording as rec

    assert rec.RecordingReader is RecordingReader and rec.RecordingWriter is RecordingWriter
    with pytest.raises(AttributeError):
        rec.Nope  # noqa: B018


def test_corrupt_chunk(tmp_path: Path, default_rec) -> None:
    src, truth = default_rec
    data = bytearray(src.read_bytes())
    with open(src, "rb") as fh:
        summary = make_reader(fh).get_summary()
    info = truth.sweeps[1]
    (c,) = [
        c
        for c in summary.chunk_indexes
        if c.message_start_time >= info.start_ns
        and c.message_end_time <= info.end_ns
        and c.compressed_size > 1000
    ]
    mid = c.chunk_start_offset + c.chunk_length // 2
    data[mid : mid + 64] = bytes(64)
    bad = tmp_path / "corrupt.mcap"
    bad.write_bytes(bytes(data))
    r = RecordingReader(bad)
    assert r.has_index  # the summary is intact
    got = list(r.sweeps())  # the damage costs only the sweep in it (more in test_recording_damage.py)
    assert [sw.sweep_id for sw in got] == [0, 2] and list(r.unreadable) == [1]
    _check_against_truth(got, truth)
    _check_against_truth([r.read_sweep(2)], truth)  # seeks past the damage
    with pytest.raises(RecordingError, match=r"corrupt chunk at byte \d+"):
        r.read_sweep(1)


def test_truncated_file_index_is_recovered_for_random_access(
    tmp_path: Path, default_rec, monkeypatch: pytest.MonkeyPatch
) -> None:
    src, truth = default_rec
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(_cut_in_sweep(src, 2, truth))
    r = RecordingReader(cut)
    assert r.sweep_index() == truth.sweeps[:2]  # one scan, which also rebuilds a chunk index

    def no_stream(*a, **k):
        raise AssertionError("should seek, not stream")

    monkeypatch.setattr(r._chunks, "stream_messages", no_stream)
    _check_against_truth([r.read_sweep(0)], truth)
    got = []
    with pytest.raises(RecordingError, match="after 2 complete sweeps"):
        for sw in r.sweeps({1, 2}):
            got.append(sw)
    assert [s.sweep_id for s in got] == [1]
    _check_against_truth(got, truth)
    with pytest.raises(RecordingError, match="no sweep 2.*truncated"):
        r.read_sweep(2)
    occ = r.read_map()
    assert occ is not None and occ.data.shape == truth.occupancy.data.shape
