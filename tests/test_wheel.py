"""A plain wheel of the repository works away from the checkout (DESIGN §4: weights inside the
package), and ships no test helper.

The wheel is built with ``pip wheel`` from a copy of the checkout without its build outputs (a stale
``build/lib`` would otherwise ship modules that no longer exist) and installed with ``--no-deps``
into a fresh venv. Its dependencies are the ones this project's ``.venv`` already has, reached
through a ``.pth`` path line; a path line does not run the editable install's finder, so ``hcviz``
can only come from the wheel. Then the wheel's own ``hcviz`` console script processes a small
recording in a folder outside the checkout.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import sysconfig
import venv
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
GENERATED = (
    "build",
    "dist",
    ".venv",
    ".git",
    "*.egg-info",
    "__pycache__",
    ".pytest_cache",
    ".ruff_cache",
    ".hypothesis",
    "recordings",
    "out",
    "tmp",
)
"""Left out of the copy the wheel is built from: build outputs, caches, environments, data."""
HELPER_MODULES = ("testing.py", "synthetic.py", "browser.py", "conftest.py")
"""Test and benchmark helpers (they live in tests/support): no module of the wheel has these names."""

pytestmark = pytest.mark.slow


def _run(cmd: list[str], cwd: Path, env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=600)


def test_wheel_installed_elsewhere_processes_a_recording(tmp_path: Path) -> None:
    from hcviz_testkit.recordings import SyntheticSpec, write_synthetic_recording

    src = tmp_path / "src"
    shutil.copytree(ROOT, src, ignore=shutil.ignore_patterns(*GENERATED))
    built = _run(
        [
            sys.executable,
            "-m",
            "pip",
            "wheel",
            "--no-deps",
            "--no-build-isolation",
            "-q",
            "-w",
            str(tmp_path / "dist"),
            str(src),
        ],
        cwd=tmp_path,
    )
    assert built.returncode == 0, built.stderr
    wheel = next((tmp_path / "dist").glob("hcviz-*.whl"))
    names = zipfile.ZipFile(wheel).namelist()
    assert "hcviz/assets/detector/weights.pt" in names and "hcviz/assets/detector/metrics.json" in names
    assert not any(n.startswith(("tests/", "bench/")) for n in names)
    helpers = [n for n in names if n.endswith(".py") and n.rsplit("/", 1)[-1] in HELPER_MODULES]
    assert not helpers, f"test helpers ship in the wheel: {helpers}"
    assert "hcviz/training/train.py" in names and not any(
        n.startswith("hcviz/perception/detector/train") for n in names
    )

    env_dir = tmp_path / "venv"
    venv.EnvBuilder(with_pip=True).create(env_dir)
    py = env_dir / "bin" / "python"
    site = Path(
        _run(
            [str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"], cwd=tmp_path
        ).stdout.strip()
    )
    (site / "hcviz-test-deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    installed = _run([str(py), "-m", "pip", "install", "--no-deps", "-q", str(wheel)], cwd=tmp_path)
    assert installed.returncode == 0, installed.stderr

    work = tmp_path / "elsewhere"
    work.mkdir()
    write_synthetic_recording(
        work / "small.mcap", SyntheticSpec(n_sweeps=2, frames_per_sweep=3, width=160, height=120)
    )
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    where = _run(
        [
            str(py),
            "-c",
            "import hcviz, hcviz.params as p; print(hcviz.__file__); "
            "print(p.DEFAULT_DETECTOR_WEIGHTS.is_file())",
        ],
        cwd=work,
        env=env,
    )
    origin, has_weights = where.stdout.split()
    assert Path(origin).is_relative_to(site) and has_weights == "True", where.stdout + where.stderr

    done = _run([str(env_dir / "bin" / "hcviz"), "process", "small.mcap", "--out", "out"], cwd=work, env=env)
    assert done.returncode == 0, done.stderr[-2000:]
    summary = json.loads((work / "out" / "summary.json").read_text())
    assert summary["processed"] == 2 and (work / "out" / "regions.geojson").is_file()
