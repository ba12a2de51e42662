"""A writer killed (SIGKILL) while it writes ``process``'s outputs leaves its temp file; the next
run's writers remove it (a real killed process, the real CLI rerun, the real output folder)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from hcviz.cli import main
from hcviz_testkit.recordings import SyntheticSpec, write_synthetic_recording

# Writes DIR/regions.geojson the way process does, but stops for ever once the temp file is on
# disk (before its rename): the moment a SIGKILL leaves the temp file behind.
KILLED_WRITER = """
import os, sys, time
from pathlib import Path
from hcviz.io_util import atomic_write_text

def stuck(fd):
    print("writing", flush=True)
    time.sleep(3600)

os.fsync = stuck
atomic_write_text(Path(sys.argv[1]) / "regions.geojson", '{"type": "FeatureCollection", "features": []}')
"""


def test_a_rerun_removes_the_temp_files_of_a_killed_output_writer(tmp_path: Path) -> None:
    rec = tmp_path / "rec" / "a.mcap"
    rec.parent.mkdir()
    write_synthetic_recording(rec, SyntheticSpec(n_sweeps=2, frames_per_sweep=2))
    out = tmp_path / "out"
    out.mkdir()
    writer = subprocess.Popen(
        [sys.executable, "-c", KILLED_WRITER, str(out)], stdout=subprocess.PIPE, text=True
    )
    assert writer.stdout is not None and writer.stdout.readline().strip() == "writing"
    os.kill(writer.pid, signal.SIGKILL)
    writer.wait(10)
    left = [p.name for p in out.iterdir()]
    assert (
        len(left) == 1 and left[0].startswith(f".regions.geojson.p{writer.pid}.") and left[0].endswith(".tmp")
    )
    # a temp file of a writer still running (this test's own pid) is left alone
    alive = out / f".summary.json.p{os.getpid()}.abcdefgh.tmp"
    alive.write_text("{}")
    time.sleep(0.05)

    assert main(["process", str(rec), "--out", str(out)]) == 0
    names = sorted(p.name for p in out.iterdir())
    assert "regions.geojson" in names and "summary.json" in names
    assert not any(n.startswith(".regions.geojson.") for n in names), names
    assert alive.exists()
