"""hcviz serve-recording → record_stream: a real foxglove-sdk server, the real client, real files."""

from __future__ import annotations

import json
import socket
import threading
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("foxglove")

from hcviz.cli import main  # noqa: E402
from hcviz.errors import HcvizError  # noqa: E402
from hcviz.live.client import StreamStatus, record_stream  # noqa: E402
from hcviz.live.server import RecordingServer  # noqa: E402
from hcviz.recording.chunks import ChunkScanner  # noqa: E402
from hcviz.recording.reader import RecordingReader  # noqa: E402
from hcviz.recording.types import StampedTransform  # noqa: E402
from hcviz.recording.writer import RecordingWriter  # noqa: E402
from hcviz_testkit.recordings import SyntheticSpec, write_synthetic_recording  # noqa: E402
from hcviz_testkit.replica import simulate_small_replica  # noqa: E402


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class Recording:
    """record_stream in a thread; its statuses and its result."""

    def __init__(self, url: str, out: Path, on_status: Callable[[StreamStatus], None] | None = None, **kw):
        self.out = out
        self.stop = threading.Event()
        self.statuses: list[StreamStatus] = []
        self.error: BaseException | None = None
        self._hook = on_status

        def status(st: StreamStatus) -> None:
            self.statuses.append(st)
            if self._hook is not None:
                self._hook(st)

        def run() -> None:
            try:
                record_stream(url, out, self.stop, status, **kw)
            except BaseException as e:  # noqa: BLE001 - re-raised by join()
                self.error = e

        self.thread = threading.Thread(target=run, daemon=True)
        self.thread.start()

    def join(self, timeout: float = 60) -> None:
        self.thread.join(timeout)
        if self.thread.is_alive():
            self.stop.set()
            self.thread.join(10)
            raise AssertionError(f"record_stream still running after {timeout} s: {self.statuses[-1:]}")
        if self.error is not None:
            raise self.error

    def states(self) -> list[str]:
        return [s.state for s in self.statuses]


def _same_sweeps(a: Path, b: Path) -> None:
    ra, rb = RecordingReader(a), RecordingReader(b)
    assert rb.sweep_index() == ra.sweep_index()
    for sa, sb in zip(ra.sweeps(), rb.sweeps(), strict=True):
        assert [f.stamp_ns for f in sb.frames] == [f.stamp_ns for f in sa.frames]
        for fa, fb in zip(sa.frames, sb.frames):
            assert np.array_equal(fa.color, fb.color)
            assert np.array_equal(fa.depth, fb.depth, equal_nan=True)
            assert np.allclose(fa.T_map_camera, fb.T_map_camera)


def test_served_recording_recorded_has_the_same_sweeps_and_regions(tmp_path: Path) -> None:
    rec = simulate_small_replica(tmp_path / "replica.mcap", sweeps=2, width=160, height=120, workers=1)
    out = tmp_path / "streamed.mcap"
    with RecordingServer(rec, port=0, rate=20, max_gap_s=0.2) as server:
        rs = Recording(server.url, out)
        rs.join()
        assert server.finished.is_set()
    assert rs.states()[-2:] == ["ended", "closed"] and rs.statuses[-1].sweeps == 2
    _same_sweeps(rec, out)
    regions = []
    for r, d in ((rec, "a"), (out, "b")):
        assert main(["process", str(r), "--out", str(tmp_path / d)]) == 0
        regions.append(json.loads((tmp_path / d / "regions.geojson").read_text()))
    assert regions[0]["features"], "the replica's 2 sweeps give regions (else the comparison says nothing)"
    assert regions[1] == regions[0]


