"""`hcviz demo` on a fresh recordings folder, in headless Chromium: the page is served within
seconds while the simulator writes the recording, and regions appear in it before the
simulation ends (perception takes each sweep as it is written)."""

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

import pytest

from tests.support.browser import chromium, open_page, regions_line

pytestmark = pytest.mark.browser

ROOT = Path(__file__).resolve().parents[2]


def _lines(stream: object, out: queue.Queue) -> None:
    for line in stream:  # type: ignore[attr-defined]
        out.put(line)


def test_demo_serves_at_once_and_regions_appear_while_simulating(tmp_path: Path) -> None:
    rec = tmp_path / "recordings" / "demo.mcap"
    part = rec.with_name(".demo.mcap.part")
    cmd = [sys.executable, "-m", "hcviz.cli", "demo", "--recording", str(rec), "--port", "0"]
    cmd += ["--days", "2", "--pattern", "medium", "--width", "160", "--height", "120"]
    started = time.monotonic()
    proc = subprocess.Popen(
        cmd,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
        start_new_session=True,  # the demo and its simulator: one process group, ended together
    )
    try:
        lines: queue.Queue = queue.Queue()
        threading.Thread(target=_lines, args=(proc.stdout, lines), daemon=True).start()
        url = None
        while url is None and time.monotonic() - started < 20:
            try:
                m = re.search(r"at (http://\S+)", lines.get(timeout=0.5))
            except queue.Empty:
                continue
            url = m.group(1) if m else None
        served_s = time.monotonic() - started
        assert url is not None, f"no page within 20 s (demo exit status {proc.poll()})"
        assert not rec.exists(), "the demo recording was not written before the page was served"
        with chromium() as browser:
            page = open_page(browser, url, timeout_s=60)
            page.get_by_text("live", exact=False).first.wait_for(timeout=30_000)
            deadline = time.monotonic() + 240
            n, simulating = 0, False
            while time.monotonic() < deadline:
                simulating = part.exists() and not rec.exists()  # before reading the page
                line = regions_line(page) or "regions: 0"
                n = int(line.split(":")[1])
                if n > 0 or not simulating:
                    break
                time.sleep(0.5)
            regions_s = time.monotonic() - started
            assert n > 0, "no region appeared in the page"
            assert simulating, "the regions appeared only after the simulation had finished"
            page.context.close()
        print(f"page served {served_s:.1f} s, regions {regions_s:.1f} s after `hcviz demo` started")
    finally:
        os.killpg(proc.pid, signal.SIGTERM)
        proc.wait(timeout=60)
    assert not part.exists(), "the simulator, stopped with the demo, leaves no .part behind"
