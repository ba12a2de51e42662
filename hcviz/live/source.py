"""A recording as a stream of raw messages: its channels (topic, encoding, schema as stored) known
up front, then every message in file order, undecoded.

* MCAP (any writer): read by :class:`hcviz.recording.chunks.ChunkScanner` — the bytes and the
  schemas exactly as stored; a corrupt chunk is skipped, a truncated file ends at the break (a
  warning, :attr:`RecordedMessages.truncation`).
* rosbag2 (directory or ``.db3``) and ROS 1 bags: through ``rosbags``; ROS 2 messages are CDR as
  stored, ROS 1 messages are converted to CDR (deserialised and serialised by rosbags) with a ``ros2msg`` schema generated
  from the bag's definitions, so that every stream is ROS 2 CDR as Foxglove reads it.

A folder of KTH metric rooms holds no message stream: one RecordingError line.
"""

from __future__ import annotations

import sys
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hcviz.errors import RecordingError
from hcviz.recording.chunks import BrokenRecord, ChunkScanner, RecoveredIndex, read_summary
from hcviz.recording.open import MCAP_MAGIC, ROSBAG1_MAGIC, SQLITE_MAGIC
from hcviz.recording.writer import LATCHED_TOPICS

TRANSIENT_LOCAL = "durability: 1"
"""How rosbag2's ``offered_qos_profiles`` (integer enums) says transient-local (latched)."""


@dataclass(frozen=True)
class SourceChannel:
    """One channel of a recording, as stored."""

    key: int
    topic: str
    message_encoding: str
    schema_name: str
    schema_encoding: str
    schema_data: bytes
    metadata: dict[str, str] = field(default_factory=dict)

    @property
    def latched(self) -> bool:
        """Offered transient-local (a late subscriber gets the last message): ``/tf_static``,
        ``/map``, a channel whose QoS profile says so, or a ROS 1 latched topic."""
        qos = self.metadata.get("offered_qos_profiles", "")
        latched_qos = TRANSIENT_LOCAL in qos or "transient_local" in qos.lower()
        return self.topic in LATCHED_TOPICS or latched_qos or self.metadata.get("latching") == "1"