def test_stream_cut_mid_sweep_then_resumed_loses_no_finished_sweep(tmp_path: Path) -> None:
    rec = tmp_path / "a.mcap"
    write_synthetic_recording(rec, SyntheticSpec(n_sweeps=4, frames_per_sweep=6, frame_dt_ns=200_000_000))
    port = _free_port()
    mid_sweep = threading.Event()

    def watch(st: StreamStatus) -> None:
        if st.sweeps >= 1 and st.in_sweep >= 2:  # two frames into the second sweep
            mid_sweep.set()

    first = RecordingServer(rec, port=port, rate=1, max_gap_s=0.3).start()
    try:
        rs = Recording(f"ws://127.0.0.1:{port}", tmp_path / "b.mcap", watch)
        assert mid_sweep.wait(30), rs.statuses[-1:]
    finally:
        first.stop()  # the stream cuts in the middle of a sweep
    cut = rs.statuses[-1]
    assert 1 <= cut.sweeps < 4 and cut.in_sweep > 0
    with RecordingServer(rec, port=port, rate=20, max_gap_s=0.3):  # it comes back (from the start)
        rs.join()
    states = rs.states()
    assert "reconnecting" in states and states[-2:] == ["ended", "closed"]
    assert rs.statuses[-1].reconnects == 1 and rs.statuses[-1].duplicates > 0  # what it had was skipped
    _same_sweeps(rec, tmp_path / "b.mcap")


def test_recording_stopped_mid_sweep_keeps_every_finished_sweep(tmp_path: Path, capsys) -> None:
    rec = tmp_path / "a.mcap"
    write_synthetic_recording(rec, SyntheticSpec(n_sweeps=4, frames_per_sweep=6, frame_dt_ns=200_000_000))
    out = tmp_path / "b.mcap"
    with RecordingServer(rec, port=0, rate=1, max_gap_s=0.3) as server:
        stop_now: list[threading.Event] = []
        seen_by_follower: list[tuple[int, int]] = []

        def watch(st: StreamStatus) -> None:
            if st.sweeps and (not seen_by_follower or seen_by_follower[-1][0] != st.sweeps):
                # the moment a marker is written, a reader of the growing file has that sweep
                seen_by_follower.append((st.sweeps, len(RecordingReader(out).sweep_index())))
            if st.sweeps >= 2 and st.in_sweep >= 3 and stop_now:
                stop_now[0].set()

        rs = Recording(server.url, out, watch)
        stop_now.append(rs.stop)
        rs.join()
    assert "a sweep still open when recording ended" in capsys.readouterr().err
    assert seen_by_follower and all(n == k for k, n in seen_by_follower), seen_by_follower
    got = RecordingReader(out)
    assert got.has_index  # closed properly
    want = RecordingReader(rec).sweep_index()
    assert got.sweep_index() == want[: rs.statuses[-1].sweeps] and len(got.sweep_index()) >= 2
    assert [len(s.frames) for s in got.sweeps()] == [6] * len(got.sweep_index())


def test_a_late_subscriber_still_records_tf_static_and_map(tmp_path: Path) -> None:
    rec = tmp_path / "a.mcap"
    write_synthetic_recording(rec, SyntheticSpec(n_sweeps=4, frames_per_sweep=3, frame_dt_ns=200_000_000))
    two_sweeps = threading.Event()
    with RecordingServer(rec, port=0, rate=1, max_gap_s=0.3) as server:
        early = Recording(server.url, tmp_path / "early.mcap", lambda st: st.sweeps >= 2 and two_sweeps.set())
        assert two_sweeps.wait(30)
        late = Recording(server.url, tmp_path / "late.mcap")  # /map and /tf_static went out long ago
        early.join()
        late.join()
    original = RecordingReader(rec)
    got = RecordingReader(tmp_path / "late.mcap")
    assert 0 < len(got.sweep_index()) < 4  # it missed the first sweeps …
    statics = got.static_transforms()  # … but has the latched topics
    assert [(p, c) for p, c, _m in statics] == [(p, c) for p, c, _m in original.static_transforms()]
    m_got, m_want = got.read_map(), original.read_map()
    assert m_got is not None and m_want is not None and np.array_equal(m_got.data, m_want.data)
    assert len(list(got.sweeps())) == len(got.sweep_index())  # and its sweeps have poses


