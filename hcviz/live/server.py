"""``hcviz serve-recording``: a recording played as a Foxglove WebSocket server (``foxglove-sdk``).

Every channel of the recording is advertised with its schema (``ros2msg``) and its encoding
(``cdr``) exactly as stored, and every message is sent byte for byte with its log time, at the
recording's own pace times ``rate`` (``max_gap_s`` shortens the idle gaps between sweeps), so that
Foxglove Studio (or the app, or ``hcviz process --follow ws://…``) sees what the robot sent.

* **Latched topics** (``/tf_static``, ``/map``, any channel offered transient-local): the latest
  message is re-sent when a client subscribes later, as a ROS 2 transient-local publisher does (to
  every subscriber of that channel: the SDK has no per-client send; repeats are harmless).
* **Start**: playback waits for the first subscriber (``wait_for_subscriber``), so that a client
  started with the server misses nothing; then it plays whether or not anyone listens.
* **End**: a status message with id :data:`END_STATUS_ID` tells clients that the recording is over
  (``record_stream`` closes its file then); it is repeated to clients that subscribe after the end.
  The server keeps serving the latched topics until stopped (``--exit-at-end`` stops it). ``loop``
  plays the recording again instead (the same log times again).
* The server's clock (the ``time`` capability) follows the recording, so Studio's timeline shows
  the recording's time.

Binds loopback unless told. ``foxglove-sdk`` is the ``foxglove`` extra (``pip install 'hcviz[foxglove]'``).
"""

from __future__ import annotations

import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any

from hcviz.errors import HcvizError
from hcviz.live.source import RecordedMessages

END_STATUS_ID = "hcviz.end-of-recording"
"""The id of the status message the server sends when the recording has been played to its end."""
SETTLE_S = 0.3
"""After the first subscription, playback starts once no new subscription came for this long (a
client subscribes to its channels in one burst)."""
SETTLE_MAX_S = 2.0
STOP_WAIT_S = 0.5
"""How long :meth:`RecordingServer.stop` waits for the SDK's server to wind down."""


def _foxglove() -> Any:
    try:
        import foxglove
    except ImportError as e:  # pragma: no cover - an install without the extra
        raise HcvizError(f"serve-recording needs foxglove-sdk: pip install 'hcviz[foxglove]' ({e})") from None
    return foxglove


@dataclass
class ServerCounters:
    """What a server has sent so far."""

    messages: int = 0
    bytes: int = 0
    loops: int = 0
    subscriptions: int = 0


