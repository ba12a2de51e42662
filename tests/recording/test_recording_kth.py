"""KTH/STRANDS metric rooms: simulated sweeps written as room.xml + PCD folders read back as the
same frames, give the same regions through the real pipeline, and bad rooms cost only themselves."""

from __future__ import annotations

import inspect
import shutil
from pathlib import Path

import numpy as np
import pytest

from hcviz.errors import RecordingError
from hcviz.geometry import CameraIntrinsics
from hcviz.recording.kth import (
    KTHRoomsReader,
    fit_intrinsics,
    format_boost_time,
    lzf_decompress,
    parse_boost_time,
    read_pcd,
)
from hcviz.recording.reader import RecordingReader
from hcviz.recording.types import Sweep
from hcviz_testkit.kth_fixture import cloud_from_frame, write_kth_rooms, write_pcd


@pytest.fixture(scope="module")
def sim(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[Sweep]]:
    from hcviz.sim.simulate import simulate

    out = tmp_path_factory.mktemp("kth_sim") / "rec.mcap"
    simulate("replica", 1, out, pattern="medium", width=320, height=240, max_sweeps=3, progress=False)
    return out, list(RecordingReader(out).sweeps())


def _rooms(tmp_path: Path, sweeps: list[Sweep], name: str = "rooms", **kw: object) -> Path:
    root = tmp_path / name
    write_kth_rooms(sweeps, root, **kw)
    return root


def _assert_same_frames(orig: list[Sweep], got: list[Sweep], pose_atol: float) -> None:
    assert [s.waypoint for s in got] == [s.waypoint for s in orig]
    for a, b in zip(orig, got, strict=True):
        assert abs(a.start_ns - b.start_ns) < 1000 and abs(a.end_ns - b.end_ns) < 1000  # µs in room.xml
        assert a.pattern == b.pattern == "medium"
        assert len(a.frames) == len(b.frames)
        for fa, fb in zip(a.frames, b.frames, strict=True):
            assert fb.stamp_ns == fa.stamp_ns and fb.index == fa.index
            np.testing.assert_array_equal(fb.color, fa.color)
            assert fb.color.dtype == np.uint8 and fb.depth.dtype == np.float32
            np.testing.assert_array_equal(np.isnan(fb.depth), np.isnan(fa.depth))
            np.testing.assert_allclose(fb.depth, fa.depth, rtol=1e-6, equal_nan=True)
            np.testing.assert_allclose(fb.T_map_camera, fa.T_map_camera, atol=pose_atol)
            ia, ib = fa.intrinsics, fb.intrinsics
            assert (ib.width, ib.height) == (ia.width, ia.height)
            np.testing.assert_allclose([ib.fx, ib.fy, ib.cx, ib.cy], [ia.fx, ia.fy, ia.cx, ia.cy], rtol=1e-6)
            assert fb.camera_frame == fa.camera_frame


# -- round trip ------------------------------------------------------------------------------


def test_round_trip_exact_numbers(sim, tmp_path: Path) -> None:
    _rec, orig = sim
    root = _rooms(tmp_path, orig, digits=17)
    assert sorted(p.relative_to(root).as_posix() for p in root.rglob("room.xml")) == [
        f"20260302/patrol_run_1/room_{m}/room.xml" for m in range(3)
    ]
    reader = KTHRoomsReader(root)
    index = reader.sweep_index()
    assert [i.sweep_id for i in index] == [0, 1, 2]
    assert [i.start_ns for i in index] == sorted(i.start_ns for i in index)
    got = list(reader.sweeps())
    _assert_same_frames(orig, got, pose_atol=1e-9)
    assert all(not s.warnings for s in got)
    assert reader.unreadable == {} and reader.unaccounted_damage() == []
    assert reader.read_map() is None and reader.static_transforms() == []
    one = reader.read_sweep(1)
    assert one.sweep_id == 1 and one.waypoint == orig[1].waypoint


def test_round_trip_as_qt_writes_numbers(sim, tmp_path: Path) -> None:
    """QString::number's 6 significant digits: poses within a few 1e-5 (quaternion renormalised)."""
    _rec, orig = sim
    got = list(KTHRoomsReader(_rooms(tmp_path, orig[:1])).sweeps())
    _assert_same_frames(orig[:1], got, pose_atol=1e-4)
    for f in got[0].frames:
        r = f.T_map_camera[:3, :3]
        np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-9)


