"""Starting `hcviz demo` as a user does (a subprocess in its own process group, with the demo's
simulator beside it) and waiting for the URL it prints — shared by the demo browser test and the
demo benchmark."""

from __future__ import annotations

import os
import queue
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


class DemoProcess:
    """``hcviz demo --recording REC --port 0 ARGS…``; :meth:`wait_url` gives the page's URL,
    :meth:`stop` ends the demo and its simulator (SIGTERM to their process group)."""

    def __init__(self, recording: Path, *args: str) -> None:
        cmd = [sys.executable, "-m", "hcviz.cli", "demo", "--recording", str(recording), "--port", "0", *args]
        self.started = time.monotonic()
        self.proc = subprocess.Popen(
            cmd,
            env={**os.environ, "PYTHONPATH": str(ROOT)},
            stdout=subprocess.PIPE,
            stderr=subprocess.DEVNULL,
            text=True,
            start_new_session=True,
        )
        self._lines: queue.Queue[str] = queue.Queue()
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self._lines.put(line)

    def wait_url(self, timeout_s: float) -> str | None:
        """The URL the demo prints, or None when it did not within ``timeout_s`` of the start."""
        while time.monotonic() - self.started < timeout_s:
            try:
                m = re.search(r" at (http://\S+)", self._lines.get(timeout=0.2))
            except queue.Empty:
                if self.proc.poll() is not None:
                    return None
                continue
            if m:
                return m.group(1)
        return None

    def stop(self) -> None:
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGTERM)
        self.proc.wait(timeout=60)
