"""What hcviz writes plays as a rosbag2 recording: QoS on every channel, the rosbag2 metadata
record, a layout that rosbags reads both as a bare MCAP and as a rosbag2 directory, and the same
messages through three readers (rosbags, mcap + mcap-ros2-support, the mcap records themselves)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.highlevel import AnyReader
from rosbags.interfaces import QosDurability, QosHistory, QosReliability
from rosbags.rosbag2 import Reader as Rosbag2Reader
from rosbags.typesys import Stores, get_typestore
from ruamel.yaml import YAML

from hcviz.recording import writer as writer_module
from hcviz.recording.types import StampedTransform
from hcviz.recording.writer import (
    LATCHED_TOPICS,
    MAP_TOPIC,
    ROS_DISTRO,
    TF_STATIC_TOPIC,
    RecordingWriter,
    encode_message,
    occupancy_grid_msg,
)
from hcviz_testkit.recordings import SyntheticSpec, write_synthetic_recording

yaml = YAML(typ="safe")


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("interop") / "rec.mcap"
    write_synthetic_recording(path, SyntheticSpec(n_sweeps=2, frames_per_sweep=3, width=48, height=36))
    return path


def _summary(path: Path):
    with path.open("rb") as f:
        reader = make_reader(f)
        header = reader.get_header()
        summary = reader.get_summary()
        metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
    return header, summary, metadata


def test_rosbags_reads_qos_of_every_channel(recording: Path) -> None:
    with AnyReader([recording], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as reader:
        topics = {c.topic: c for c in reader.connections}
        assert {TF_STATIC_TOPIC, MAP_TOPIC, "/tf", "/hcviz/sweep"} <= set(topics)
        for topic, con in topics.items():
            (qos,) = con.ext.offered_qos_profiles  # exactly one profile, parsed
            assert qos.reliability == QosReliability.RELIABLE, topic
            assert qos.history == QosHistory.KEEP_LAST, topic
            if topic in LATCHED_TOPICS:
                assert qos.durability == QosDurability.TRANSIENT_LOCAL, topic
                assert qos.depth == 1, topic
            else:
                assert qos.durability == QosDurability.VOLATILE, topic
        # and the messages deserialise (the schema text matches the CDR bytes)
        n = 0
        for con, _t, raw in reader.messages():
            reader.deserialize(raw, con.msgtype)
            n += 1
        assert n == sum(c.msgcount for c in reader.connections) > 0


def test_mcap_layout_and_rosbag2_metadata_record(recording: Path) -> None:
    header, summary, metadata = _summary(recording)
    assert header.profile == "ros2"
    assert all(s.encoding == "ros2msg" for s in summary.schemas.values())
    for ch in summary.channels.values():
        assert ch.message_encoding == "cdr"
        profiles = yaml.load(ch.metadata["offered_qos_profiles"])
        assert len(profiles) == 1 and isinstance(profiles[0]["reliability"], int)
        assert profiles[0]["durability"] == (1 if ch.topic in LATCHED_TOPICS else 2), ch.topic
        assert ch.metadata["topic_type_hash"].startswith("RIHS01_")
    assert "rosbag2" in metadata and "hcviz" in metadata
    rec = metadata["rosbag2"]
    assert rec["ROS_DISTRO"] == ROS_DISTRO
    info = yaml.load(rec["serialized_metadata"])
    stats = summary.statistics
    assert info["storage_identifier"] == "mcap" and info["version"] == 8
    assert info["message_count"] == stats.message_count
    assert info["starting_time"]["nanoseconds_since_epoch"] == stats.message_start_time
    assert info["duration"]["nanoseconds"] == stats.message_end_time - stats.message_start_time
    by_topic = {ch.topic: ch.id for ch in summary.channels.values()}
    for t in info["topics_with_message_count"]:
        md = t["topic_metadata"]
        assert t["message_count"] == stats.channel_message_counts[by_topic[md["name"]]]
        ch = summary.channels[by_topic[md["name"]]]
        assert md["offered_qos_profiles"] == ch.metadata["offered_qos_profiles"]
        assert md["type"] == summary.schemas[ch.schema_id].name
    assert info["custom_data"]["format"] == "hcviz-recording"


def test_rosbag2_directory_with_the_records_metadata(recording: Path, tmp_path: Path) -> None:
    """The recording + the metadata.yaml its rosbag2 record holds is a rosbag2 directory."""
    bag = tmp_path / "bag"
    bag.mkdir()
    (bag / recording.name).write_bytes(recording.read_bytes())
    _h, _s, metadata = _summary(recording)
    info = yaml.load(metadata["rosbag2"]["serialized_metadata"])
    with (bag / "metadata.yaml").open("w") as f:
        yaml.dump({"rosbag2_bagfile_information": info}, f)
    with Rosbag2Reader(bag) as reader:
        assert reader.message_count == info["message_count"]
        assert reader.ros_distro == ROS_DISTRO
        for con in reader.connections:
            (qos,) = con.ext.offered_qos_profiles
            want = QosDurability.TRANSIENT_LOCAL if con.topic in LATCHED_TOPICS else QosDurability.VOLATILE
            assert qos.durability == want
            assert con.digest.startswith("RIHS01_")  # type_description_hash of metadata.yaml
        assert sum(1 for _ in reader.messages()) == info["message_count"]


def test_mcap_ros2_decodes_every_message(recording: Path) -> None:
    with recording.open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        n = sum(1 for _ in reader.iter_decoded_messages())
    assert n > 0


def test_tf_static_is_latched_with_every_static_transform(tmp_path: Path) -> None:
    """A late subscriber gets only the last /tf_static message: it carries every static transform."""
    path = tmp_path / "s.mcap"
    a = StampedTransform("base_link", "head", np.eye(4), 10)
    b = StampedTransform("head", "camera", np.eye(4), 20)
    with RecordingWriter(path) as w:
        w.write_static_transforms([a])
        w.write_static_transforms([b])
    ts = get_typestore(Stores.ROS2_HUMBLE)
    with AnyReader([path], default_typestore=ts) as reader:
        msgs = [reader.deserialize(raw, c.msgtype) for c, _t, raw in reader.messages()]
    assert [sorted(t.child_frame_id for t in m.transforms) for m in msgs] == [["head"], ["camera", "head"]]


def test_occupancy_grid_message_round_trip() -> None:
    grid = np.array([[0, 100, -1], [50, 0, 0]], np.int8)
    raw = encode_message("nav_msgs/msg/OccupancyGrid", occupancy_grid_msg(grid, 0.25, (1.5, -2.0), 5 * 10**9))
    msg = get_typestore(Stores.ROS2_HUMBLE).deserialize_cdr(raw, "nav_msgs/msg/OccupancyGrid")
    assert (msg.info.height, msg.info.width, msg.info.resolution) == (2, 3, 0.25)
    assert (msg.info.origin.position.x, msg.info.origin.position.y) == (1.5, -2.0)
    np.testing.assert_array_equal(np.asarray(msg.data).reshape(2, 3), grid)
    assert msg.header.frame_id == "map" and msg.header.stamp.sec == 5


def test_writer_uses_the_public_mcap_api_only() -> None:
    source = Path(writer_module.__file__).read_text()
    assert "._writer" not in source and "mcap_ros2" not in source
