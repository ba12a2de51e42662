"""Record a Foxglove WebSocket stream into an hcviz MCAP recording as it arrives: :func:`record_stream`.

The client speaks the protocol's small subscriber side (:mod:`hcviz.live.protocol`) on
``websockets``. (No maintained client library fits: foxglove-sdk has servers only, the
``foxglove-websocket`` package is deprecated and has no client, and the one client package on PyPI
is GPL-3.0, which hcviz's MIT licence cannot take in.)

* **Discovery**: the advertised ROS 2 channels are chosen as a bag's topics are
  (:func:`hcviz.recording.rosbags_reader.choose_topics`: colour, depth, camera infos, tf,
  tf_static, map, sweep markers, pan-tilt joints, waypoint); ``topics`` overrides roles as
  ``--topics`` does. Channels advertised later are taken when they fit a role still open.
* **Recording**: every message is written byte for byte as it arrives
  (:meth:`hcviz.recording.writer.RecordingWriter.write_serialized`, with the schema the server
  advertised); at each sweep marker the MCAP chunk is ended and flushed, so a reader following the
  file sees each sweep at once, and a crash loses no finished sweep. The file is created at the
  first subscription and closed properly (summary, rosbag2 metadata) when the stream ends (the
  server's end-of-recording status, :data:`hcviz.live.server.END_STATUS_ID`; the messages still in
  flight are taken first), on ``stop_event``, or on an error.
* **Reconnecting**: when the connection drops, the client reconnects with exponential back-off
  (0.25 s doubling, at most ``max_backoff_s`` = 5 s) and goes on appending to the same recording.
  Messages it already has (same topic, log time and bytes: a latched topic re-sent, a replay
  started again) are skipped. Never connected at all: after ``connect_tries`` tries, one
  HcvizError line; a malformed URL fails at once.
* **Not a Foxglove server**: something that accepts the connection but does not complete the
  WebSocket handshake within ``handshake_timeout_s`` (5 s) is one HcvizError line at once (on the
  first connection; after a drop it counts as a failed reconnection). A server that completes it
  but sends only frames that are not protocol messages (or closes connection after connection
  without one) is one line once nothing decodable came for ``message_timeout_s`` (10 s); a quiet
  but healthy stream (no frames at all) is left alone. A frame with the right op and wrong fields
  counts as undecodable, never as a crash.
* **A sweep cut in half**: its messages are in the file as they came; the sweep counts once its
  end marker arrives (after a resume, the rest of it comes). One still open when recording ends is
  not a sweep of the recording (the readers index sweeps by their markers): a warning says so.
* **The clock jumps** (a topic's log time goes backwards): a warning, the messages are recorded.

The status callback gets a :class:`StreamStatus` at each change of state, at each sweep, and at
most every 0.2 s while messages flow.
"""

from __future__ import annotations

import asyncio
import sys
import threading
import time
import zlib
from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Literal
from urllib.parse import urlsplit

from hcviz.errors import HcvizError, RecordingError
from hcviz.live import protocol
from hcviz.recording.open import parse_topics
from hcviz.recording.rosbags_reader import TopicChoice, choose_topics
from hcviz.recording.writer import RecordingWriter

StreamState = Literal["connecting", "connected", "reconnecting", "ended", "closed"]
_OTHER_BINARY_OPS = (b"\x02", b"\x03", b"\x04")
"""Binary server frames other than message data: time, service call response, fetched asset."""
DEDUP_CAP = 2_000_000
"""How many message keys are remembered to skip repeats (the oldest are forgotten first)."""
END_STATUS_ID = "hcviz.end-of-recording"
"""The status id that ends a stream (what ``hcviz serve-recording`` sends at the recording's end;
the same string as :data:`hcviz.live.server.END_STATUS_ID`, kept here so that the client needs no
foxglove-sdk)."""


@dataclass(frozen=True)
class StreamStatus:
    """Where a recording of a stream stands."""

    state: StreamState
    url: str
    path: Path
    messages: int = 0
    """Messages written to the recording."""
    bytes: int = 0
    sweeps: int = 0
    """Sweep markers written (finished sweeps)."""
    in_sweep: int = 0
    """Colour frames written since the last sweep marker (the sweep in progress)."""
    duplicates: int = 0
    """Messages skipped because the recording has them already."""
    reconnects: int = 0
    clock_jumps: int = 0
    topics: tuple[str, ...] = ()
    """The topics subscribed to."""
    detail: str = ""
    """The last error or warning, one line."""


class _Ended(Exception):
    """The server said the recording is over."""


