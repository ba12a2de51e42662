"""The demo's process priorities (hcviz.cli.view): the simulator and every process under it (its
render workers) are made nicer once its first sweep is written, so perception goes first."""

from __future__ import annotations

import os
import subprocess
import sys
import time

import pytest

from hcviz.cli.view import (
    DEMO_PERCEPTION_NICE,
    SIMULATOR_NICE,
    SIMULATOR_NICE_AT_START,
    _descendants,
    _lower_priority,
)

TREE = """
import subprocess, sys, time
kid = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
print(kid.pid, flush=True)
time.sleep(60)
"""


@pytest.mark.skipif(not os.path.isdir("/proc/self/task"), reason="/proc is Linux's")
def test_the_simulator_and_its_workers_are_made_nicer() -> None:
    top = subprocess.Popen([sys.executable, "-c", TREE], stdout=subprocess.PIPE, text=True)
    try:
        assert top.stdout is not None
        grandchild = int(top.stdout.readline())
        deadline = time.monotonic() + 10
        while grandchild not in _descendants(top.pid) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert _descendants(top.pid) == [grandchild]
        mine = os.getpriority(os.PRIO_PROCESS, 0)
        for pid in [top.pid, *_descendants(top.pid)]:
            _lower_priority(pid, SIMULATOR_NICE)
        assert os.getpriority(os.PRIO_PROCESS, top.pid) == min(mine + SIMULATOR_NICE, 19)
        assert os.getpriority(os.PRIO_PROCESS, grandchild) == min(mine + SIMULATOR_NICE, 19)
        _lower_priority(grandchild, 1)  # never less nice than it is
        assert os.getpriority(os.PRIO_PROCESS, grandchild) == min(mine + SIMULATOR_NICE, 19)
    finally:
        for pid in _descendants(top.pid):
            os.kill(pid, 9)
        top.kill()
        top.wait()


def test_perception_goes_before_the_simulator() -> None:
    assert 0 <= DEMO_PERCEPTION_NICE < SIMULATOR_NICE_AT_START < SIMULATOR_NICE
