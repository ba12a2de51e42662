"""Hostile inputs (issue 30): no command writes over an input, a recording, a store, a truth
file or a file it did not create; a bad ``--out`` (an existing file, /dev/null, below a file, a
read-only folder, a full disk), a JSON file that is nested too deep, of the wrong shape, a FIFO
or a device, and an option out of range are each one line ``hcviz: error: …`` with exit status 2,
checked before any work. Cases whose old behaviour could block or exhaust memory (a FIFO, the
endless ``/dev/zero``, a 44 GiB image) run ``hcviz`` as a subprocess under a timeout and a memory
limit; the others run the CLI in-process."""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import resource
import shutil
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest
from mcap.writer import Writer as McapWriter

from hcviz.cli import main
from hcviz.errors import HcvizError
from hcviz.io_util import atomic_write_text
from hcviz_testkit.replica import simulate_small_replica

HCVIZ = Path(sys.executable).with_name("hcviz")
TINY_SIM = ["--days", "1", "--max-sweeps", "1", "--width", "64", "--height", "48", "--workers", "1"]
SQUARE = [[0, 0], [1, 0], [1, 1], [0, 1]]


@pytest.fixture(scope="module")
def source(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 2-sweep replica recording with its truth file and its memory store (perception done)."""
    rec = simulate_small_replica(
        tmp_path_factory.mktemp("src") / "rec.mcap", sweeps=2, width=160, height=120, workers=1
    )
    assert main(["process", str(rec), "--out", str(rec.parent / "out")]) == 0
    return rec


@pytest.fixture
def rec(tmp_path: Path, source: Path) -> Path:
    """A copy of the recording, its truth and store, beside files the user made."""
    for f in source.parent.glob("rec.*"):
        shutil.copy(f, tmp_path / f.name)
    (tmp_path / "notes.txt").write_text("the user's notes\n")
    (tmp_path / "mine.params.json").write_text(json.dumps({"reasoning": {"tau_p": 1.2}}))
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "summary.json").write_text('{"my": "own summary"}\n')
    shutil.copy(source.with_suffix(".truth.json"), tmp_path / "other.truth.json")
    with open(tmp_path / "robot.mcap", "wb") as fh:  # a recording of another writer
        writer = McapWriter(fh)
        writer.start(profile="ros2", library="a robot's recorder")
        writer.finish()
    ref = {
        "type": "FeatureCollection",
        "features": [{"type": "Feature", "geometry": {"type": "Polygon", "coordinates": [SQUARE]}}],
    }
    (tmp_path / "rec.reference.geojson").write_text(json.dumps(ref))
    return tmp_path / "rec.mcap"


def snapshot(root: Path) -> dict[str, str]:
    """Every file below ``root`` (not links) → its digest."""
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file() and not p.is_symlink()
    }


def fill(template: list[str], rec: Path, **extra: str) -> list[str]:
    return [a.format(rec=rec, dir=rec.parent, **extra) for a in template]


def one_error(rc: int, err: str, *names: str) -> str:
    """The one ``hcviz: error:`` line of a refused command (exit 2, no traceback), naming ``names``."""
    errors = [line for line in err.splitlines() if line.startswith("hcviz: error: ")]
    assert rc == 2 and len(errors) == 1 and "Traceback" not in err, err
    assert all(n in errors[0] for n in names), errors[0]
    return errors[0]


def run_cli(capsys: pytest.CaptureFixture[str], argv: list[str]) -> tuple[int, str]:
    rc = main(argv)
    return rc, capsys.readouterr().err


def run_hcviz(argv: list[str], timeout: float = 180, mem_gib: int = 6) -> tuple[int, str]:
    """``hcviz ARGV`` in a subprocess that may neither block past ``timeout`` nor use more than
    ``mem_gib`` GiB (what a FIFO or /dev/zero did to the old readers)."""

    def limit() -> None:
        resource.setrlimit(resource.RLIMIT_AS, (mem_gib << 30, mem_gib << 30))

    try:
        p = subprocess.run(
            [str(HCVIZ), *argv],
            capture_output=True,
            text=True,
            timeout=timeout,
            preexec_fn=limit,
            check=False,
        )
    except subprocess.TimeoutExpired:
        pytest.fail(f"hcviz {' '.join(argv)} was still running after {timeout} s (blocked)")
    return p.returncode, p.stderr


# ------------------------------------------------------------------------------ data lost

DATA_LOSS = [
    ("viewpoints-over-recording", ["viewpoints", "{rec}", "--out", "{rec}"], "rec.mcap"),
    ("tune-over-recording", ["tune", "{rec}", "--out", "{rec}", "--trials", "2"], "rec.mcap"),
    ("viewpoints-over-truth", ["viewpoints", "{rec}", "--out", "{dir}/rec.truth.json"], "rec.truth.json"),
    (
        "export-geojson-over-truth",
        ["export", "{rec}", "--format", "geojson", "--out", "{dir}/rec.truth.json"],
        "rec.truth.json",
    ),
    ("export-png-over-store", ["export", "{rec}", "--format", "png", "--out", "{dir}/rec.hcdb"], "rec.hcdb"),
    (
        "tune-as-store-journal",
        ["tune", "{rec}", "--out", "{dir}/rec.hcdb-wal", "--trials", "2"],
        "rec.hcdb-wal",
    ),
    (
        "tune-over-its-params",
        [
            "tune",
            "{rec}",
            "--params",
            "{dir}/mine.params.json",
            "--out",
            "{dir}/mine.params.json",
            "--trials",
            "2",
        ],
        "mine.params.json",
    ),
    ("viewpoints-over-a-users-file", ["viewpoints", "{rec}", "--out", "{dir}/notes.txt"], "notes.txt"),
    (
        "export-over-a-users-file",
        ["export", "{rec}", "--format", "geojson", "--out", "{dir}/notes.txt"],
        "notes.txt",
    ),
    (
        "export-over-the-references",
        ["export", "{rec}", "--format", "geojson", "--out", "{dir}/rec.reference.geojson"],
        "rec.reference.geojson",
    ),
    ("process-over-a-users-summary", ["process", "{rec}", "--out", "{dir}/mine"], "mine/summary.json"),
    ("simulate-over-a-robots-recording", ["simulate", *TINY_SIM, "--out", "{dir}/robot.mcap"], "robot.mcap"),
    ("simulate-over-a-truth", ["simulate", *TINY_SIM, "--out", "{dir}/other.mcap"], "other.truth.json"),
]


@pytest.mark.parametrize(("argv", "named"), [c[1:] for c in DATA_LOSS], ids=[c[0] for c in DATA_LOSS])
def test_no_command_writes_over_what_it_did_not_create(
    rec: Path, capsys: pytest.CaptureFixture[str], argv: list[str], named: str
) -> None:
    before = snapshot(rec.parent)
    rc, err = run_cli(capsys, fill(argv, rec))
    one_error(rc, err, named)
    assert snapshot(rec.parent) == before  # nothing written, nothing replaced


def test_hcviz_replaces_its_own_outputs_and_nothing_else(
    rec: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    d = rec.parent
    for argv in (
        ["export", str(rec), "--format", "geojson", "--out", str(d / "out.geojson")],
        ["export", str(rec), "--format", "png"],
        ["viewpoints", str(rec), "--out", str(d / "vp.json")],
        ["process", str(rec), "--out", str(d / "run")],
        ["simulate", *TINY_SIM, "--out", str(d / "sim.mcap")],  # the simulator's recording and truth
    ):
        assert main(argv) == 0 and main(argv) == 0, capsys.readouterr().err  # a second run replaces its own
    before = snapshot(d)
    for argv, named in (
        (["export", str(rec), "--format", "png", "--out", str(d / "out.geojson")], "out.geojson"),
        (["export", str(rec), "--format", "geojson", "--out", str(d / "rec.regions.png")], "rec.regions.png"),
        (["viewpoints", str(rec), "--out", str(d / "run" / "summary.json")], "summary.json"),
    ):
        one_error(*run_cli(capsys, argv), named)  # another kind of hcviz output is not this one
    assert snapshot(d) == before


# ------------------------------------------------------------------------------ a bad --out


@contextlib.contextmanager
def tmpfs(where: Path, options: str) -> Iterator[Path]:
    """A small tmpfs mounted at ``where`` (skips when this machine does not let the tests mount)."""
    where.mkdir()
    if os.geteuid() != 0 or shutil.which("mount") is None:
        pytest.skip("mounting a tmpfs needs root")
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(where)], capture_output=True)
    if done.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here ({done.stderr.decode().strip()})")
    try:
        yield where
    finally:
        subprocess.run(["umount", "-l", str(where)], capture_output=True)


@pytest.fixture
def bad_target(request: pytest.FixtureRequest, rec: Path) -> Iterator[Path]:
    """Where an output must not or cannot go, by name."""
    d = rec.parent
    kind = request.param
    if kind == "existing-file":
        yield d / "notes.txt"
    elif kind == "dev-null":
        (d / "null").symlink_to("/dev/null")  # a link: the old writers replaced the link, not /dev/null
        yield d / "null"
    elif kind == "fifo":
        os.mkfifo(d / "pipe")
        yield d / "pipe"
    elif kind == "below-a-file":
        yield d / "notes.txt" / "out"
    elif kind == "read-only":
        with tmpfs(d / "ro", "ro,size=1m") as ro:
            yield ro / "out"
    elif kind == "full-disk":
        with tmpfs(d / "full", "size=64k") as full:
            with contextlib.suppress(OSError), open(full / "filler", "wb") as fh:
                fh.write(b"\0" * (1 << 20))
            yield full / "out"
    else:
        raise AssertionError(kind)


TARGETS = ["existing-file", "dev-null", "fifo", "below-a-file", "read-only", "full-disk"]
WRITERS = {
    "process": ["process", "{rec}", "--out", "{out}"],
    "viewpoints": ["viewpoints", "{rec}", "--out", "{out}"],
    "export": ["export", "{rec}", "--format", "geojson", "--out", "{out}"],
    "tune": ["tune", "{rec}", "--out", "{out}", "--trials", "2"],
    "simulate": ["simulate", *TINY_SIM, "--out", "{out}"],
    "experiment": ["experiment", "paper", "--recording", "{rec}", "--out", "{out}"],
}


ALREADY_REFUSED = {("export", t) for t in ("dev-null", "fifo", "below-a-file", "read-only")}
"""What export's own check refused before issue 30 (now the shared one does; tested in tests/export)."""
BAD_OUTS = [(c, t) for t in TARGETS for c in WRITERS if (c, t) not in ALREADY_REFUSED]


@pytest.mark.parametrize(
    ("command", "bad_target"), BAD_OUTS, indirect=["bad_target"], ids=[f"{t}-{c}" for c, t in BAD_OUTS]
)
def test_a_bad_out_is_one_line_before_any_work(
    rec: Path, bad_target: Path, command: str, capsys: pytest.CaptureFixture[str]
) -> None:
    before = snapshot(rec.parent)
    rc, err = run_cli(capsys, fill(WRITERS[command], rec, out=str(bad_target)))
    one_error(rc, err, str(bad_target))
    assert "perception" not in err and "simulate" not in err  # refused before any work
    assert snapshot(rec.parent) == before
    assert os.path.realpath("/dev/null") == "/dev/null" and Path("/dev/null").is_char_device()


def test_too_little_free_space_is_refused_before_simulating(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    usage = shutil.disk_usage(tmp_path)
    monkeypatch.setattr(shutil, "disk_usage", lambda _p: usage._replace(free=2 << 20))  # 2 MiB left
    out = tmp_path / "big.mcap"
    rc, err = run_cli(
        capsys, ["simulate", "--days", "1", "--max-sweeps", "3", "--workers", "1", "--out", str(out)]
    )
    line = one_error(rc, err, str(out), "2.0 MiB free")
    assert "needed" in line and not list(tmp_path.iterdir())


def test_a_writer_never_replaces_a_fifo_or_device(tmp_path: Path) -> None:
    os.mkfifo(tmp_path / "pipe")
    with pytest.raises(FileExistsError, match="not a regular file"):
        atomic_write_text(tmp_path / "pipe", "x")
    assert (tmp_path / "pipe").is_fifo() and not list(tmp_path.glob(".pipe*"))


# ------------------------------------------------------------------------------ untrusted JSON


def _truth(source: Path, **change: object) -> dict:
    truth = json.loads(source.with_suffix(".truth.json").read_text())
    return {**truth, **change}


TRUTHS = [
    ("deeply-nested", lambda s: "[" * 100_000 + "]" * 100_000, "nested too deeply"),
    ("nan-tables", lambda s: _truth(s, tables=float("nan")), "tables: must be a list (got NaN)"),
    ("tables-an-object", lambda s: _truth(s, tables={"a": 1}), "tables: must be a list (got an object)"),
    ("sweeps-of-numbers", lambda s: _truth(s, sweeps=[1, 2]), "sweeps[0]: must be an object (got 1)"),
    (
        "surface-without-polygon",
        lambda s: _truth(s, surfaces=[{"id": "s1"}]),
        "surfaces[0].polygon: is missing",
    ),
    ("chairs-per-sweep-a-list", lambda s: _truth(s, chairs_per_sweep={"0": 5}), "chairs_per_sweep"),
    ("width-a-string", lambda s: _truth(s, width="640"), 'width: must be an integer (got "640")'),
    ("empty-object", lambda s: {}, "format: is missing"),
    (
        "nan-polygon",
        lambda s: _truth(s, reference_regions=[{"id": "r", "polygon": [[float("nan"), 0], [1, 0], [1, 1]]}]),
        "reference_regions[0].polygon[0][0]: must be a finite number (got NaN)",
    ),
    (
        "1e300-polygon",
        lambda s: _truth(s, reference_regions=[{"id": "r", "polygon": [[0, 0], [1e300, 0], [1e300, 1e300]]}]),
        "reference_regions[0].polygon[1][0]: must be <= 100000",
    ),
]


@pytest.mark.parametrize(("make", "message"), [t[1:] for t in TRUTHS], ids=[t[0] for t in TRUTHS])
def test_a_bad_truth_file_is_one_line_naming_the_field(
    rec: Path, source: Path, capsys: pytest.CaptureFixture[str], make, message: str
) -> None:
    bad = rec.parent / "bad.truth.json"
    content = make(source)
    bad.write_text(content if isinstance(content, str) else json.dumps(content))
    rc, err = run_cli(capsys, ["evaluate", str(rec), "--truth", str(bad), "--json"])
    one_error(rc, err, str(bad), message)


@pytest.fixture
def not_a_file(request: pytest.FixtureRequest, tmp_path: Path) -> Path:
    if request.param == "fifo":
        os.mkfifo(tmp_path / "pipe.json")  # nobody writes into it: the old readers waited forever
        return tmp_path / "pipe.json"
    return Path("/dev/zero")  # endless: the old readers read until MemoryError


@pytest.mark.parametrize("not_a_file", ["fifo", "dev-zero"], indirect=True)
@pytest.mark.parametrize("option", ["--truth", "--reference", "--rgbd"])  # --params: refused before
def test_a_fifo_or_device_is_refused_unread(rec: Path, not_a_file: Path, option: str) -> None:
    argv = (
        ["evaluate-detector", "--rgbd", str(not_a_file)]
        if option == "--rgbd"
        else ["evaluate", str(rec), option, str(not_a_file)]
    )
    rc, err = run_hcviz(argv, timeout=60)
    one_error(rc, err, str(not_a_file), "not a regular file")


@pytest.mark.parametrize(
    ("option", "content", "message"),
    [
        ("--reference", "[" * 100_000, "not a GeoJSON file (JSON nested too deeply)"),
        ("--reference", '{"a":' * 200 + "1" + "}" * 200, "nested more than 64 deep"),
        ("--rgbd", "[" * 100_000, "not an RGB-D frames file (JSON nested too deeply)"),
        (
            "--rgbd",
            json.dumps(
                {
                    "frames": [
                        {
                            "color": "c.png",
                            "depth": "d.png",
                            "depth_format": "npy",
                            "intrinsics": [1, float("nan"), 1, 1],
                        }
                    ]
                }
            ),
            "frames[0].intrinsics[1]: must be a finite number (got NaN)",
        ),
        ("--rgbd", json.dumps({"frames": {"color": "c.png"}}), "frames: must be a list (got an object)"),
    ],
    ids=[
        "reference-deep",
        "reference-deep-but-parsable",
        "rgbd-deep",
        "rgbd-nan-intrinsics",
        "rgbd-frames-an-object",
    ],
)
def test_other_bad_json_inputs_are_one_line(
    rec: Path, capsys: pytest.CaptureFixture[str], option: str, content: str, message: str
) -> None:
    bad = rec.parent / "bad.json"
    bad.write_text(content)
    argv = (
        ["evaluate-detector", "--rgbd", str(bad)]
        if option == "--rgbd"
        else ["evaluate", str(rec), option, str(bad)]
    )
    one_error(*run_cli(capsys, argv), str(bad), message)


def test_the_app_refuses_a_deeply_nested_parameter_file_in_one_line(tmp_path: Path, source: Path) -> None:
    from hcviz.app.state import AppState
    from hcviz_testkit.app_fixtures import ObservedSource

    state = AppState(ObservedSource(source), params_dir=tmp_path)
    deep = b'{"provenance": ' + b"[" * 100_000 + b"]" * 100_000 + b"}"
    (tmp_path / "deep.params.json").write_bytes(deep)
    for load in (lambda: state.load_params_bytes(deep, "up.json"), lambda: state.load_params("deep")):
        with pytest.raises(HcvizError, match="nested too deeply") as exc:
            load()
        assert "\n" not in str(exc.value)
    errors = [text for level, text in state.messages if level == "error"]
    assert len(errors) == 2 and all("nested too deeply" in e and "\n" not in e for e in errors)


# ------------------------------------------------------------------------------ ranges

RANGES = [
    ("view-port-negative", ["view", "{rec}", "--port", "-1"], "--port: must be >= 0 (got -1)"),
    ("view-port-too-big", ["view", "{rec}", "--port", "70000"], "--port: must be <= 65535 (got 70000)"),
    ("demo-port-too-big", ["demo", "--port", "70000", "--recording", "{rec}"], "--port: must be <= 65535"),
    (
        "simulate-no-workers",
        ["simulate", *TINY_SIM, "--workers", "0", "--out", "{dir}/w.mcap"],
        "--workers: must be >= 1",
    ),
    (
        "simulate-tall",
        ["simulate", *TINY_SIM, "--height", "5000", "--out", "{dir}/t.mcap"],
        "--height: must be <= 4096",
    ),
    (
        "tune-nan-weight",
        ["tune", "{rec}", "--out", "{dir}/t.json", "--trials", "2", "--extra-weight", "nan"],
        "--extra-weight: must be finite",
    ),
]


@pytest.mark.parametrize(("argv", "message"), [r[1:] for r in RANGES], ids=[r[0] for r in RANGES])
def test_an_option_out_of_range_is_one_line(
    rec: Path, capsys: pytest.CaptureFixture[str], argv: list[str], message: str
) -> None:
    before = snapshot(rec.parent)
    one_error(*run_cli(capsys, fill(argv, rec)), message)
    assert snapshot(rec.parent) == before


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (
            ["simulate", "--width", "100000000", "--days", "1", "--out", "{dir}/wide.mcap"],
            "--width: must be <= 4096",
        ),
        (
            ["serve-recording", "{rec}", "--port", "99999", "--exit-at-end", "--no-wait"],
            "--port: must be <= 65535",
        ),
    ],
    ids=["simulate-44-GiB-image", "serve-port-too-big"],
)
def test_an_option_that_would_exhaust_the_machine_is_one_line(
    rec: Path, argv: list[str], message: str
) -> None:
    one_error(*run_hcviz(fill(argv, rec), timeout=120), message)
