"""Ctrl-C ends the long-running commands within 2 s: real subprocesses (``python -m hcviz.cli``),
real half-open TCP connections to their servers (connected, never a byte sent), a real SIGINT."""

from __future__ import annotations

import re
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest

from hcviz_testkit.recordings import SyntheticSpec, write_synthetic_recording

EXIT_WITHIN_S = 2.0


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    rec = tmp_path_factory.mktemp("sigint") / "a.mcap"
    write_synthetic_recording(rec, SyntheticSpec(n_sweeps=3, frames_per_sweep=3))
    return rec


class Command:
    """``hcviz ARGS`` in a subprocess; its output lines collected as they come."""

    def __init__(self, *args: str, cwd: Path | None = None) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "hcviz.cli", *args],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            cwd=cwd,
        )
        self.lines: list[str] = []
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.append(line.rstrip("\n"))

    def wait_for(self, pattern: str, timeout: float = 120) -> re.Match[str]:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for line in list(self.lines):
                if m := re.search(pattern, line):
                    return m
            assert self.proc.poll() is None, f"exited ({self.proc.returncode}): {self.lines[-10:]}"
            time.sleep(0.1)
        raise AssertionError(f"no line matching {pattern!r} within {timeout} s: {self.lines[-10:]}")

    def interrupt(self) -> tuple[int, float]:
        """SIGINT; the exit status and the seconds it took to exit (killed after 30 s)."""
        t0 = time.monotonic()
        self.proc.send_signal(signal.SIGINT)
        try:
            rc = self.proc.wait(30)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
            return -9, time.monotonic() - t0
        return rc, time.monotonic() - t0


@contextmanager
def half_open(port: int, n: int = 20) -> Iterator[list[socket.socket]]:
    """``n`` connections to ``port`` that never send a byte."""
    socks = [socket.create_connection(("127.0.0.1", port), timeout=10) for _ in range(n)]
    try:
        time.sleep(0.5)  # accepted, waiting for their requests
        yield socks
    finally:
        for s in socks:
            s.close()


def test_sigint_ends_serve_recording_with_half_open_connections(recording: Path) -> None:
    pytest.importorskip("foxglove")
    cmd = Command("serve-recording", str(recording), "--port", "0", "--loop")
    port = int(cmd.wait_for(r"on ws://127\.0\.0\.1:(\d+) ").group(1))
    with half_open(port):
        rc, took = cmd.interrupt()
    assert rc != -9 and took < EXIT_WITHIN_S, f"exit status {rc} after {took:.1f} s: {cmd.lines[-5:]}"
    assert not any("Traceback" in line for line in cmd.lines), cmd.lines


def test_sigint_ends_view_with_half_open_connections(recording: Path) -> None:
    cmd = Command("view", str(recording), "--port", "0")
    port = int(cmd.wait_for(r"at http://127\.0\.0\.1:(\d+)/\?token=").group(1))
    # (once perception has run: Ctrl-C lets the sweep in progress finish, and while the detector
    # loads, the load)
    cmd.wait_for(r"3/3")
    with half_open(port):
        rc, took = cmd.interrupt()
    assert rc != -9 and took < EXIT_WITHIN_S, f"exit status {rc} after {took:.1f} s: {cmd.lines[-5:]}"
    assert not any("Traceback" in line for line in cmd.lines), cmd.lines[-20:]
