"""Benchmark of `hcviz demo` on a fresh recordings folder (prints its figures; not a test): the
time from the command's start to the page being served, to the page open in headless Chromium, and
to the first `regions: N` (N > 0) in it while the simulator writes the recording live.

    .venv/bin/python bench/bench_demo.py [--timeout 600] [-- DEMO OPTIONS…]

Default: the real demo (replica, 2 days, complete pattern, 640×480); options after ``--`` go to
`hcviz demo` (e.g. ``-- --pattern medium --width 160 --height 120``).
"""

from __future__ import annotations

import argparse
import os
import shutil
import tempfile
import time
from pathlib import Path

from hcviz_testkit.browser import chromium, open_page, regions_line
from hcviz_testkit.demo import DemoProcess


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--timeout", type=float, default=600.0)
    ap.add_argument("demo_args", nargs="*")
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="hcviz-bench-demo-"))
    rec = tmp / "recordings" / "demo.mcap"
    demo = DemoProcess(rec, *args.demo_args)
    try:
        url = demo.wait_url(args.timeout)
        served = time.monotonic() - demo.started
        if url is None:
            raise SystemExit(f"no page (demo exit status {demo.proc.poll()})")
        with chromium() as browser:
            page = open_page(browser, url, timeout_s=args.timeout)
            opened = time.monotonic() - demo.started
            first = None
            while time.monotonic() - demo.started < args.timeout:
                line = regions_line(page) or "regions: 0"
                if int(line.split(":")[1]) > 0:
                    first = time.monotonic() - demo.started
                    break
                time.sleep(0.25)
            still = not rec.exists()
            page.context.close()
        load = os.getloadavg()[0]
        print(
            f"machine: {os.cpu_count()} CPUs, load average {load:.1f}; demo options: {args.demo_args or 'defaults'}"
        )
        print(f"page served {served:.1f} s, page open in Chromium {opened:.1f} s after `hcviz demo` started")
        if first is None:
            print(f"no region within {args.timeout:g} s")
        else:
            print(
                f"first regions {first:.1f} s after the start ({'while simulating' if still else 'after the simulation'})"
            )
    finally:
        demo.stop()
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
