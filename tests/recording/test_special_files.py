"""A FIFO or a device where a recording or a KTH point cloud is expected is refused at once with
one line (it used to block for ever): real FIFOs, the real CLI in a subprocess with a deadline."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

HCVIZ = [sys.executable, "-m", "hcviz.cli"]


@pytest.mark.parametrize("command", ["process", "export"])
def test_a_fifo_as_the_recording_is_one_line(tmp_path: Path, command: str) -> None:
    fifo = tmp_path / "robot.mcap"
    os.mkfifo(fifo)
    out = (
        ["--out", str(tmp_path / "out")]
        if command == "process"
        else ["--format", "geojson", "--out", str(tmp_path / "r.geojson")]
    )
    args = [*HCVIZ, command, str(fifo), *out]
    done = subprocess.run(args, capture_output=True, text=True, timeout=120)
    err = done.stderr.strip().splitlines()
    assert done.returncode == 2, (done.returncode, err)
    assert len(err) == 1 and "a FIFO" in err[0] and str(fifo) in err[0] and "Traceback" not in done.stderr


def test_a_fifo_as_a_kth_point_cloud_is_refused_at_once(tmp_path: Path) -> None:
    fifo = tmp_path / "intermediate_cloud0000.pcd"
    os.mkfifo(fifo)
    code = (
        "from hcviz.recording.kth import read_pcd\n"
        "from hcviz.errors import RecordingError\n"
        f"try:\n    read_pcd({str(fifo)!r})\nexcept RecordingError as e:\n    print(e)\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0 and "not a point cloud file (not a regular file)" in done.stdout, done
