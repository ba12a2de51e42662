"""The part of the Foxglove WebSocket protocol a subscriber needs (the protocol's spec, v1).

Server → client: JSON text frames ``serverInfo``, ``advertise`` (channels: id, topic, encoding,
schemaName, schema, schemaEncoding), ``unadvertise``, ``status``, ``removeStatus``; binary frames
opcode 1 *message data* (uint32 subscription id, uint64 log time in ns, payload) and opcode 2
*time* (uint64 ns), little-endian. Client → server: ``subscribe`` / ``unsubscribe``.

The subprotocol is offered under both names: ``foxglove.sdk.v1`` (foxglove-sdk servers, and so
``foxglove_bridge`` 3.x) and ``foxglove.websocket.v1`` (the older bridges); the protocol is the same.
"""

from __future__ import annotations

import json
import struct
from dataclasses import dataclass
from typing import Any
from urllib.parse import urlsplit

from hcviz.errors import HcvizError

SUBPROTOCOLS = ("foxglove.sdk.v1", "foxglove.websocket.v1")
DEFAULT_PORT = 8765
OP_MESSAGE_DATA = 1
OP_TIME = 2
_MESSAGE_HEADER = struct.Struct("<BIQ")


@dataclass(frozen=True)
class AdvertisedChannel:
    """A channel a server advertised."""

    id: int
    topic: str
    encoding: str
    schema_name: str
    schema_encoding: str
    schema: str

    @property
    def ros2(self) -> bool:
        """A ROS 2 channel (CDR messages with a ``ros2msg`` schema), which hcviz records."""
        return self.encoding == "cdr" and self.schema_encoding in ("ros2msg", "")

    @property
    def message_type(self) -> str:
        """The schema name as ``pkg/msg/Name`` (servers also send ``pkg/Name``)."""
        pkg, _, name = self.schema_name.partition("/")
        if not name or name.startswith("msg/"):
            return self.schema_name
        return f"{pkg}/msg/{name.rpartition('/')[2]}"


def check_url(url: str) -> str:
    """``url`` when it is a ``ws://HOST[:PORT]`` or ``wss://…`` URL, the port defaulting to 8765;
    else one HcvizError line saying what is wrong."""
    try:
        parts = urlsplit(str(url))
        port = parts.port
    except ValueError as e:
        raise HcvizError(f"{url}: not a WebSocket URL ({e}); expected ws://HOST:PORT") from None
    if parts.scheme not in ("ws", "wss"):
        raise HcvizError(
            f"{url}: not a WebSocket URL (scheme {parts.scheme or 'missing'!r}); expected ws://HOST:PORT"
        )
    if not parts.hostname:
        raise HcvizError(f"{url}: no host; expected ws://HOST:PORT")
    if port is None:
        netloc = f"{parts.netloc}:{DEFAULT_PORT}"
        return parts._replace(netloc=netloc).geturl()
    return str(url)


def parse_json(text: str) -> dict[str, Any]:
    """A server's JSON frame (an ``op`` and its fields); {} when it is not one."""
    try:
        msg = json.loads(text)
    except ValueError:
        return {}
    return msg if isinstance(msg, dict) and isinstance(msg.get("op"), str) else {}


def advertised(msg: dict[str, Any]) -> list[AdvertisedChannel]:
    """The channels of an ``advertise`` frame (malformed entries left out)."""
    out = []
    for c in msg.get("channels") or []:
        try:
            out.append(
                AdvertisedChannel(
                    int(c["id"]),
                    str(c["topic"]),
                    str(c.get("encoding", "")),
                    str(c.get("schemaName", "")),
                    str(c.get("schemaEncoding", "")),
                    str(c.get("schema", "")),
                )
            )
        except (KeyError, TypeError, ValueError):
            continue
    return out


def subscribe(pairs: list[tuple[int, int]]) -> str:
    """A ``subscribe`` frame for (subscription id, channel id) pairs."""
    return json.dumps({"op": "subscribe", "subscriptions": [{"id": s, "channelId": c} for s, c in pairs]})


def message_data(frame: bytes) -> tuple[int, int, memoryview] | None:
    """(subscription id, log time ns, payload) of a binary *message data* frame; None for another
    binary frame (time, service responses…)."""
    if len(frame) < _MESSAGE_HEADER.size or frame[0] != OP_MESSAGE_DATA:
        return None
    _op, sub, t = _MESSAGE_HEADER.unpack_from(frame, 0)
    return int(sub), int(t), memoryview(frame)[_MESSAGE_HEADER.size :]