@pytest.mark.parametrize(
    "variant", [{"pcd_mode": "ascii"}, {"pcd_mode": "binary_compressed"}, {"padded": True}]
)
def test_pcd_variants(sim, tmp_path: Path, variant: dict) -> None:
    _rec, orig = sim
    one = [
        Sweep(
            orig[0].sweep_id, orig[0].waypoint, orig[0].start_ns, orig[0].end_ns, orig[0].frames[:2], "medium"
        )
    ]
    got = list(KTHRoomsReader(_rooms(tmp_path, one, digits=17, **variant)).sweeps())
    assert len(got[0].frames) == 2
    for fa, fb in zip(one[0].frames, got[0].frames, strict=True):
        np.testing.assert_array_equal(fb.color, fa.color)
        np.testing.assert_allclose(fb.depth, fa.depth, rtol=1e-6, equal_nan=True)


def test_registered_poses(sim, tmp_path: Path) -> None:
    """RoomIntermediateCloudTransformRegistered is relative to the first camera: with
    registered=True the map pose is T_map_camera[0] · T_registered[i]."""
    _rec, orig = sim
    root = _rooms(tmp_path, orig[:1], digits=17, registered=True)
    got = list(KTHRoomsReader(root, registered=True).sweeps())
    _assert_same_frames(orig[:1], got, pose_atol=1e-9)


def test_intrinsics_from_the_cloud_when_room_xml_disagrees(sim, tmp_path: Path) -> None:
    """room.xml holds the depth camera's CameraInfo; the cloud was built with the colour camera's."""
    _rec, orig = sim
    wrong = CameraIntrinsics(320, 240, 285.0, 285.0, 161.0, 118.0)
    got = list(KTHRoomsReader(_rooms(tmp_path, orig[:1], digits=17, xml_intrinsics=wrong)).sweeps())
    _assert_same_frames(orig[:1], got, pose_atol=1e-9)
    assert any("not the one the cloud was built with" in w for w in got[0].warnings)


def test_fit_intrinsics_recovers_the_camera() -> None:
    intr = CameraIntrinsics(64, 48, 52.5, 50.0, 31.2, 24.7)
    depth = np.full((48, 64), 2.0, np.float32)
    depth[:10, :10] = np.nan
    cloud = cloud_from_frame(np.zeros((48, 64, 3), np.uint8), depth, intr)
    fit, rms = fit_intrinsics(cloud[:, :3], 64, 48)
    np.testing.assert_allclose([fit.fx, fit.fy, fit.cx, fit.cy], [52.5, 50.0, 31.2, 24.7], rtol=1e-5)
    assert rms < 1e-3


def test_unorganised_cloud_is_rasterised(tmp_path: Path) -> None:
    intr = CameraIntrinsics(32, 24, 30.0, 30.0, 15.5, 11.5)
    color = np.random.default_rng(0).integers(0, 255, (24, 32, 3), dtype=np.uint8)
    depth = np.linspace(1.0, 3.0, 24 * 32, dtype=np.float32).reshape(24, 32)
    cloud = cloud_from_frame(color, depth, intr)
    write_pcd(tmp_path / "c.pcd", cloud, 24 * 32, 1)
    from hcviz.recording.kth import rasterise

    pcd = read_pcd(tmp_path / "c.pcd")
    assert not pcd.organised
    c2, d2 = rasterise(pcd.xyz, pcd.rgb, intr)
    np.testing.assert_array_equal(c2, color)
    np.testing.assert_allclose(d2, depth, rtol=1e-6)


def test_boost_times_and_lzf() -> None:
    ns = parse_boost_time("2014-Aug-13 10:23:45.123456")
    assert ns == 1407925425_123456000
    assert format_boost_time(ns) == "2014-Aug-13 10:23:45.123456"
    assert parse_boost_time("2014-Aug-13 10:23:45") == 1407925425_000000000
    assert parse_boost_time("2014-08-13T10:23:45Z") == 1407925425_000000000
    assert parse_boost_time("not-a-date-time") is None and parse_boost_time("") is None
    # a back reference that overlaps its own output ("abc" then 6 more bytes from 3 back)
    assert lzf_decompress(bytes([2]) + b"abc" + bytes([(4 << 5) | 0, 2]), 9) == b"abcabcabc"
    assert lzf_decompress(bytes([0]) + b"a" + bytes([7 << 5, 3, 0]), 13) == b"a" * 13  # a long reference
    with pytest.raises(ValueError):
        lzf_decompress(bytes([5]) + b"ab", 6)


