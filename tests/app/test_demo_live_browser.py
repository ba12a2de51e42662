"""`hcviz demo` on a fresh recordings folder, in headless Chromium: the page is served within
seconds while the simulator writes the recording, and regions appear in it before the
simulation ends (perception takes each sweep as it is written)."""

from __future__ import annotations

import time
from pathlib import Path

import pytest

from hcviz_testkit.browser import chromium, open_page, regions_line
from hcviz_testkit.demo import DemoProcess

pytestmark = pytest.mark.browser


def test_demo_serves_at_once_and_regions_appear_while_simulating(tmp_path: Path) -> None:
    rec = tmp_path / "recordings" / "demo.mcap"
    part = rec.with_name(".demo.mcap.part")
    demo = DemoProcess(rec, "--days", "2", "--pattern", "medium", "--width", "160", "--height", "120")
    started = demo.started
    try:
        url = demo.wait_url(20)
        served_s = time.monotonic() - started
        assert url is not None, f"no page within 20 s (demo exit status {demo.proc.poll()})"
        assert not rec.exists(), "the demo recording was not written before the page was served"
        with chromium() as browser:
            page = open_page(browser, url, timeout_s=60)
            page.get_by_text("live", exact=False).first.wait_for(timeout=30_000)
            deadline = time.monotonic() + 240
            n, simulating = 0, False
            while time.monotonic() < deadline:
                simulating = not rec.exists()  # renamed from .part once complete; before reading the page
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
        demo.stop()
    assert not part.exists(), "the simulator, stopped with the demo, leaves no .part behind"
