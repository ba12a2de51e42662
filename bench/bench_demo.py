"""Benchmark of `hcviz demo` on a fresh recordings folder (prints its figures; not a test): the
time from the command's start to the page being served, to the page open in headless Chromium, and
to the first `regions: N` (N > 0) in it while the simulator writes the recording live; between
them, when the simulator's file appeared (its start: imports, world, renderer) and when its first
sweep was complete on disk (a follower of the growing file, as the app's) — so that the first
regions split into app start, simulation of the first sweep, and perception + reasoning + page.
Prints issue 26's row (`hcviz demo` → first regions, ≤ 10 s).

    .venv/bin/python bench/bench_demo.py [--timeout 600] [-- DEMO OPTIONS…]

Default: the real demo (replica, 2 days, complete pattern, 640×480); options after ``--`` go to
`hcviz demo` (e.g. ``-- --pattern medium --width 160 --height 120``).
"""

from __future__ import annotations

import argparse
import os
import shutil
import tempfile
import threading
import time
from pathlib import Path

from targetrow import load_average, target_row

from hcviz.recording.follow import RecordingFollower
from hcviz_testkit.browser import chromium, open_page, regions_line
from hcviz_testkit.demo import DemoProcess


def watch_simulator(rec: Path, started: float, stop: threading.Event, seen: dict[str, float]) -> None:
    """Record when the simulator's ``.NAME.part`` file appears and when its first sweep is complete
    on disk (seconds after ``started``)."""
    part = rec.with_name(f".{rec.name}.part")
    follower = RecordingFollower(part, alt_path=rec, poll_s=0.1)
    try:
        while not stop.is_set() and "first_sweep" not in seen:
            if "file" not in seen and (part.exists() or rec.exists()):
                seen["file"] = time.monotonic() - started
            if follower.poll():
                seen["first_sweep"] = time.monotonic() - started
            stop.wait(0.1)
    finally:
        follower.close()


def cpu_seconds(pid: int) -> dict[int, float]:
    """User + system CPU seconds of ``pid`` and of its children, by pid (Linux ``/proc``; empty
    elsewhere): the work done, which the machine's load does not stretch as it does wall time."""
    out: dict[int, float] = {}
    todo = [pid]
    tick = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100
    while todo:
        p = todo.pop()
        try:
            fields = Path(f"/proc/{p}/stat").read_text().rsplit(")", 1)[1].split()
            out[p] = (int(fields[11]) + int(fields[12])) / tick
            for task in Path(f"/proc/{p}/task").iterdir():
                todo += [int(c) for c in (task / "children").read_text().split()]
        except (OSError, ValueError, IndexError):
            continue
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--timeout", type=float, default=600.0)
    ap.add_argument("demo_args", nargs="*")
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="hcviz-bench-demo-"))
    rec = tmp / "recordings" / "demo.mcap"
    demo = DemoProcess(rec, *args.demo_args)
    seen: dict[str, float] = {}
    stop = threading.Event()
    watcher = threading.Thread(target=watch_simulator, args=(rec, demo.started, stop, seen), daemon=True)
    watcher.start()
    try:
        url = demo.wait_url(args.timeout)
        served = time.monotonic() - demo.started
        if url is None:
            raise SystemExit(f"no page (demo exit status {demo.proc.poll()})")
        with chromium() as browser:
            page = open_page(browser, url, timeout_s=args.timeout)
            opened = time.monotonic() - demo.started
            first, cpu = None, {}
            while time.monotonic() - demo.started < args.timeout:
                line = regions_line(page) or "regions: 0"
                if int(line.split(":")[1]) > 0:
                    first = time.monotonic() - demo.started
                    cpu = cpu_seconds(demo.proc.pid)
                    break
                time.sleep(0.25)
            still = not rec.exists()
            page.context.close()
        print(
            f"machine: {os.cpu_count()} CPUs, load average {load_average()}; "
            f"demo options: {args.demo_args or 'defaults'}"
        )
        print(f"page served {served:.1f} s, page open in Chromium {opened:.1f} s after `hcviz demo` started")
        sim = [
            f"{name} {seen[key]:.1f} s"
            for key, name in (
                ("file", "simulator's file (world, writer; Open3D not yet imported)"),
                ("first_sweep", "first sweep on disk"),
            )
            if key in seen
        ]
        print("simulator: " + (", ".join(sim) if sim else "nothing seen"))
        if first is None:
            print(f"no region within {args.timeout:g} s")
        else:
            print(
                f"first regions {first:.1f} s after the start ({'while simulating' if still else 'after the simulation'})"
            )
            if "first_sweep" in seen:
                file_s = seen.get("file", 0.0)
                print(
                    f"  split: the page served at {served:.1f} s; the simulator's file at {file_s:.1f} s "
                    f"(the simulator starts before the app); its first sweep rendered and written "
                    f"+{seen['first_sweep'] - file_s:.1f} s; perception, reasoning and the page "
                    f"+{first - seen['first_sweep']:.1f} s"
                )
        if cpu:
            app = cpu.pop(demo.proc.pid, 0.0)
            print(
                f"CPU seconds by the first regions: the app {app:.1f} s, the simulator "
                f"{sum(cpu.values()):.1f} s (on {os.cpu_count()} CPUs)"
            )
        target_row(
            "`hcviz demo` → first regions in the page"
            + ("" if not args.demo_args else f" ({' '.join(args.demo_args)})"),
            first if first is not None else args.timeout,
            10.0,
            "s",
        )
    finally:
        stop.set()
        demo.stop()
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