# -- the pipeline gives the same regions -----------------------------------------------------


def _iou(a, b) -> float:
    inter = a.intersection(b).area
    return inter / (a.area + b.area - inter) if inter > 0 else 0.0


def _regions(recording: Path, monkeypatch: pytest.MonkeyPatch) -> list:
    from hcviz.params import Params
    from hcviz.workflows import process as pipeline

    if "open_recording" not in inspect.getsource(pipeline.process_recording):
        # process_recording does not dispatch through open_recording yet: give it the KTH reader
        # for a folder the way open_recording does.
        import hcviz.recording.reader as reader_mod

        real = reader_mod.RecordingReader
        monkeypatch.setattr(
            reader_mod,
            "RecordingReader",
            lambda p, **kw: KTHRoomsReader(p) if Path(p).is_dir() else real(p, **kw),
        )
    report = pipeline.process_recording(recording, Params(), progress=False)
    assert report.processed == 3 and not report.partial, report
    store = pipeline.store_for(recording)
    try:
        return [r.polygon for r in pipeline.analyse(store, Params()).reasoning.regions]
    finally:
        store.close()


def test_pipeline_same_regions_as_the_original(sim, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    rec, orig = sim
    copy = tmp_path / "orig.mcap"
    shutil.copy(rec, copy)
    want = _regions(copy, monkeypatch)
    got = _regions(_rooms(tmp_path, orig), monkeypatch)  # QString::number's 6 digits, as on the robot
    assert len(want) > 0
    assert len(got) == len(want)
    for poly in want:
        best = max(_iou(poly, g) for g in got)
        assert best >= 0.95


# -- bad input -------------------------------------------------------------------------------


def test_bad_rooms_cost_only_themselves(sim, tmp_path: Path) -> None:
    _rec, orig = sim
    good = orig[:2]
    root = _rooms(tmp_path, good, digits=17)
    # one room.xml that does not parse, one room none of whose clouds is there
    src = root / "20260302/patrol_run_1/room_0"
    for k in (2, 3):
        shutil.copytree(src, root / f"20260302/patrol_run_1/room_{k}")
    broken = root / "20260302/patrol_run_1/room_2/room.xml"
    broken.write_text(broken.read_text()[:500])
    empty = root / "20260302/patrol_run_1/room_3"
    for pcd in empty.glob("*.pcd"):
        pcd.unlink()

    reader = KTHRoomsReader(root)
    damage = reader.unaccounted_damage()
    assert (
        len(damage) == 1 and str(broken) in damage[0].describe() and "does not parse" in damage[0].describe()
    )
    assert "\n" not in damage[0].describe()
    assert len(reader.sweep_index()) == 3  # the two good rooms + the copy without clouds
    sweeps = list(reader.sweeps())
    assert sorted(s.waypoint for s in sweeps) == sorted(s.waypoint for s in good)
    assert len(reader.unreadable) == 1
    ((bad_id, line),) = reader.unreadable.items()
    assert line.startswith(str(empty / "room.xml")) and "no readable intermediate cloud" in line
    assert "\n" not in line and "corrupt" not in line and "chunk" not in line
    with pytest.raises(RecordingError, match="no readable intermediate cloud"):
        reader.read_sweep(bad_id)


def test_a_missing_or_unreadable_cloud_costs_only_its_frame(sim, tmp_path: Path, capfd) -> None:
    """As STRANDS' SimpleXMLParser does: a cloud that is missing, truncated or of another size than
    its camera is skipped with a warning naming the file; the sweep keeps its other frames."""
    _rec, orig = sim
    sweep = orig[0]
    root = _rooms(tmp_path, [sweep], digits=17)
    src = root / "20260302/patrol_run_1/room_0"
    for k in (1, 2):
        shutil.copytree(src, root / f"20260302/patrol_run_1/room_{k}")
    missing = src / "intermediate_cloud0004.pcd"
    missing.unlink()
    trunc = root / "20260302/patrol_run_1/room_1/intermediate_cloud0002.pcd"
    trunc.write_bytes(trunc.read_bytes()[:20000])
    small = root / "20260302/patrol_run_1/room_2/intermediate_cloud0001.pcd"
    f = sweep.frames[1]
    write_pcd(small, cloud_from_frame(f.color[:120, :160], f.depth[:120, :160], f.intrinsics), 160, 120)

    reader = KTHRoomsReader(root)
    got = {s.sweep_id: s for s in reader.sweeps()}
    assert reader.unreadable == {} and len(got) == 3
    err = capfd.readouterr().err
    n = len(sweep.frames)
    for bad, lost, words in ((missing, 4, "missing"), (trunc, 2, "truncated"), (small, 1, "160x120")):
        s = next(s for s in got.values() if any(str(bad) in w for w in s.warnings))
        assert len(s.frames) == n - 1 and lost not in [fr.index for fr in s.frames]
        line = next(w for w in s.warnings if str(bad) in w)
        assert words in line and "skipped" in line and "\n" not in line
        assert f"hcviz: warning: {line}" in err
        kept = {fr.index: fr for fr in s.frames}
        np.testing.assert_array_equal(kept[0].color, sweep.frames[0].color)


def test_process_names_the_unreadable_room_not_corrupt_chunks(sim, tmp_path: Path, capfd) -> None:
    from hcviz.cli import main

    _rec, orig = sim
    root = _rooms(tmp_path, orig[:1], digits=17)
    src = root / "20260302/patrol_run_1/room_0"
    shutil.copytree(src, root / "20260302/patrol_run_1/room_1")
    for pcd in (root / "20260302/patrol_run_1/room_1").glob("*.pcd"):
        pcd.unlink()
    assert main(["process", str(root), "--out", str(tmp_path / "out")]) == 3  # partial
    line = next(x for x in capfd.readouterr().err.splitlines() if "unreadable" in x)
    assert str(root / "20260302/patrol_run_1/room_1/room.xml") in line and "1 of 2 sweeps" in line
    assert "corrupt" not in line and "chunk" not in line


@pytest.mark.parametrize(
    ("data", "words"),
    [
        (b"", "empty"),
        (b"hello world\n", "no DATA"),
        (
            b"VERSION 0.7\nFIELDS a b\nSIZE 4 4\nTYPE F F\nCOUNT 1 1\nWIDTH 1\nHEIGHT 1\nPOINTS 1\nDATA binary\n",
            "no 'x' field",
        ),
        (
            b"FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 2\nHEIGHT 2\nPOINTS 3\nDATA binary\n",
            "bad size",
        ),
        (
            b"FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 1\nHEIGHT 1\nPOINTS 1\nDATA weird\n",
            "unknown DATA",
        ),
    ],
)
def test_bad_pcd_is_one_line(tmp_path: Path, data: bytes, words: str) -> None:
    p = tmp_path / "bad.pcd"
    p.write_bytes(data)
    with pytest.raises(RecordingError) as e:
        read_pcd(p)
    msg = str(e.value)
    assert msg.startswith(str(p)) and words in msg and "\n" not in msg


def test_not_a_rooms_folder(tmp_path: Path) -> None:
    with pytest.raises(RecordingError, match="no such directory"):
        KTHRoomsReader(tmp_path / "nope")
    with pytest.raises(RecordingError, match="no room.xml"):
        KTHRoomsReader(tmp_path).sweep_index()
    (tmp_path / "r").mkdir()
    (tmp_path / "r" / "room.xml").write_text("<Other/>")
    reader = KTHRoomsReader(tmp_path)
    assert reader.sweep_index() == []
    assert "expected <SemanticRoom>" in reader.unaccounted_damage()[0].describe()


def test_open_recording_dispatches_a_rooms_folder(sim, tmp_path: Path) -> None:
    open_mod = pytest.importorskip("hcviz.recording.open")
    _rec, orig = sim
    reader = open_mod.open_recording(_rooms(tmp_path, orig[:1]))
    assert isinstance(reader, KTHRoomsReader)
    assert isinstance(reader, open_mod.RecordingLike)
