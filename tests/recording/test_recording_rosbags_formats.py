"""What robots record goes through the real pipeline: a simulated recording converted with rosbags
into a ROS 1 bag, rosbag2 sqlite3 / mcap directories and a bare MCAP (ROS 1 and ROS 2 typestores),
with unregistered depth, renamed topics and frames, and sweeps from waypoint visits or pan-tilt
joint states, gives the same regions as the original; bad input is one line."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
from rosbags.convert.converter import convert
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore
from shapely.geometry import shape

from hcviz.cli import main
from hcviz.errors import RecordingError
from hcviz.geometry import CameraIntrinsics
from hcviz.recording.open import RecordingLike, open_recording, parse_topics
from hcviz.recording.reader import RecordingReader
from hcviz.recording.rosbags_reader import RosbagsReader, reproject_depth

HUMBLE = get_typestore(Stores.ROS2_HUMBLE)
NOETIC = get_typestore(Stores.ROS1_NOETIC)


def _convert(src: Path, dst: Path, *, storage: str = "sqlite3", typestore=None, exclude_msgtypes=()) -> Path:
    convert([src], dst, storage, 8, None, "file", None, typestore, [], [], list(exclude_msgtypes), [])
    return dst


def _regions(rec: Path, out: Path, *extra: str) -> list:
    rc = main(["process", str(rec), "--out", str(out), *extra])
    assert rc in (0, None), rc
    fc = json.loads((out / "regions.geojson").read_text())
    return [shape(f["geometry"]) for f in fc["features"]]


def _same_regions(a: list, b: list) -> None:
    assert len(a) == len(b) and a, (len(a), len(b))
    left = list(range(len(b)))
    for pa in a:
        ious = [(pa.intersection(b[j]).area / pa.union(b[j]).area, j) for j in left]
        iou, j = max(ious)
        assert iou >= 0.95, (iou, pa.wkt, b[j].wkt)
        left.remove(j)


@pytest.fixture(scope="module")
def sim(tmp_path_factory) -> tuple[Path, list]:
    from hcviz.sim.simulate import simulate

    d = tmp_path_factory.mktemp("sim")
    rec = d / "rec.mcap"
    simulate("replica", 1, rec, pattern="medium", width=320, height=240, max_sweeps=3, progress=False)
    return rec, _regions(rec, d / "out")


@pytest.fixture(scope="module")
def noetic_bag(sim, tmp_path_factory) -> Path:
    """The recording as a ROS 1 bag with the ROS 1 (Noetic) message definitions (CameraInfo D, K...)."""
    return _convert(sim[0], tmp_path_factory.mktemp("bag1") / "rec1.bag", typestore=NOETIC)


# -- the formats -------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "variant", ["bag", "bag-noetic", "sqlite3", "sqlite3-noetic", "mcap-dir", "mcap-noetic-bare"]
)
def test_converted_recording_gives_the_same_regions(
    sim, noetic_bag, tmp_path: Path, variant: str, capsys
) -> None:
    rec, want = sim
    if variant == "bag":
        path = _convert(rec, tmp_path / "rec.bag")
    elif variant == "bag-noetic":
        path = noetic_bag
    elif variant == "sqlite3":
        path = _convert(rec, tmp_path / "r2")
    elif variant == "sqlite3-noetic":
        path = _convert(noetic_bag, tmp_path / "r2")
    elif variant == "mcap-dir":
        path = _convert(rec, tmp_path / "r2", storage="mcap")
    else:  # rosbags-convert of a ROS 1 bag to MCAP: ROS 1 field names; mcap-ros2 fails on them ('D')
        path = _convert(noetic_bag, tmp_path / "r2", storage="mcap") / "r2.mcap"
        with pytest.raises(RecordingError, match="'D'"):
            RecordingReader(path).read_sweep(0)
    reader = open_recording(path)
    assert isinstance(reader, RosbagsReader) and isinstance(reader, RecordingLike)
    assert [s.waypoint for s in reader.sweep_index()] == ["WayPoint1", "WayPoint2", "WayPoint3"]
    _same_regions(want, _regions(path, tmp_path / "out"))
    err = capsys.readouterr().err
    assert err.count("colour /head_xtion/rgb/image_color") == 1  # what was chosen, once


def test_hcviz_mcap_still_goes_to_the_mcap_reader(sim) -> None:
    reader = open_recording(sim[0])
    assert type(reader) is RecordingReader and isinstance(reader, RecordingLike)


# -- real camera layouts -------------------------------------------------------------------------

COLOUR_FRAME = "camera_color_optical_frame"
DEPTH_FRAME = "camera_depth_optical_frame"
T_COLOUR_DEPTH = np.eye(4)
T_COLOUR_DEPTH[:3, 3] = [-0.025, 0.0, 0.0]  # a depth camera 2.5 cm to the left, twice the resolution
K_DEPTH = CameraIntrinsics(640, 480, 525.0, 525.0, 319.5, 239.5)
FRAMES = {
    "head_xtion_rgb_optical_frame": COLOUR_FRAME,
    "base_link": "base_footprint",
    "odom": "odom_combined",
    "head_xtion_link": "camera_link",
}
TOPICS = {
    "/head_xtion/rgb/image_color/compressed": "/camera/color/image_raw/compressed",
    "/head_xtion/rgb/image_color": "/camera/color/image_raw",
    "/head_xtion/rgb/camera_info": "/camera/color/camera_info",
    "/head_xtion/depth/image_raw": "/camera/aligned/depth/image_rect_raw",
    "/head_xtion/depth/image_raw/compressed": "/camera/aligned/depth/image_rect_raw/compressed",
}


def _transcode(
    src: Path,
    dst: Path,
    *,
    rename: bool = False,
    unregister: bool = False,
    markers: bool = True,
    waypoints: bool = False,
    joints: bool = False,
    depth_encoding: str | None = None,
    storage: StoragePlugin = StoragePlugin.MCAP,
    k_depth: CameraIntrinsics = K_DEPTH,
    t_colour_depth: np.ndarray = T_COLOUR_DEPTH,
) -> Path:
    """Rewrite an hcviz recording as a rosbag2 the way another robot would have recorded it."""
    T = HUMBLE.types
    Image, TFMsg = T["sensor_msgs/msg/Image"], T["tf2_msgs/msg/TFMessage"]
    frame = (lambda f: FRAMES.get(f, f)) if rename else (lambda f: f)
    topic = (lambda t: TOPICS.get(t, t)) if rename else (lambda t: t)
    if unregister:
        topic_d = "/camera/depth/image_rect_raw"
        info_d = "/camera/depth/camera_info"
    conns: dict[tuple[str, str], object] = {}
    stamps: list[int] = []
    sweeps: list[tuple[int, int, str]] = []
    k_colour = RecordingReader(src).read_sweep(0).frames[0].intrinsics

    def hdr(h, f=None):
        return dataclasses.replace(h, frame_id=f if f is not None else frame(h.frame_id))

    with AnyReader([src], default_typestore=HUMBLE) as r, Writer(dst, version=8, storage_plugin=storage) as w:

        def put(t: str, typ: str, msg, ts: int) -> None:
            if (t, typ) not in conns:
                conns[(t, typ)] = w.add_connection(t, typ, typestore=HUMBLE)
            w.write(conns[(t, typ)], ts, HUMBLE.serialize_cdr(msg, typ))

        for con, ts, raw in r.messages():
            msg = r.deserialize(raw, con.msgtype)
            typ, t = con.msgtype, con.topic
            if typ == "diagnostic_msgs/msg/DiagnosticArray":
                vals = {kv.key: kv.value for kv in msg.status[0].values}
                sweeps.append((int(vals["start_ns"]), int(vals["end_ns"]), vals["waypoint"]))
                if not markers:
                    continue
            elif typ == "tf2_msgs/msg/TFMessage":
                tfs = [
                    dataclasses.replace(x, header=hdr(x.header), child_frame_id=frame(x.child_frame_id))
                    for x in msg.transforms
                ]
                if unregister and t == "/tf_static":
                    x = tfs[0]
                    q = _quat(t_colour_depth[:3, :3])
                    tr = dataclasses.replace(
                        x.transform,
                        translation=T["geometry_msgs/msg/Vector3"](*t_colour_depth[:3, 3]),
                        rotation=T["geometry_msgs/msg/Quaternion"](*q),
                    )
                    tfs.append(
                        dataclasses.replace(
                            x,
                            header=dataclasses.replace(
                                x.header, frame_id=frame("head_xtion_rgb_optical_frame")
                            ),
                            child_frame_id=DEPTH_FRAME,
                            transform=tr,
                        )
                    )
                msg = TFMsg(transforms=tfs)
            elif typ == "sensor_msgs/msg/CameraInfo":
                msg = dataclasses.replace(msg, header=hdr(msg.header))
                if unregister:
                    kd = np.array([k_depth.fx, 0, k_depth.cx, 0, k_depth.fy, k_depth.cy, 0, 0, 1.0])
                    pd = np.array([k_depth.fx, 0, k_depth.cx, 0, 0, k_depth.fy, k_depth.cy, 0, 0, 0, 1.0, 0])
                    put(
                        info_d,
                        typ,
                        dataclasses.replace(
                            msg,
                            header=hdr(msg.header, DEPTH_FRAME),
                            width=k_depth.width,
                            height=k_depth.height,
                            k=kd,
                            p=pd,
                        ),
                        ts,
                    )
            elif typ in ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage"):
                is_depth = "depth" in t
                if not is_depth:
                    stamps.append(ts)
                msg = dataclasses.replace(msg, header=hdr(msg.header))
                if is_depth and unregister:
                    from hcviz.recording import images

                    assert typ == "sensor_msgs/msg/Image" and msg.encoding == "16UC1", (typ, msg.encoding)
                    d = images.depth_from_image(msg.encoding, msg.height, msg.width, msg.step, 0, msg.data)
                    dd = reproject_depth(d, k_colour, k_depth, np.linalg.inv(t_colour_depth))
                    mm = np.where(np.isfinite(dd), np.rint(dd * 1000), 0).astype("<u2")
                    msg = Image(
                        header=hdr(msg.header, DEPTH_FRAME),
                        height=k_depth.height,
                        width=k_depth.width,
                        encoding="16UC1",
                        is_bigendian=0,
                        step=2 * k_depth.width,
                        data=np.frombuffer(mm.tobytes(), np.uint8),
                    )
                    t = topic_d
                if is_depth and depth_encoding is not None:
                    msg = dataclasses.replace(msg, encoding=depth_encoding)
            elif typ == "nav_msgs/msg/OccupancyGrid":
                msg = dataclasses.replace(msg, header=hdr(msg.header))
            put(topic(t), typ, msg, ts)
        if waypoints or joints:
            String = T["std_msgs/msg/String"]
            JS = T["sensor_msgs/msg/JointState"]
            Hdr, Time = T["std_msgs/msg/Header"], T["builtin_interfaces/msg/Time"]
            for start, end, wp in sweeps:
                if waypoints:
                    put("/current_node", "std_msgs/msg/String", String(data=wp), start - 2_000_000_000)
                    put("/current_node", "std_msgs/msg/String", String(data="none"), end + 2_000_000_000)
                if joints:  # the PTU stops at each frame: two samples at one position around it
                    frames = [x for x in stamps if start <= x <= end]
                    for i, x in enumerate(frames):
                        for dt in (-150_000_000, 150_000_000):
                            st = x + dt
                            put(
                                "/ptu/state",
                                "sensor_msgs/msg/JointState",
                                JS(
                                    header=Hdr(stamp=Time(sec=st // 10**9, nanosec=st % 10**9), frame_id=""),
                                    name=["pan", "tilt"],
                                    position=np.array([np.radians(-160 + 20 * i), -0.5]),
                                    velocity=np.zeros(2),
                                    effort=np.zeros(2),
                                ),
                                st,
                            )
    return dst


def _quat(R: np.ndarray) -> list[float]:
    from hcviz.geometry import matrix_to_quat_xyzw

    return [float(v) for v in matrix_to_quat_xyzw(R)]


def test_reproject_depth_roundtrip() -> None:
    k = CameraIntrinsics(320, 240, 262.5, 262.5, 159.5, 119.5)
    yy, xx = np.mgrid[0:240, 0:320]
    depth = (2.0 + 0.002 * xx + 0.001 * yy).astype(np.float32)
    there = reproject_depth(depth, k, K_DEPTH, np.linalg.inv(T_COLOUR_DEPTH))
    back = reproject_depth(there, K_DEPTH, k, T_COLOUR_DEPTH)
    ok = np.isfinite(back)
    assert ok[10:-10, 10:-10].mean() > 0.97
    assert np.nanmax(np.abs(back - depth)[10:-10, 10:-10]) < 0.02
    # a coarse depth image leaves no holes in a finer colour image
    coarse = CameraIntrinsics(160, 120, 131.25, 131.25, 79.5, 59.5)
    small = depth[::2, ::2]
    up = reproject_depth(small, coarse, k, np.eye(4))
    assert np.isfinite(up[2:-2, 2:-2]).all()
    rotated = np.eye(4)  # … and few when turned 1.5° and shifted
    rotated[:3, :3] = [[np.cos(0.026), 0, np.sin(0.026)], [0, 1, 0], [-np.sin(0.026), 0, np.cos(0.026)]]
    rotated[0, 3] = -0.025
    assert np.isfinite(reproject_depth(small, coarse, k, rotated)[10:-10, 20:-20]).mean() > 0.99
    # at a non-integer scale (1.25x) depth edges stay where they are: a checkerboard there and
    # back is off by > 5 cm at 3% of the pixels (exact ties at the cell edges), not 9% (a fixed
    # 2x2 block per point grew the near cells by a pixel)
    k400 = CameraIntrinsics(400, 300, 328.125, 328.125, 199.5, 149.5)
    checker = np.where((xx // 7 + yy // 9) % 2 == 0, 1.5, 3.0).astype(np.float32)
    back = reproject_depth(reproject_depth(checker, k, k400, np.eye(4)), k400, k, np.eye(4))
    assert np.isfinite(back[2:-2, 2:-2]).all()
    assert (np.abs(back - checker)[2:-2, 2:-2] > 0.05).mean() < 0.05


T_ROTATED = T_COLOUR_DEPTH.copy()  # … also turned 1.5° about the vertical, at 400x300 (1.25x colour)
T_ROTATED[:3, :3] = [
    [np.cos(np.radians(1.5)), 0, np.sin(np.radians(1.5))],
    [0, 1, 0],
    [-np.sin(np.radians(1.5)), 0, np.cos(np.radians(1.5))],
]
K_DEPTH_400 = CameraIntrinsics(400, 300, 328.125, 328.125, 199.5, 149.5)


@pytest.mark.parametrize(
    "variant", ["unregistered", "unregistered-rotated-400x300", "renamed-visits", "renamed-visits-bag", "ptu"]
)
def test_robot_layouts_give_the_same_regions(sim, tmp_path: Path, variant: str, capsys) -> None:
    rec, want = sim
    if variant == "unregistered":
        path = _transcode(rec, tmp_path / "r2", unregister=True)
    elif variant == "unregistered-rotated-400x300":
        path = _transcode(
            rec, tmp_path / "r2", unregister=True, k_depth=K_DEPTH_400, t_colour_depth=T_ROTATED
        )
    elif variant.startswith("renamed"):
        path = _transcode(
            rec, tmp_path / "r2", rename=True, markers=False, waypoints=True, storage=StoragePlugin.SQLITE3
        )
        if variant.endswith("bag"):
            path = _convert(path, tmp_path / "rec.bag", typestore=NOETIC)
    else:
        path = _transcode(rec, tmp_path / "r2", markers=False, joints=True)
    reader = open_recording(path)
    line = capsys.readouterr().err
    index = reader.sweep_index()
    assert len(index) == 3
    if variant.startswith("renamed"):
        assert [s.waypoint for s in index] == ["WayPoint1", "WayPoint2", "WayPoint3"]
        assert (
            "/camera/color/image_raw" in line and f"on {COLOUR_FRAME}" in line and "waypoint visits" in line
        )
    if variant.startswith("unregistered"):
        assert "reprojected into the colour camera" in line
        sw = reader.read_sweep(1)
        ref = RecordingReader(rec).read_sweep(1)
        assert len(sw.frames) == len(ref.frames) == 17
        a, b = sw.frames[5].depth, ref.frames[5].depth
        both = np.isfinite(a) & np.isfinite(b)
        assert both.mean() > 0.8 and np.median(np.abs(a - b)[both]) < 0.01
    if variant == "ptu":
        assert "pan-tilt stops on /ptu/state" in line
        assert [s.pattern for s in index] == ["medium"] * 3
    _same_regions(want, _regions(path, tmp_path / "out"))


def test_topics_override(sim, tmp_path: Path, capsys) -> None:
    rec, _ = sim
    path = _transcode(rec, tmp_path / "r2", rename=True)
    assert parse_topics("colour=/camera/color/image_raw,info=camera/color/camera_info") == {
        "colour": "/camera/color/image_raw",
        "info": "/camera/color/camera_info",
    }
    colour = "/camera/color/image_raw/compressed"
    r = open_recording(path, topics={"colour": colour, "depth": TOPICS["/head_xtion/depth/image_raw"]})
    assert r.choice.colour == colour
    from hcviz.app.panel_recording import chosen_topics  # the app's Recording panel shows the choice
    from hcviz.recording.rosbags_reader import chosen_description

    assert f"colour {colour} [CompressedImage]" in (chosen_description(path) or "")
    assert f"colour {colour} [CompressedImage]" in chosen_topics(path)
    assert chosen_topics(rec) == "topics: hcviz's own"
    with pytest.raises(RecordingError, match="--topics colour=/nope"):
        open_recording(path, topics="colour=/nope")
    with pytest.raises(Exception, match="unknown role 'rgbd'"):
        parse_topics("rgbd=/x")
    line = _one_line_error(
        ["process", str(path), "--out", str(tmp_path / "o"), "--topics", "depth=/camera/nope"], capsys
    )
    assert "--topics depth=/camera/nope" in line and str(path) in line


# -- bad input: one line -------------------------------------------------------------------------


def _one_line_error(args: list[str], capsys) -> str:
    rc = main(args)
    err = capsys.readouterr().err.strip().splitlines()
    errors = [e for e in err if e.startswith("hcviz: error:")]
    assert rc not in (0, None) and len(errors) == 1, err
    assert "Traceback" not in "\n".join(err)
    return errors[0]


def test_bag_without_image_topic(noetic_bag, tmp_path: Path, capsys) -> None:
    bad = _convert(
        noetic_bag,
        tmp_path / "noimg.bag",
        exclude_msgtypes=["sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage"],
    )
    line = _one_line_error(["process", str(bad), "--out", str(tmp_path / "o")], capsys)
    assert str(bad) in line and "no colour image topic" in line and "/tf" in line


@pytest.mark.parametrize("compression", ["none", "lz4"])
def test_truncated_bag_is_processed_up_to_the_break(
    sim, noetic_bag, tmp_path: Path, compression: str, capsys
) -> None:
    """No index at the end (rosbags refuses it): the records are scanned from the start and the
    sweeps before the break processed; a warning, exit 0, the error in the summary, as for a
    truncated MCAP."""
    from rosbags.rosbag1 import Reader as Bag1Reader

    from hcviz.recording.rosbag1_scan import ScannedBag1

    bag = noetic_bag
    if compression != "none":
        bag = tmp_path / "lz4.bag"
        convert([sim[0]], bag, "sqlite3", 8, compression, "file", None, NOETIC, [], [], [], [])
    cut = tmp_path / "cut.bag"
    data = bag.read_bytes()
    cut.write_bytes(data[: len(data) * 2 // 3])
    with pytest.raises(Exception):  # noqa: B017 - what rosbags itself does with it
        Bag1Reader(cut).open()
    scanned = ScannedBag1(cut)
    assert scanned.truncation and {c.compression for c in scanned._chunks} == {compression}
    with Bag1Reader(bag) as whole:  # what was scanned is what the whole bag has up to the break
        first = {c.topic for c in whole.connections}
        assert {c.topic for c in scanned.connections} == first
        want = [(c.topic, t) for c, t, _raw in whole.messages()][: sum(1 for _ in scanned.messages())]
    assert sorted((c.topic, t) for c, t, _raw in scanned.messages()) == sorted(want)
    capsys.readouterr()
    rc = main(["process", str(cut), "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert rc in (0, None), err
    assert "truncated" in err and "Traceback" not in err
    summary = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert 1 <= summary["processed"] < 3 and summary["selected_sweeps"] == list(range(summary["processed"]))
    assert summary["error"] and str(cut) in summary["error"]


def test_unknown_depth_encoding(sim, tmp_path: Path, capsys) -> None:
    bad = _transcode(sim[0], tmp_path / "r2", depth_encoding="yuv422")
    line = _one_line_error(["process", str(bad), "--out", str(tmp_path / "o")], capsys)
    assert str(bad) in line and "yuv422" in line and "/head_xtion/depth/image_raw" in line


def test_not_a_recording(tmp_path: Path, capsys) -> None:
    (tmp_path / "x.bag").write_bytes(b"#ROSBAG V1.2\n....")
    assert "unsupported version" in _one_line_error(
        ["process", str(tmp_path / "x.bag"), "--out", str(tmp_path)], capsys
    )
    (tmp_path / "d").mkdir()
    (tmp_path / "d" / "a.txt").write_text("x")
    line = _one_line_error(["process", str(tmp_path / "d"), "--out", str(tmp_path / "o")], capsys)
    assert "neither a rosbag2 recording" in line