class RecordingServer:
    """A recording served over the Foxglove WebSocket protocol (see the module docstring).

    ``start()`` binds and starts playback in a thread; ``stop()`` (or leaving the ``with`` block)
    closes it. ``port=0`` picks a free port (:attr:`port`, :attr:`url`)."""

    def __init__(
        self,
        recording: str | Path,
        *,
        host: str = "127.0.0.1",
        port: int = 8765,
        rate: float = 1.0,
        loop: bool = False,
        max_gap_s: float | None = None,
        wait_for_subscriber: bool = True,
        message_backlog: int | None = None,
    ) -> None:
        if not rate > 0 or rate == float("inf"):
            raise HcvizError(f"--rate {rate}: must be a finite number > 0 (1 = the recording's own speed)")
        if max_gap_s is not None and not max_gap_s >= 0:
            raise HcvizError(f"--max-gap {max_gap_s}: must be >= 0 seconds")
        if not 0 <= int(port) <= 65535:
            raise HcvizError(f"--port {port}: must be in 0..65535")
        self.recording = Path(recording)
        self.source = RecordedMessages(self.recording)
        self.host = host
        self.requested_port = int(port)
        self.rate = float(rate)
        self.loop = loop
        self.max_gap_ns = None if max_gap_s is None else int(max_gap_s * 1e9)
        self.wait_for_subscriber = wait_for_subscriber
        self.message_backlog = message_backlog
        self.counters = ServerCounters()
        self.finished = threading.Event()
        """Set when the recording has been played to its end (never with ``loop``)."""
        self._stop = threading.Event()
        self._first_sub = threading.Event()
        self._last_sub = 0.0
        self._end_due: float | None = None
        self._latest: dict[int, tuple[bytes, int]] = {}
        self._channels: dict[int, Any] = {}
        self._by_id: dict[int, int] = {}
        self._server: Any = None
        self._ctx: Any = None
        self._thread: threading.Thread | None = None
        self.error: BaseException | None = None

    # -- the SDK's listener -------------------------------------------------------------------

    def on_subscribe(self, client: Any, channel: Any) -> None:
        """A client subscribed: re-send a latched channel's latest message, and the
        end-of-recording status when the recording is over."""
        self.counters.subscriptions += 1
        self._last_sub = time.monotonic()
        self._first_sub.set()
        key = self._by_id.get(int(channel.id))
        if key is not None and key in self._latest:
            data, log_time = self._latest[key]
            # to every subscriber of the channel (repeats are harmless: hcviz's client skips
            # them, a viewer redraws the same latched state). Not ``sink_id=client.id``: a client id
            # is not a sink id — once another sink (an MCAP writer) existed in the process, that
            # message went nowhere.
            self._channels[key].log(data, log_time=log_time)
        if self.finished.is_set():  # told once its subscriptions have settled (see _play)
            self._end_due = time.monotonic() + SETTLE_S

    def on_unsubscribe(self, client: Any, channel: Any) -> None:
        return None

    # -- lifecycle ----------------------------------------------------------------------------

    def start(self) -> RecordingServer:
        """Advertise the channels, bind, and start playback in a thread."""
        fg = _foxglove()
        from foxglove.websocket import Capability

        ctx = self._ctx = fg.Context()  # kept: the server holds its context only weakly
        try:
            self._server = fg.start_server(
                name=f"hcviz serve-recording {self.recording.name}",
                host=self.host,
                port=self.requested_port,
                capabilities=[Capability.Time],
                server_listener=self,
                context=ctx,
                message_backlog_size=self.message_backlog,
            )
        except Exception as e:  # noqa: BLE001 - e.g. the port is taken: one line
            raise HcvizError(
                f"cannot serve on {self.host}:{self.requested_port} ({type(e).__name__}: {e})"
            ) from None
        # channels made after the server joined the context: it advertises them (ones made before
        # are not advertised by foxglove-sdk 0.30)
        for key, sc in self.source.channels.items():
            schema = (
                fg.Schema(name=sc.schema_name, encoding=sc.schema_encoding, data=sc.schema_data)
                if sc.schema_name
                else None
            )
            try:
                ch = fg.Channel(
                    sc.topic,
                    schema=schema,
                    message_encoding=sc.message_encoding,
                    context=ctx,
                    metadata={str(k): str(v) for k, v in sc.metadata.items()},
                )
            except Exception as e:  # noqa: BLE001 - a channel the SDK refuses: served without it
                print(f"hcviz: warning: {self.recording}: {sc.topic} not served ({e})", file=sys.stderr)
                continue
            self._channels[key] = ch
            self._by_id[int(ch.id())] = key
        self._thread = threading.Thread(target=self._run, name="hcviz-serve-recording", daemon=True)
        self._thread.start()
        return self

    @property
    def port(self) -> int:
        """The port the server listens on."""
        return int(self._server.port) if self._server is not None else self.requested_port

    @property
    def url(self) -> str:
        """``ws://HOST:PORT`` of the server."""
        return f"ws://{self.host}:{self.port}"

    def stop(self) -> None:
        """Stop playback and the server (clients see the connection close).

        foxglove-sdk's ``stop`` waits for every connection to end, one still in its opening
        handshake included (a half-open socket: for ever); it is waited for at most
        :data:`STOP_WAIT_S` seconds and goes on in the background, so that Ctrl-C exits at once."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=10)
        server, self._server = self._server, None
        if server is not None:
            stopper = threading.Thread(target=server.stop, name="hcviz-serve-recording-stop", daemon=True)
            stopper.start()
            stopper.join(STOP_WAIT_S)
        for ch in self._channels.values():
            ch.close()
        self._channels.clear()

    def wait(self, timeout: float | None = None) -> bool:
        """Wait until the recording has been played to its end; whether it has."""
        return self.finished.wait(timeout)

    def __enter__(self) -> RecordingServer:
        return self.start()

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.stop()

    # -- playback -----------------------------------------------------------------------------

    def _announce_end(self) -> None:
        fg = _foxglove()
        if self._server is not None:
            self._server.publish_status(
                f"end of recording {self.recording.name}", fg.StatusLevel.Info, id=END_STATUS_ID
            )

    def _sleep_until(self, deadline: float) -> bool:
        """Sleep until ``deadline`` (monotonic); False when stopped meanwhile."""
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                return not self._stop.is_set()
            if self._stop.wait(min(left, 0.1)):
                return False

    def _wait_for_subscriber(self) -> bool:
        while not self._first_sub.wait(0.1):
            if self._stop.is_set():
                return False
        t0 = time.monotonic()
        while time.monotonic() - self._last_sub < SETTLE_S and time.monotonic() - t0 < SETTLE_MAX_S:
            if self._stop.wait(0.05):
                return False
        return True

    def _run(self) -> None:
        try:
            self._play()
        except Exception as e:  # noqa: BLE001 - reported by the caller (serve_recording)
            self.error = e
            self._stop.set()

    def _play(self) -> None:
        if self.wait_for_subscriber and not self._wait_for_subscriber():
            return
        wall0 = time.monotonic()
        virtual_ns = 0  # recording time played so far (gaps shortened to max_gap)
        prev: int | None = None
        last_clock = 0.0
        while True:
            for key, log_time, data in self.source.messages():
                if prev is not None and log_time > prev:
                    step = log_time - prev
                    virtual_ns += step if self.max_gap_ns is None else min(step, self.max_gap_ns)
                prev = log_time if prev is None else max(prev, log_time)
                if not self._sleep_until(wall0 + virtual_ns / 1e9 / self.rate):
                    return
                ch = self._channels.get(key)
                if ch is None:
                    continue
                if self.source.channels[key].latched:
                    self._latest[key] = (data, log_time)
                ch.log(data, log_time=log_time)
                self.counters.messages += 1
                self.counters.bytes += len(data)
                now = time.monotonic()
                if now - last_clock > 0.1 and self._server is not None:
                    self._server.broadcast_time(prev)
                    last_clock = now
            self.counters.loops += 1
            if not self.loop:
                break
        self.finished.set()
        self._announce_end()
        while not self._stop.wait(0.05):  # clients subscribing after the end are told it too
            if self._end_due is not None and time.monotonic() >= self._end_due:
                self._end_due = None
                self._announce_end()


def serve_recording(
    recording: str | Path,
    *,
    host: str = "127.0.0.1",
    port: int = 8765,
    rate: float = 1.0,
    loop: bool = False,
    max_gap_s: float | None = None,
    wait_for_subscriber: bool = True,
    exit_at_end: bool = False,
    stop: threading.Event | None = None,
) -> ServerCounters:
    """Serve ``recording`` until stopped (Ctrl-C, ``stop``), or until its end with ``exit_at_end``;
    prints where it listens and what it played. Returns the counters."""
    stop = stop or threading.Event()
    server = RecordingServer(
        recording,
        host=host,
        port=port,
        rate=rate,
        loop=loop,
        max_gap_s=max_gap_s,
        wait_for_subscriber=wait_for_subscriber,
    )
    with server:
        print(
            f"hcviz: serving {server.recording} on {server.url} (Foxglove WebSocket; rate {rate:g}x"
            f"{', looped' if loop else ''}{'; waiting for a subscriber' if wait_for_subscriber else ''})",
            file=sys.stderr,
            flush=True,
        )
        announced = False
        try:
            while not stop.wait(0.2):
                if server.error is not None:
                    raise HcvizError(f"{server.recording}: playback failed ({server.error})")
                if server.finished.is_set() and not announced:
                    announced = True
                    c = server.counters
                    print(
                        f"hcviz: {server.recording}: played to the end ({c.messages} messages, "
                        f"{c.bytes / 1e6:.1f} MB){'' if exit_at_end else '; serving the latched topics until Ctrl-C'}",
                        file=sys.stderr,
                        flush=True,
                    )
                    if exit_at_end:
                        time.sleep(0.5)  # let the clients take the end-of-recording status
                        break
        except KeyboardInterrupt:
            pass
    return server.counters
