"""One place that turns a recording argument into a reader: :func:`open_recording`.

The CLI (``process``/``evaluate``/``view``), the pipeline, the evaluation and the app all call it,
so every kind of recording a robot leaves behind goes through the same code:

* an MCAP written by hcviz (its ``/hcviz/sweep`` markers, ros2msg schemas that mcap-ros2 decodes)
  → :class:`hcviz.recording.reader.RecordingReader` (seeking, truncation recovery, chunk CRCs);
* any other MCAP, a ROS 1 bag (``#ROSBAG V2.0``), a rosbag2 directory (``metadata.yaml`` with
  ``*.db3`` or ``*.mcap``), a bare ``.db3`` → :class:`hcviz.recording.rosbags_reader.RosbagsReader`
  (through ``rosbags``; topics and frames discovered);
* a directory holding KTH/STRANDS metric rooms (``room.xml`` files, at any depth)
  → ``hcviz.recording.kth.KTHRoomsReader``.

Anything else is one :class:`~hcviz.errors.RecordingError` line naming the path and what was
expected. Every reader satisfies :class:`RecordingLike`.
"""

from __future__ import annotations

import os
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Protocol, runtime_checkable

import numpy as np

from hcviz.errors import HcvizError, RecordingError
from hcviz.recording.types import OccupancyMap, Sweep, SweepInfo

if TYPE_CHECKING:
    from hcviz.recording.reader import RecordingReader, RecordingTopics

MCAP_MAGIC = b"\x89MCAP0\r\n"
ROSBAG1_MAGIC = b"#ROSBAG V2.0"
SQLITE_MAGIC = b"SQLite format 3\x00"

TOPIC_ROLES = {
    "colour": "colour",
    "color": "colour",
    "rgb": "colour",
    "depth": "depth",
    "info": "info",
    "camera_info": "info",
    "colour_info": "info",
    "color_info": "info",
    "depth_info": "depth_info",
    "tf": "tf",
    "tf_static": "tf_static",
    "map": "map",
    "sweep": "sweep",
    "joints": "joints",
    "ptu": "joints",
    "waypoint": "waypoint",
}
"""Keys accepted by ``--topics`` (aliases → role)."""


class DamageLike(Protocol):
    """A damaged part of a recording."""

    def describe(self) -> str:
        """One line: where and why."""
        ...


@runtime_checkable
class RecordingLike(Protocol):
    """What the pipeline and the app use of a recording reader."""

    unreadable: dict[int, str]
    """Sweeps asked for that could not be read (corrupt data) → why, one line."""

    def sweep_index(self) -> list[SweepInfo]: ...

    def sweeps(self, sweep_ids: set[int] | None = None) -> Iterator[Sweep]: ...

    def read_sweep(self, sweep_id: int) -> Sweep: ...

    def read_map(self) -> OccupancyMap | None: ...

    def static_transforms(self) -> list[tuple[str, str, np.ndarray]]: ...

    def unaccounted_damage(self) -> Sequence[DamageLike]: ...


def parse_topics(spec: str | Mapping[str, str] | None, *, source: str = "--topics") -> dict[str, str]:
    """``"colour=/a,depth=/b,info=/c"`` (or a mapping) → ``{role: topic}`` with canonical roles.

    Roles: ``colour``, ``depth``, ``info`` (the colour camera's CameraInfo), ``depth_info``,
    ``tf``, ``tf_static``, ``map``, ``sweep``, ``joints`` (pan-tilt JointState), ``waypoint``
    (std_msgs/String of the current waypoint)."""
    if spec is None:
        return {}
    if isinstance(spec, str):
        items: list[tuple[str, str]] = []
        for part in (p.strip() for p in spec.split(",")):
            if not part:
                continue
            if "=" not in part:
                raise HcvizError(
                    f"{source}: '{part}' is not ROLE=TOPIC (roles: {', '.join(sorted(set(TOPIC_ROLES)))})"
                )
            k, v = part.split("=", 1)
            items.append((k.strip(), v.strip()))
    else:
        items = [(str(k), str(v)) for k, v in spec.items()]
    out: dict[str, str] = {}
    for k, v in items:
        role = TOPIC_ROLES.get(k.lower())
        if role is None:
            raise HcvizError(f"{source}: unknown role '{k}' (roles: {', '.join(sorted(set(TOPIC_ROLES)))})")
        if not v:
            raise HcvizError(f"{source}: role '{k}' has an empty topic")
        out[role] = v if v.startswith("/") else "/" + v
    return out


def _head(path: Path, n: int = 16) -> bytes:
    try:
        with open(path, "rb") as fh:
            return fh.read(n)
    except OSError as e:
        raise RecordingError(f"{path}: cannot read the recording ({e.strerror or e})") from None


def _storage_files(path: Path) -> list[Path]:
    return sorted(p for p in path.iterdir() if p.suffix in (".db3", ".mcap") and p.is_file())


def _has_rooms(path: Path) -> bool:
    for _root, _dirs, files in os.walk(path):
        if "room.xml" in files:
            return True
    return False