class RecordedMessages:
    """The channels and raw messages of the recording at ``path`` (see the module docstring)."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.truncation: str | None = None
        """Set when the file broke off before its end (one line); the messages before were given."""
        self.kind = self._kind()
        self.channels: dict[int, SourceChannel] = (
            self._mcap_channels() if self.kind == "mcap" else self._rosbags_channels()
        )
        if not self.channels:
            raise RecordingError(f"{self.path}: the recording has no channels to serve")

    def _kind(self) -> str:
        p = self.path
        if not p.exists():
            raise RecordingError(f"{p}: no such recording")
        if p.is_dir():
            if (p / "metadata.yaml").is_file():
                return "rosbags"
            raise RecordingError(
                f"{p}: a directory that is no rosbag2 recording (metadata.yaml): only message "
                f"recordings can be served (MCAP, rosbag2, ROS 1 bag; KTH metric rooms hold no stream)"
            )
        with open(p, "rb") as fh:
            head = fh.read(16)
        if head.startswith(MCAP_MAGIC):
            return "mcap"
        if head.startswith(ROSBAG1_MAGIC) or head.startswith(SQLITE_MAGIC):
            return "rosbags"
        raise RecordingError(
            f"{p}: not a recording that can be served (starts with {head[:8]!r}; expected an MCAP "
            f"file, a ROS 1 .bag or a rosbag2 directory or .db3)"
        )

    # -- MCAP ---------------------------------------------------------------------------------

    def _mcap_channels(self) -> dict[int, SourceChannel]:
        summary = read_summary(self.path)
        if summary is not None:
            schemas, chans = dict(summary.schemas), dict(summary.channels)
        else:  # no summary (cut short, or still being written): one scan for the channel records
            found = RecoveredIndex({}, {}, [])
            try:
                for _ in ChunkScanner(self.path).stream_messages(found):
                    pass
            except BrokenRecord:
                pass
            schemas, chans = found.schemas, found.channels
        out: dict[int, SourceChannel] = {}
        for cid, ch in sorted(chans.items()):
            sc = schemas.get(ch.schema_id) if ch.schema_id else None
            out[cid] = SourceChannel(
                cid,
                ch.topic,
                ch.message_encoding,
                sc.name if sc is not None else "",
                sc.encoding if sc is not None else "",
                bytes(sc.data) if sc is not None else b"",
                dict(ch.metadata),
            )
        return out

    def _mcap_messages(self) -> Iterator[tuple[int, int, bytes]]:
        scanner = ChunkScanner(self.path)
        try:
            for _schema, ch, msg in scanner.stream_messages():
                if ch.id in self.channels:
                    yield ch.id, int(msg.log_time), bytes(msg.data)
        except BrokenRecord as b:
            self.truncation = f"{self.path}: the recording breaks off at byte {b.offset} ({b.reason})"
            print(f"hcviz: warning: {self.truncation}; served up to the break", file=sys.stderr)
        for d in scanner.damage:
            print(f"hcviz: warning: {self.path}: {d.describe()} (skipped)", file=sys.stderr)

    # -- rosbags ------------------------------------------------------------------------------

    def _open_rosbags(self) -> Any:
        from rosbags.highlevel import AnyReader
        from rosbags.typesys import Stores, get_typestore

        try:
            reader = AnyReader([self.path], default_typestore=get_typestore(Stores.ROS2_HUMBLE))
            reader.open()
        except Exception as e:  # noqa: BLE001 - any failure to open is one line
            raise RecordingError(
                f"{self.path}: cannot read this recording ({type(e).__name__}: {e})"
            ) from None
        return reader

    def _rosbags_channels(self) -> dict[int, SourceChannel]:
        reader = self._open_rosbags()
        try:
            out: dict[int, SourceChannel] = {}
            seen: set[str] = set()
            for con in reader.connections:
                if con.topic in seen:
                    continue
                seen.add(con.topic)
                text = reader.typestore.generate_msgdef(con.msgtype, ros_version=2)[0]
                ext = getattr(con, "ext", None)
                qos = getattr(ext, "offered_qos_profiles", "")
                meta = {"offered_qos_profiles": qos} if isinstance(qos, str) and qos else {}
                if getattr(ext, "latching", 0):  # a ROS 1 latched publisher
                    meta["latching"] = "1"
                out[con.id] = SourceChannel(
                    con.id, con.topic, "cdr", con.msgtype, "ros2msg", text.encode(), meta
                )
            return out
        finally:
            reader.close()

    def _rosbags_messages(self) -> Iterator[tuple[int, int, bytes]]:
        reader = self._open_rosbags()
        by_topic = {c.topic: k for k, c in self.channels.items()}
        try:
            for con, t, raw in reader.messages():
                key = by_topic.get(con.topic)
                if key is None:
                    continue
                if reader.is2:
                    data = bytes(raw)
                else:  # ROS 1 → CDR through rosbags (its byte-level ros1_to_cdr fails on these bags)
                    data = bytes(
                        reader.typestore.serialize_cdr(reader.deserialize(raw, con.msgtype), con.msgtype)
                    )
                yield key, int(t), data
        except Exception as e:  # noqa: BLE001 - truncated/corrupt data: what was read was served
            self.truncation = f"{self.path}: the recording breaks off ({type(e).__name__}: {e})"
            print(f"hcviz: warning: {self.truncation}; served up to the break", file=sys.stderr)
        finally:
            reader.close()

    def messages(self) -> Iterator[tuple[int, int, bytes]]:
        """Every message, in file order: (channel key, log time in ns, raw CDR bytes)."""
        if self.kind == "mcap":
            return self._mcap_messages()
        return self._rosbags_messages()