def test_the_clock_jumping_back_is_a_warning_and_everything_is_recorded(tmp_path: Path, capsys) -> None:
    rec = tmp_path / "a.mcap"
    write_synthetic_recording(rec, SyntheticSpec(n_sweeps=1, frames_per_sweep=2))
    jump = tmp_path / "jump.mcap"
    with RecordingWriter(jump) as w:
        last = 0
        for schema, ch, msg in ChunkScanner(rec).stream_messages():
            assert schema is not None
            w.write_serialized(ch.topic, schema.name, msg.data, msg.log_time, schema_text=schema.data)
            last = max(last, msg.log_time)
        stamps = [last + 10**9, last - 30 * 10**9, last - 29 * 10**9]  # the robot's clock was reset
        for t in stamps:
            w.write_transforms([StampedTransform("map", "odom", np.eye(4), t)])
    with RecordingServer(jump, port=0, rate=50) as server:
        rs = Recording(server.url, tmp_path / "out.mcap")
        rs.join()
    err = capsys.readouterr().err
    assert "the clock jumped back 31.000 s on /tf" in err
    assert rs.statuses[-1].clock_jumps == 1  # once: the next stamp goes forward again
    got = [
        m.log_time for _s, ch, m in ChunkScanner(tmp_path / "out.mcap").stream_messages() if ch.topic == "/tf"
    ]
    assert all(t in got for t in stamps)


def test_nothing_listening_is_one_line_after_the_retries(tmp_path: Path) -> None:
    url = f"ws://127.0.0.1:{_free_port()}"
    states: list[str] = []
    with pytest.raises(HcvizError) as e:
        record_stream(
            url, tmp_path / "x.mcap", threading.Event(), lambda st: states.append(st.state), connect_tries=3
        )
    line = str(e.value)
    assert "\n" not in line and url in line and "cannot connect after 3 tries" in line
    assert states.count("connecting") == 2 and not (tmp_path / "x.mcap").exists()


@pytest.mark.parametrize("url", ["http://127.0.0.1:8765", "ws://", "ws://host:notaport", "127.0.0.1:8765"])
def test_a_malformed_url_is_one_line_at_once(tmp_path: Path, url: str) -> None:
    states: list[str] = []
    with pytest.raises(HcvizError) as e:
        record_stream(url, tmp_path / "x.mcap", threading.Event(), lambda st: states.append(st.state))
    assert "\n" not in str(e.value) and "ws://HOST:PORT" in str(e.value)
    assert states == []  # no try was made