class StreamRecorder:
    """The state of one :func:`record_stream` (see the module docstring)."""

    def __init__(
        self,
        url: str,
        out_path: str | Path,
        stop_event: threading.Event,
        on_status: Callable[[StreamStatus], None] | None = None,
        *,
        topics: str | Mapping[str, str] | None = None,
        connect_tries: int = 6,
        max_backoff_s: float = 5.0,
        discover_timeout_s: float = 10.0,
        give_up_s: float | None = None,
        handshake_timeout_s: float = 5.0,
        message_timeout_s: float = 10.0,
    ) -> None:
        self.url = protocol.check_url(url)
        self.path = Path(out_path)
        if self.path.exists():
            raise HcvizError(f"{self.path}: exists already; record the stream into a new file")
        self.stop_event = stop_event
        self.on_status = on_status
        self.override = parse_topics(topics)
        self.connect_tries = max(1, int(connect_tries))
        self.max_backoff_s = float(max_backoff_s)
        self.discover_timeout_s = float(discover_timeout_s)
        self.give_up_s = give_up_s
        self.handshake_timeout_s = float(handshake_timeout_s)
        self.message_timeout_s = float(message_timeout_s)
        self.status = StreamStatus("connecting", self.url, self.path)
        self.choice: TopicChoice | None = None
        self._role_of: dict[str, str] = {}
        self._writer: RecordingWriter | None = None
        self._seen: dict[tuple[str, int, int, int], None] = {}
        self._last_t: dict[str, int] = {}
        self._last_report = 0.0
        self._last_good: float | None = None
        """When the last decodable message came (or the first connection opened)."""
        self._bad_since_good = 0
        """Undecodable frames, and connections that ended without a decodable one, since then."""

    # -- status -------------------------------------------------------------------------------

    def _report(self, force: bool = True, **changes: Any) -> None:
        if changes:
            self.status = replace(self.status, **changes)
        now = time.monotonic()
        if self.on_status is not None and (force or now - self._last_report >= 0.2):
            self._last_report = now
            self.on_status(self.status)

    def _warn(self, line: str) -> None:
        print(f"hcviz: warning: {self.url}: {line}", file=sys.stderr, flush=True)
        self._report(detail=line)

    # -- recording ----------------------------------------------------------------------------

    def _write(self, ch: protocol.AdvertisedChannel, log_time: int, payload: memoryview) -> None:
        data = bytes(payload)
        key = (ch.topic, log_time, len(data), zlib.crc32(data))
        if key in self._seen:
            self._report(False, duplicates=self.status.duplicates + 1)
            return
        self._seen[key] = None
        if len(self._seen) > DEDUP_CAP:
            del self._seen[next(iter(self._seen))]
        last = self._last_t.get(ch.topic)
        jumps = self.status.clock_jumps
        if last is not None and log_time < last:
            jumps += 1
            self._warn(
                f"the clock jumped back {(last - log_time) / 1e9:.3f} s on {ch.topic}; recorded as it came"
            )
        self._last_t[ch.topic] = log_time
        w = self._open_writer()
        schema_text = ch.schema.encode() if ch.schema else None
        is_marker = self._role_of.get(ch.topic) == "sweep"
        if is_marker:
            w.end_chunk()
        w.write_serialized(ch.topic, ch.message_type, data, log_time, schema_text=schema_text)
        if is_marker:
            w.end_chunk()
        st = self.status
        self._report(
            is_marker,
            messages=st.messages + 1,
            bytes=st.bytes + len(data),
            sweeps=st.sweeps + (1 if is_marker else 0),
            in_sweep=0 if is_marker else st.in_sweep + (self._role_of.get(ch.topic) == "colour"),
            clock_jumps=jumps,
        )

    def _open_writer(self) -> RecordingWriter:
        """The recording, created at the first subscription (its header on disk at once, so that a
        follower can open it)."""
        if self._writer is None:
            self._writer = RecordingWriter(
                self.path, custom={"format": "hcviz-stream-recording", "source": self.url}
            )
            self._writer.end_chunk()
        return self._writer

    def close(self) -> None:
        """Close the recording (summary and metadata written); warn about a sweep left open."""
        if self._writer is not None:
            self._writer.close()
        if self.choice is not None and self.choice.sweep and self.status.in_sweep:
            self._warn(
                f"{self.status.in_sweep} frames came after the last sweep marker: a sweep still "
                f"open when recording ended; they are in {self.path} but it is no sweep of the recording"
            )
        self._report(state="closed")

    # -- one connection -----------------------------------------------------------------------

    def _choose(self, channels: dict[int, protocol.AdvertisedChannel]) -> None:
        ros2 = {c.topic: c.message_type for c in channels.values() if c.ros2}
        choice = choose_topics(ros2, None, self.override, where=self.url)
        if self.choice is not None:  # keep what was chosen; take roles opened since
            for role, topics in choice.roles().items():
                if role not in self.choice.roles():
                    setattr(self.choice, role, topics if role in ("tf", "tf_static") else topics[0])
        else:
            self.choice = choice
        self._role_of = {t: role for role, ts in self.choice.roles().items() for t in ts}
        self._report(topics=tuple(sorted(self._role_of)))

    async def _drain(self, ws: Any, subs: dict[int, protocol.AdvertisedChannel]) -> None:
        """Take the messages still in flight when the end-of-recording status came (the server's
        status and data travel apart): until the socket is quiet for 0.2 s, at most 2 s."""
        end = time.monotonic() + 2.0
        while time.monotonic() < end:
            try:
                frame = await asyncio.wait_for(ws.recv(), 0.2)
            except TimeoutError:
                return
            if isinstance(frame, bytes):
                got = protocol.message_data(frame)
                if got is not None and got[0] in subs:
                    self._write(subs[got[0]], got[1], got[2])

    async def _session(self, ws: Any) -> None:
        channels: dict[int, protocol.AdvertisedChannel] = {}
        subs: dict[int, protocol.AdvertisedChannel] = {}
        subscribed: set[int] = set()
        next_sub = 1
        t0 = time.monotonic()
        problem = ""
        while not self.stop_event.is_set():
            self._check_messages()
            try:
                frame = await asyncio.wait_for(ws.recv(), 0.2)
            except TimeoutError:
                frame = None
            if isinstance(frame, bytes):
                got = protocol.message_data(frame)
                if got is None and frame[:1] not in _OTHER_BINARY_OPS:
                    self._bad_since_good += 1
                    continue
                self._decodable()
                if got is not None and got[0] in subs:
                    self._write(subs[got[0]], got[1], got[2])
                continue
            if isinstance(frame, str):
                msg = protocol.parse_json(frame)
                op = msg.get("op")
                try:
                    if op == "advertise":
                        for c in protocol.advertised(msg):
                            channels[c.id] = c
                    elif op == "unadvertise":
                        for cid in [int(c) for c in msg.get("channelIds") or []]:
                            channels.pop(cid, None)
                            subscribed.discard(cid)
                    elif op == "status":
                        if msg.get("id") == END_STATUS_ID:
                            await self._drain(ws, subs)
                            raise _Ended()
                        if int(msg.get("level", 0) or 0) >= 1:
                            self._warn(f"server says: {str(msg.get('message', ''))[:200]}")
                except (TypeError, ValueError, AttributeError):
                    op = None  # a frame with the right op and the wrong fields
                if not op:
                    self._bad_since_good += 1
                    continue
                self._decodable()
                if op in ("advertise", "unadvertise"):
                    try:
                        self._choose(channels)
                        problem = ""
                    except RecordingError as e:
                        problem = str(e)
                    wanted = [
                        c for c in channels.values() if c.topic in self._role_of and c.id not in subscribed
                    ]
                    if wanted:
                        pairs = []
                        for c in wanted:
                            subs[next_sub] = c
                            subscribed.add(c.id)
                            pairs.append((next_sub, c.id))
                            next_sub += 1
                        await ws.send(protocol.subscribe(pairs))
                        self._open_writer()
            if self.choice is None and time.monotonic() - t0 > self.discover_timeout_s:
                raise HcvizError(problem or f"{self.url}: the server advertised no channels")

    def _decodable(self) -> None:
        self._last_good = time.monotonic()
        self._bad_since_good = 0

    def _check_messages(self) -> None:
        """One line when only undecodable frames, or connections that ended without a decodable
        message, came for ``message_timeout_s`` (a quiet stream is left alone)."""
        if (
            self._bad_since_good
            and self._last_good is not None
            and time.monotonic() - self._last_good > self.message_timeout_s
        ):
            raise HcvizError(
                f"{self.url}: no decodable message in {self.message_timeout_s:g} s "
                f"({self._bad_since_good} frames that are not Foxglove WebSocket messages, or connections "
                f"closed without one); is a Foxglove WebSocket server (foxglove_bridge, hcviz "
                f"serve-recording) listening there?"
            )

    async def _accepts_connections(self) -> bool:
        """Whether the URL's host accepts a TCP connection (within a second)."""
        parts = urlsplit(self.url)
        try:
            _reader, writer = await asyncio.wait_for(
                asyncio.open_connection(parts.hostname, parts.port or protocol.DEFAULT_PORT), 1.0
            )
        except (OSError, TimeoutError):
            return False
        writer.close()
        return True

    # -- the whole recording ------------------------------------------------------------------

    async def _wait(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while not self.stop_event.is_set() and time.monotonic() < end:
            await asyncio.sleep(min(0.05, max(0.0, end - time.monotonic())))

    async def run(self) -> Path:
        """Connect, record, reconnect until the stream ends or ``stop_event`` is set."""
        from websockets.asyncio.client import connect
        from websockets.exceptions import ConnectionClosed, InvalidHandshake, InvalidURI
        from websockets.typing import Subprotocol

        failures = 0
        connected_once = False
        lost_at: float | None = None
        first_try = time.monotonic()
        why = ""
        while not self.stop_event.is_set():
            try:
                async with connect(
                    self.url,
                    subprotocols=[Subprotocol(p) for p in protocol.SUBPROTOCOLS],
                    max_size=None,
                    compression=None,
                    open_timeout=self.handshake_timeout_s,
                    ping_interval=20,
                ) as ws:
                    failures = 0
                    lost_at = None
                    if connected_once:
                        self._report(state="connected", reconnects=self.status.reconnects + 1)
                    else:
                        self._report(state="connected")
                    connected_once = True
                    opened = time.monotonic()
                    self._last_good = self._last_good or opened
                    try:
                        await self._session(ws)
                    finally:
                        if self._last_good < opened:  # this connection brought nothing decodable
                            self._bad_since_good += 1
                    return self.path  # stopped
            except _Ended:
                self._report(state="ended")
                return self.path
            except InvalidURI as e:
                raise HcvizError(f"{self.url}: not a WebSocket URL ({e})") from None
            except TimeoutError as e:
                why = f"{type(e).__name__}: {e}".strip().rstrip(":")
                if not connected_once and await self._accepts_connections():
                    raise HcvizError(
                        f"{self.url}: no WebSocket handshake within {self.handshake_timeout_s:g} s: "
                        "something accepts connections there but does not answer as a WebSocket "
                        "server (is it the Foxglove WebSocket port?)"
                    ) from None
            except (OSError, InvalidHandshake, ConnectionClosed) as e:
                why = f"{type(e).__name__}: {e}".strip().rstrip(":")
            if self.stop_event.is_set():
                break
            self._check_messages()
            failures += 1
            if not connected_once and failures >= self.connect_tries:
                raise HcvizError(
                    f"{self.url}: cannot connect after {failures} tries over "
                    f"{time.monotonic() - first_try:.1f} s ({why}); is a Foxglove WebSocket server "
                    f"(foxglove_bridge, hcviz serve-recording) listening there?"
                )
            now = time.monotonic()
            lost_at = lost_at or now
            if connected_once and self.give_up_s is not None and now - lost_at > self.give_up_s:
                self._warn(f"no connection for {now - lost_at:.0f} s; recording ended ({why})")
                break
            delay = min(self.max_backoff_s, 0.25 * 2 ** (failures - 1))
            self._report(state="reconnecting" if connected_once else "connecting", detail=why)
            await self._wait(delay)
        return self.path


def record_stream(
    url: str,
    out_path: str | Path,
    stop_event: threading.Event,
    on_status: Callable[[StreamStatus], None] | None = None,
    **options: Any,
) -> Path:
    """Record the Foxglove WebSocket stream at ``url`` (``ws://HOST:PORT``) into the new MCAP
    recording ``out_path`` until the stream ends (the server's end-of-recording status) or
    ``stop_event`` is set; returns ``out_path``. Blocks: run it in a thread to follow the file.

    ``on_status`` gets a :class:`StreamStatus` (connected / reconnecting / messages / sweeps).
    ``options``: ``topics`` (role overrides, as ``--topics``), ``connect_tries`` (6),
    ``max_backoff_s`` (5), ``discover_timeout_s`` (10), ``give_up_s`` (None: reconnect until
    stopped), ``handshake_timeout_s`` (5), ``message_timeout_s`` (10) — see :class:`StreamRecorder`
    and the module docstring. Raises HcvizError (one line) for a malformed URL, a server that never
    answers, one that never completes the handshake or sends nothing decodable, or one without the
    topics hcviz needs; the recording written so far is closed and kept."""
    rec = StreamRecorder(url, out_path, stop_event, on_status, **options)
    try:
        return asyncio.run(rec.run())
    finally:
        rec.close()