def _hcviz_mcap(path: Path, topics: dict[str, str]) -> RecordingReader | None:
    """Today's RecordingReader on this MCAP when it handles it, else None: whether: its required topics are there (by
    hcviz's names or the ``--topics`` given) and their ros2msg schemas decode with mcap-ros2."""
    from mcap.reader import SeekingReader
    from mcap.records import Channel, DataEnd, Schema
    from mcap.stream_reader import StreamReader
    from mcap_ros2.decoder import DecoderFactory

    from hcviz.recording.reader import RecordingReader, RecordingTruncated

    try:
        reader = RecordingReader(path, topics=_recording_topics(topics))
    except RecordingTruncated:
        raise  # broke off before its channels: rosbags cannot read it either (it needs the end)
    except RecordingError:
        return None
    wanted = set(reader.role_topics.values())
    schemas: dict[int, Schema] = {}
    chans: dict[str, int] = {}
    try:
        with open(path, "rb") as fh:
            summary = SeekingReader(fh).get_summary()
        if summary is not None and summary.channels:
            schemas = dict(summary.schemas)
            chans = {c.topic: c.schema_id for c in summary.channels.values()}
    except Exception:  # noqa: BLE001 - no summary: scan from the start
        summary = None
    if not wanted <= chans.keys():
        try:
            with open(path, "rb") as fh:
                for rec in StreamReader(fh).records:
                    if isinstance(rec, Schema):
                        schemas[rec.id] = rec
                    elif isinstance(rec, Channel):
                        chans[rec.topic] = rec.schema_id
                        if wanted <= chans.keys():
                            break
                    elif isinstance(rec, DataEnd):
                        break
        except Exception:  # noqa: BLE001 - a broken file: judge by what was seen
            pass
    factory = DecoderFactory()
    for topic in wanted:
        schema = schemas.get(chans.get(topic, 0))
        if schema is None or schema.encoding != "ros2msg":
            return None
        try:
            if factory.decoder_for("cdr", schema) is None:
                return None
        except Exception:  # noqa: BLE001 - e.g. ROS 1 field names ('D') in a converted bag
            return None
    return reader


def _recording_topics(topics: dict[str, str]) -> RecordingTopics:
    from hcviz.recording.reader import RecordingTopics

    kw = {}
    for role, field in (
        ("colour", "color"),
        ("depth", "depth"),
        ("info", "camera_info"),
        ("tf", "tf"),
        ("tf_static", "tf_static"),
        ("map", "map"),
        ("sweep", "sweep"),
    ):
        if role in topics:
            kw[field] = topics[role]
    return RecordingTopics(**kw)


def _rosbags(path: Path, topics: dict[str, str], kind: str) -> RecordingLike:
    try:
        from hcviz.recording.rosbags_reader import RosbagsReader
    except ImportError as e:  # pragma: no cover - an install without rosbags
        raise RecordingError(f"{path}: reading a {kind} needs the 'rosbags' package ({e})") from None
    return RosbagsReader(path, topics=topics, kind=kind)


def _file_kind(path: Path) -> str:
    """What a path that is neither a regular file nor a folder is, for messages."""
    from hcviz.inputs import file_kind

    try:
        return file_kind(path.stat().st_mode)
    except OSError:
        return "unreadable"


def open_recording(
    path: str | os.PathLike[str], *, topics: str | Mapping[str, str] | None = None
) -> RecordingLike:
    """A reader for the recording at ``path``, whatever its format (see the module docstring).

    ``topics``: an override of the discovered topics, ``"colour=/a,depth=/b,info=/c"`` or a
    mapping (see :func:`parse_topics`). Raises RecordingError (one line) for anything else."""
    path = Path(path)
    roles = parse_topics(topics)
    if not path.exists():
        raise RecordingError(
            f"{path}: no such recording (expected an MCAP file, a ROS 1 .bag, a rosbag2 "
            f"directory or a folder of KTH metric rooms)"
        )
    if not path.is_dir() and not path.is_file():  # a FIFO or a device would block or never end
        raise RecordingError(f"{path}: not a recording ({_file_kind(path)}, not a file or a folder)")
    if path.is_dir():
        if (path / "metadata.yaml").is_file():
            return _rosbags(path, roles, "rosbag2 directory")
        files = _storage_files(path)
        if len(files) == 1 and not _has_rooms(path):  # a rosbag2 folder that lost its metadata.yaml
            return open_recording(files[0], topics=roles)
        if _has_rooms(path):
            try:
                from hcviz.recording.kth import KTHRoomsReader
            except ImportError as e:
                raise RecordingError(
                    f"{path}: a folder of KTH metric rooms, but this hcviz cannot read them yet ({e})"
                ) from None
            return KTHRoomsReader(path)
        many = f" ({len(files)} *.db3/*.mcap files and no metadata.yaml: name one)" if files else ""
        raise RecordingError(
            f"{path}: a directory that is neither a rosbag2 recording (metadata.yaml with *.db3 "
            f"or *.mcap) nor a folder of KTH metric rooms (room.xml files){many}"
        )
    head = _head(path)
    if head.startswith(MCAP_MAGIC):
        reader = _hcviz_mcap(path, roles)
        if reader is not None:
            return reader
        return _rosbags(path, roles, "MCAP file")
    if head.startswith(ROSBAG1_MAGIC):
        return _rosbags(path, roles, "ROS 1 bag")
    if head.startswith(b"#ROSBAG"):
        raise RecordingError(
            f"{path}: a ROS bag of an unsupported version ({head[:13]!r}; expected #ROSBAG V2.0)"
        )
    if head.startswith(SQLITE_MAGIC) and path.suffix == ".db3":
        return _rosbags(path, roles, "rosbag2 sqlite3 file")
    if not head:
        raise RecordingError(f"{path}: an empty file (expected an MCAP file, a ROS 1 .bag or a rosbag2 .db3)")
    raise RecordingError(
        f"{path}: not a recording hcviz reads (starts with {head[:8]!r}; expected an MCAP "
        f"file, a ROS 1 .bag, a rosbag2 directory or .db3, or a folder of KTH metric rooms)"
    )