def test_serve_recording_cli_bad_input_is_one_line(tmp_path: Path, capsys) -> None:
    assert main(["serve-recording", str(tmp_path / "missing.mcap"), "--port", "0"]) == 2
    assert "missing.mcap: no such recording" in capsys.readouterr().err
    rec = tmp_path / "a.mcap"
    write_synthetic_recording(rec, SyntheticSpec(n_sweeps=1, frames_per_sweep=1))
    assert main(["serve-recording", str(rec), "--rate", "0"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "--rate" in err and "must be" in err  # the CLI's range check


@pytest.mark.parametrize("fmt", ["rosbag2-sqlite3", "ros1-noetic"])
def test_serve_recording_plays_bags_too(tmp_path: Path, fmt: str) -> None:
    from rosbags.convert import convert
    from rosbags.typesys import Stores, get_typestore

    from hcviz.recording.open import open_recording

    rec = tmp_path / "a.mcap"
    write_synthetic_recording(rec, SyntheticSpec(n_sweeps=2, frames_per_sweep=3))
    if fmt == "rosbag2-sqlite3":
        bag, ts = tmp_path / "bag2", None
    else:  # ROS 1 serialisation and the Noetic definitions (CameraInfo D, K, R, P): converted to CDR
        bag, ts = tmp_path / "a.bag", get_typestore(Stores.ROS1_NOETIC)
    convert([rec], bag, "sqlite3", 8, None, "file", None, ts, [], [], [], [])
    with RecordingServer(bag, port=0, rate=50, max_gap_s=0.2) as server:
        rs = Recording(server.url, tmp_path / "out.mcap")
        rs.join()
    want, got = open_recording(rec), open_recording(tmp_path / "out.mcap")
    assert [(i.sweep_id, i.start_ns, i.end_ns) for i in got.sweep_index()] == [
        (i.sweep_id, i.start_ns, i.end_ns) for i in want.sweep_index()
    ]
    for sa, sb in zip(want.sweeps(), got.sweeps(), strict=True):
        assert [f.stamp_ns for f in sb.frames] == [f.stamp_ns for f in sa.frames]
        assert all(np.allclose(fa.T_map_camera, fb.T_map_camera) for fa, fb in zip(sa.frames, sb.frames))


def test_recorder_killed_mid_stream_leaves_a_readable_file_with_every_finished_sweep(tmp_path: Path) -> None:
    import os
    import signal
    import subprocess
    import sys
    import time

    from hcviz.errors import RecordingError

    rec = tmp_path / "a.mcap"
    write_synthetic_recording(rec, SyntheticSpec(n_sweeps=6, frames_per_sweep=4, frame_dt_ns=250_000_000))
    out = tmp_path / "b.mcap"
    root = Path(__file__).resolve().parents[2]
    env = {**os.environ, "PYTHONPATH": str(root)}
    with RecordingServer(rec, port=0, rate=1, max_gap_s=0.3) as server:
        proc = subprocess.Popen(
            [sys.executable, "-m", "hcviz.cli", "record-stream", server.url, "--out", str(out)],
            env=env,
            stderr=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
        )
        try:
            deadline = time.monotonic() + 60
            n = 0
            while time.monotonic() < deadline and n < 2:
                time.sleep(0.2)
                try:
                    n = len(RecordingReader(out).sweep_index())  # the growing file, as a follower reads it
                except RecordingError:
                    pass  # not there yet
            assert n >= 2, "the recording never showed two finished sweeps"
        finally:
            proc.send_signal(signal.SIGKILL)
            proc.wait(10)
    got = RecordingReader(out)
    assert not got.has_index  # it never closed …
    index = got.sweep_index()
    want = RecordingReader(rec).sweep_index()
    assert len(index) >= 2 and index == want[: len(index)]
    sweeps = []
    try:
        for s in got.sweeps():
            sweeps.append(s)
    except RecordingError:
        pass  # … and breaks off after its last whole chunk
    assert [len(s.frames) for s in sweeps] == [4] * len(index)  # every finished sweep, whole


def test_serve_recording_cli_streams_and_exits_at_the_end(tmp_path: Path) -> None:
    import os
    import re
    import subprocess
    import sys

    rec = tmp_path / "a.mcap"
    write_synthetic_recording(rec, SyntheticSpec(n_sweeps=2, frames_per_sweep=3))
    root = Path(__file__).resolve().parents[2]
    cmd = [sys.executable, "-m", "hcviz.cli", "serve-recording", str(rec), "--port", "0", "--rate", "50"]
    cmd += ["--max-gap", "0.2", "--exit-at-end"]
    proc = subprocess.Popen(
        cmd, env={**os.environ, "PYTHONPATH": str(root)}, stderr=subprocess.PIPE, text=True
    )
    try:
        assert proc.stderr is not None
        first = proc.stderr.readline()
        found = re.search(r"on (ws://127\.0\.0\.1:\d+) ", first)
        assert found, first  # loopback unless told, the port it took printed
        rs = Recording(found.group(1), tmp_path / "b.mcap")
        rs.join()
        assert proc.wait(30) == 0
        assert "played to the end" in proc.stderr.read()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)
    _same_sweeps(rec, tmp_path / "b.mcap")


def test_a_client_after_the_end_gets_the_latched_topics_and_the_end(tmp_path: Path) -> None:
    rec = tmp_path / "a.mcap"
    write_synthetic_recording(rec, SyntheticSpec(n_sweeps=2, frames_per_sweep=2))
    with RecordingServer(rec, port=0, rate=100, max_gap_s=0.1, wait_for_subscriber=False) as server:
        assert server.wait(30)  # played to nobody
        rs = Recording(server.url, tmp_path / "late.mcap")
        rs.join()  # it ends: the server tells it the recording is over
    assert rs.states()[-2:] == ["ended", "closed"]
    topics = {ch.topic for _s, ch, _m in ChunkScanner(tmp_path / "late.mcap").stream_messages()}
    assert topics == {"/tf_static", "/map"}


class _BadServer:
    """A real server on a loopback port that is no Foxglove WebSocket server: ``garbage-close``
    answers the handshake, sends frames that are not protocol messages and closes (the client
    reconnects); ``garbage-stay`` sends such frames for ever; ``bad-fields`` sends frames with the
    right op and the wrong fields; ``no-handshake`` accepts TCP and never answers."""

    def __init__(self, mode: str) -> None:
        import asyncio

        from websockets.asyncio.server import serve

        self.mode = mode
        self.port = _free_port()
        started = threading.Event()
        self._loop = asyncio.new_event_loop()

        async def handler(ws) -> None:  # noqa: ANN001 - a websockets connection
            if mode == "garbage-close":
                await ws.send("not json")
                await ws.send(b"\x09\x00\x01")
                return
            bad = ('{"op": "unadvertise", "channelIds": ["x"]}', '{"op": "status", "level": "high"}')
            while True:
                await ws.send(bad[0] if mode == "bad-fields" else "{{{")
                await ws.send(bad[1] if mode == "bad-fields" else b"\x07junk")
                await asyncio.sleep(0.05)

        async def silent(reader, writer) -> None:  # noqa: ANN001 - asyncio streams
            await asyncio.sleep(3600)

        async def main() -> None:
            if mode == "no-handshake":
                server = await asyncio.start_server(silent, "127.0.0.1", self.port)
            else:
                server = await serve(handler, "127.0.0.1", self.port, subprotocols=["foxglove.sdk.v1"])
            started.set()
            async with server:
                await asyncio.sleep(3600)

        self._thread = threading.Thread(target=lambda: self._loop.run_until_complete(main()), daemon=True)
        self._thread.start()
        assert started.wait(10)

    @property
    def url(self) -> str:
        return f"ws://127.0.0.1:{self.port}"


@pytest.mark.parametrize("mode", ["garbage-close", "garbage-stay", "bad-fields"])
def test_a_server_that_sends_no_decodable_message_is_one_line(tmp_path: Path, mode: str) -> None:
    """Handshake answered, then only frames that are not Foxglove WebSocket messages (and, for
    ``garbage-close``, connection after connection): one line once nothing decodable came for
    ``message_timeout_s``, not reconnecting for ever."""
    import time

    server = _BadServer(mode)
    t0 = time.monotonic()
    rs = Recording(server.url, tmp_path / "x.mcap", message_timeout_s=1.5, discover_timeout_s=30)
    with pytest.raises(HcvizError) as e:
        rs.join(timeout=20)
    line = str(e.value)
    assert "\n" not in line and server.url in line and "no decodable message in 1.5 s" in line
    assert time.monotonic() - t0 < 10


def test_a_server_that_never_answers_the_handshake_is_one_line(tmp_path: Path) -> None:
    import time

    server = _BadServer("no-handshake")
    t0 = time.monotonic()
    with pytest.raises(HcvizError) as e:
        record_stream(server.url, tmp_path / "x.mcap", threading.Event(), handshake_timeout_s=1)
    line = str(e.value)
    assert "\n" not in line and server.url in line and "no WebSocket handshake within 1 s" in line
    assert time.monotonic() - t0 < 5  # not the 6 tries of 5 s each


@pytest.mark.parametrize(
    ("mode", "words"), [("garbage-close", "no decodable message"), ("no-handshake", "no WebSocket handshake")]
)
def test_record_stream_cli_against_a_bad_server_exits_2(
    tmp_path: Path, capsys, mode: str, words: str
) -> None:
    server = _BadServer(mode)
    rc: list[int] = []
    cli = threading.Thread(
        target=lambda: rc.append(main(["record-stream", server.url, "--out", str(tmp_path / "x.mcap")])),
        daemon=True,
    )
    cli.start()
    cli.join(40)
    assert rc == [2], "record-stream still running after 40 s" if not rc else rc
    err = [line for line in capsys.readouterr().err.splitlines() if "error" in line]
    assert len(err) == 1 and words in err[0] and server.url in err[0]
