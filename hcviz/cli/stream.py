"""Foxglove WebSocket streams: `hcviz serve-recording`, `hcviz record-stream`, and a stream
recorded into a file as it arrives (what `process --follow ws://…` and `view ws://…` follow)."""

from __future__ import annotations

import sys
from pathlib import Path

from tyro.conf import Positional

from hcviz.cli.common import (
    check_ranges,
)
from hcviz.errors import HcvizError


def stream_name() -> str:
    from datetime import UTC, datetime

    return f"stream-{datetime.now(UTC).strftime('%Y%m%dT%H%M%SZ')}.mcap"


class StreamRecording:
    """A Foxglove WebSocket stream recorded into ``path`` by ``hcviz.live.client.record_stream`` in
    a thread (what `process --follow ws://…` and `view ws://…` follow)."""

    def __init__(self, url: str, path: Path, *, say_errors: bool = False) -> None:
        import threading

        from hcviz.live.client import record_stream

        self.url, self.path = url, Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.error: HcvizError | None = None
        self._stop = threading.Event()

        def run() -> None:
            try:
                record_stream(url, self.path, self._stop)
            except HcvizError as exc:
                self.error = exc
                if say_errors:  # the app keeps running: the error is said here
                    print(f"hcviz: error: {exc}", file=sys.stderr, flush=True)

        self._thread = threading.Thread(target=run, name="hcviz-record-stream", daemon=True)
        self._thread.start()
        print(f"hcviz: recording {url} into {self.path}", file=sys.stderr, flush=True)

    def alive(self) -> bool:
        return self._thread.is_alive()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=30)


def serve_recording(
    recording: Positional[Path],
    port: int = 8765,
    rate: float = 1.0,
    host: str = "127.0.0.1",
    loop: bool = False,
    max_gap: float | None = None,
    wait: bool = True,
    exit_at_end: bool = False,
) -> None:
    """Play a recording as a Foxglove WebSocket server (Foxglove Studio, `hcviz record-stream`).

    Every channel is advertised with its ROS 2 schema and CDR encoding as stored, every message
    sent as stored with its log time; a client that subscribes late still gets the latest /tf_static
    and /map. At the end a status message says so and the latched topics stay served (Ctrl-C
    stops). Needs foxglove-sdk (`pip install 'hcviz[foxglove]'`).

    Args:
        recording: The recording (MCAP of any writer, rosbag2 directory or .db3, ROS 1 .bag).
        port: Port to listen on (0: any free port; the URL is printed).
        rate: Playback speed, times the recording's own (1 = real time, 10 = ten times faster).
        host: Interface to bind (loopback unless told otherwise).
        loop: Play the recording again from the start when it ends.
        max_gap: Shorten idle gaps between messages to at most this many seconds of recording
            time (e.g. the hours between sweeps).
        wait: Start playing when the first client subscribes (--no-wait: at once).
        exit_at_end: Exit when the recording has been played.
    """
    from hcviz.live.server import serve_recording as serve

    check_ranges(port=port, rate=rate, max_gap=max_gap)
    serve(
        recording,
        host=host,
        port=port,
        rate=rate,
        loop=loop,
        max_gap_s=max_gap,
        wait_for_subscriber=wait,
        exit_at_end=exit_at_end,
    )


def record_stream(url: Positional[str], out: Path, topics: str | None = None) -> None:
    """Record a Foxglove WebSocket stream (a robot's foxglove_bridge, `hcviz serve-recording`) into
    a new MCAP recording until the stream ends or Ctrl-C; reconnects when the stream drops.

    Args:
        url: The server, `ws://HOST:PORT`.
        out: The recording to write (a new .mcap file).
        topics: Override the discovered topics: `colour=TOPIC,depth=TOPIC,info=TOPIC` (also
            depth_info, tf, tf_static, map, sweep, joints, waypoint).
    """
    import threading

    from hcviz.live.client import StreamStatus
    from hcviz.live.client import record_stream as record
    from hcviz.outputs import RECORDING, check_file

    check_file(out, RECORDING)
    last: list[str] = []

    def show(st: StreamStatus) -> None:
        if not last or last[-1] != st.state:
            print(
                f"hcviz: {st.url}: {st.state} ({st.messages} messages, {st.sweeps} sweeps)", file=sys.stderr
            )
            last.append(st.state)

    stop = threading.Event()
    try:
        path = record(url, out, stop, show, topics=topics)
    except KeyboardInterrupt:
        stop.set()
        path = Path(out)
    print(path)
