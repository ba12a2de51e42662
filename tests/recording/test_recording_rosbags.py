"""An independent reader (rosbags, ROS 2 Humble typestore) decodes every topic of a recording."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from hcviz.geometry import quat_xyzw_to_matrix
from hcviz.recording.types import CAMERA_OPTICAL_FRAME, MAP_FRAME
from hcviz_testkit.recordings import SyntheticSpec, write_synthetic_recording

STANDARD = {
    "/head_xtion/rgb/image_color/compressed": "sensor_msgs/msg/CompressedImage",
    "/head_xtion/depth/image_raw/compressed": "sensor_msgs/msg/CompressedImage",
    "/head_xtion/rgb/image_color": "sensor_msgs/msg/Image",
    "/head_xtion/depth/image_raw": "sensor_msgs/msg/Image",
    "/head_xtion/rgb/camera_info": "sensor_msgs/msg/CameraInfo",
    "/tf": "tf2_msgs/msg/TFMessage",
    "/tf_static": "tf2_msgs/msg/TFMessage",
    "/map": "nav_msgs/msg/OccupancyGrid",
    "/hcviz/sweep": "diagnostic_msgs/msg/DiagnosticArray",
}


def _matrix(tf) -> np.ndarray:
    m = np.eye(4)
    q = tf.transform.rotation
    t = tf.transform.translation
    m[:3, :3] = quat_xyzw_to_matrix(np.array([q.x, q.y, q.z, q.w]))
    m[:3, 3] = [t.x, t.y, t.z]
    return m


@pytest.mark.parametrize(
    ("color_encoding", "depth_encoding"), [("jpeg", "png"), ("raw", "raw16"), ("raw", "raw32")]
)
def test_rosbags_reads_every_topic(tmp_path: Path, color_encoding: str, depth_encoding: str) -> None:
    path = tmp_path / "rec.mcap"
    spec = SyntheticSpec(n_sweeps=2, frames_per_sweep=3, width=48, height=36)
    truth = write_synthetic_recording(
        path, spec, color_encoding=color_encoding, depth_encoding=depth_encoding
    )
    ts = get_typestore(Stores.ROS2_HUMBLE)
    counts: dict[str, int] = {}
    sizes: dict[int, dict[str, tuple[int, int]]] = {}
    edges: dict[str, tuple[str, np.ndarray]] = {}
    markers = []
    with AnyReader([path], default_typestore=ts) as reader:
        for con in reader.connections:
            assert STANDARD[con.topic] == con.msgtype, con.topic
        for con, _t, raw in reader.messages():
            msg = reader.deserialize(raw, con.msgtype)
            counts[con.topic] = counts.get(con.topic, 0) + 1
            if con.msgtype == "sensor_msgs/msg/CompressedImage":
                img = cv2.imdecode(np.frombuffer(bytes(msg.data), np.uint8), cv2.IMREAD_UNCHANGED)
                assert img is not None
                if "depth" in con.topic:
                    assert msg.format == "16UC1; png compressed" and img.dtype == np.uint16
                else:
                    assert msg.format == "rgb8; jpeg compressed bgr8" and img.shape[2] == 3
                stamp = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
                sizes.setdefault(stamp, {})[con.topic] = img.shape[:2]
            elif con.msgtype == "sensor_msgs/msg/Image":
                assert msg.encoding in ("rgb8", "16UC1", "32FC1")
                assert len(msg.data) == msg.step * msg.height
                stamp = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
                sizes.setdefault(stamp, {})[con.topic] = (msg.height, msg.width)
            elif con.msgtype == "sensor_msgs/msg/CameraInfo":
                stamp = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
                sizes.setdefault(stamp, {})["info"] = (msg.height, msg.width)
                assert msg.k[0] == pytest.approx(truth.intrinsics.fx)
                assert msg.header.frame_id == CAMERA_OPTICAL_FRAME
            elif con.msgtype == "tf2_msgs/msg/TFMessage":
                for tf in msg.transforms:
                    edges[tf.child_frame_id] = (tf.header.frame_id, _matrix(tf))
            elif con.msgtype == "nav_msgs/msg/OccupancyGrid":
                grid = np.asarray(msg.data, np.int8).reshape(msg.info.height, msg.info.width)
                np.testing.assert_array_equal(grid, truth.occupancy.data)
                assert msg.info.origin.position.x == truth.occupancy.origin_xy[0]
            elif con.msgtype == "diagnostic_msgs/msg/DiagnosticArray":
                (st,) = msg.status
                markers.append({kv.key: kv.value for kv in st.values})
    n = spec.n_sweeps * spec.frames_per_sweep
    for topic in counts:
        if "image" in topic or "camera_info" in topic:
            assert counts[topic] == n
    assert counts["/tf_static"] == 1 and counts["/map"] == 1 and counts["/hcviz/sweep"] == spec.n_sweeps
    # image sizes match camera_info on every frame
    assert len(sizes) == n
    for per in sizes.values():
        assert len(per) == 3 and len(set(per.values())) == 1
        assert per["info"] == (spec.height, spec.width)
    # the TF chain goes from map to the camera frame; the last frame's pose is what was written
    chain, f = [], CAMERA_OPTICAL_FRAME
    pose = np.eye(4)
    while f in edges:
        parent, m = edges[f]
        pose = m @ pose
        chain.append(f)
        f = parent
    assert f == MAP_FRAME and len(chain) == 7
    np.testing.assert_allclose(pose, truth.poses[-1][-1], atol=1e-9)
    assert [int(m["sweep_id"]) for m in markers] == [0, 1]
    assert markers[1] == {
        "sweep_id": "1",
        "waypoint": "WayPoint2",
        "start_ns": str(truth.sweeps[1].start_ns),
        "end_ns": str(truth.sweeps[1].end_ns),
        "pattern": truth.sweeps[1].pattern,
    }
