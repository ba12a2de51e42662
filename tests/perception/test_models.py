"""``hcviz models`` and ``--detector auto`` against a real HTTP server on 127.0.0.1 (a thread of the
test, with ``Range`` support and a switch that drops the connection halfway) serving the real
YOLOX-nano file of ``../shared/realdata/models/``; the model cache is a folder of each test."""

from __future__ import annotations

import hashlib
import http.server
import json
import threading
from collections.abc import Iterator
from pathlib import Path

import pytest

from hcviz.cli import main
from hcviz.errors import DetectorError
from hcviz.perception.detector import models as registry

SHARED = Path(__file__).resolve().parents[3] / "shared" / "realdata"
NANO = SHARED / "models" / "yolox_nano" / "yolox_nano.onnx"
NANO_SHA = "695e750a5d5754bb5a8d5325643b59282191a7e7a564e435a415fd3c578eab14"
COCO = SHARED / "coco"
needs_nano = pytest.mark.skipif(not NANO.is_file(), reason=f"the shared YOLOX-nano file is not here ({NANO})")


class ModelServer(http.server.ThreadingHTTPServer):
    """Serves ``files`` (name → bytes) with ``Range``; ``cut_after``: drop the connection after
    that many body bytes (the Content-Length still says the whole file)."""

    daemon_threads = True

    def __init__(self, files: dict[str, bytes]) -> None:
        super().__init__(("127.0.0.1", 0), _Handler)
        self.files = files
        self.cut_after: int | None = None
        self.ranges: list[str | None] = []

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.server_address[1]}/"


class _Handler(http.server.BaseHTTPRequestHandler):
    server: ModelServer

    def log_message(self, *args: object) -> None:
        pass

    def do_GET(self) -> None:  # noqa: N802 - http.server's name
        data = self.server.files.get(self.path.lstrip("/"))
        rng = self.headers.get("Range")
        self.server.ranges.append(rng)
        if data is None:
            self.send_error(404, "no such file")
            return
        start = int(rng.split("=")[1].split("-")[0]) if rng else 0
        if start >= len(data):
            self.send_response(416)
            self.end_headers()
            return
        body = data[start:]
        self.send_response(206 if rng else 200)
        self.send_header("Content-Length", str(len(body)))
        self.end_headers()
        cut = self.server.cut_after
        self.wfile.write(body if cut is None else body[:cut])
        self.wfile.flush()
        if cut is not None:
            self.close_connection = True


@pytest.fixture
def cache(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    folder = tmp_path / "cache"
    monkeypatch.setenv("HCVIZ_CACHE_DIR", str(folder))
    return folder / "models"


@pytest.fixture
def server(monkeypatch: pytest.MonkeyPatch) -> Iterator[ModelServer]:
    files = {"yolox_nano.onnx": NANO.read_bytes()} if NANO.is_file() else {}
    srv = ModelServer(files)
    thread = threading.Thread(target=srv.serve_forever, daemon=True)
    thread.start()
    monkeypatch.setenv("HCVIZ_MODEL_MIRROR", srv.url)
    yield srv
    srv.shutdown()
    srv.server_close()


def _one_line_error(capsys: pytest.CaptureFixture[str], *args: str) -> str:
    rc = main(list(args))
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2, (rc, err)
    lines = [line for line in err if line.startswith("hcviz: error:")]
    assert len(lines) == 1 and "Traceback" not in "\n".join(err), err
    return lines[0]


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@needs_nano
def test_pull_through_the_mirror_stores_the_pinned_file(cache, server, capsys):
    assert main(["models", "pull", "yolox-nano"]) == 0
    model = cache / "yolox-nano.onnx"
    assert _sha(model) == NANO_SHA and not (cache / "yolox-nano.onnx.part").exists()
    man = json.loads((cache / "yolox-nano.json").read_text())
    assert man["verified"] == "pinned" and man["origin"] == server.url + "yolox_nano.onnx"
    capsys.readouterr()
    assert main(["models", "list", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    rows = {r["name"]: r for r in report["models"]}
    assert set(rows) >= {"yolox-nano", "yolox-tiny", "yolox-s", "yolox-m"}
    assert rows["yolox-nano"]["pulled"] and not rows["yolox-s"]["pulled"]
    assert rows["yolox-nano"]["licence"] == "Apache-2.0" and rows["yolox-nano"]["input_size"] == 416
    assert report["auto"] == "yolox-nano"
    assert main(["models", "pull", "yolox-nano"]) == 0  # a second pull transfers nothing
    assert server.ranges == [None]


@needs_nano
def test_a_tampered_copy_is_refused_and_leaves_nothing(cache, server, capsys):
    bad = bytearray(server.files["yolox_nano.onnx"])
    bad[len(bad) // 2] ^= 0x01
    server.files["yolox_nano.onnx"] = bytes(bad)
    line = _one_line_error(capsys, "models", "pull", "yolox-nano")
    assert "does not match" in line and NANO_SHA in line and "removed" in line
    assert list(cache.iterdir()) == []


@needs_nano
def test_a_transfer_stopped_halfway_resumes_to_the_right_checksum(cache, server, capsys):
    half = len(server.files["yolox_nano.onnx"]) // 2
    server.cut_after = half
    line = _one_line_error(capsys, "models", "pull", "yolox-nano")
    assert "stopped at" in line and "again to resume" in line
    part = cache / "yolox-nano.onnx.part"
    assert part.stat().st_size == half and not (cache / "yolox-nano.onnx").exists()
    server.cut_after = None
    assert main(["models", "pull", "yolox-nano"]) == 0
    assert server.ranges[-1] == f"bytes={half}-"
    assert _sha(cache / "yolox-nano.onnx") == NANO_SHA and not part.exists()


def test_an_unreachable_mirror_is_one_line(cache, monkeypatch, capsys):
    import socket

    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    monkeypatch.setenv("HCVIZ_MODEL_MIRROR", f"http://127.0.0.1:{port}/m/")
    line = _one_line_error(capsys, "models", "pull", "yolox-nano")
    assert f"http://127.0.0.1:{port}/m/yolox_nano.onnx" in line
    assert "hcviz models add yolox-nano FILE" in line
    assert not cache.exists() or list(cache.iterdir()) == []


def test_failures_of_names_http_and_the_cache_are_one_line(cache, server, capsys, tmp_path, monkeypatch):
    line = _one_line_error(capsys, "models", "pull", "yolox-huge")
    assert all(n in line for n in ("yolox-nano", "yolox-tiny", "yolox-s", "yolox-m"))
    assert "HTTP 404" in _one_line_error(capsys, "models", "pull", "yolox-s")  # not on the mirror
    junk = tmp_path / "junk.onnx"
    junk.write_bytes(b"not a model at all")
    assert "not an ONNX model" in _one_line_error(capsys, "models", "add", "mine", str(junk))
    assert "no model 'mine'" in _one_line_error(capsys, "models", "remove", "mine")
    assert "not a model name" in _one_line_error(capsys, "models", "add", "Bad Name", str(junk))
    assert list(cache.iterdir()) == []
    monkeypatch.setenv("HCVIZ_CACHE_DIR", "/sys/hcviz-test-cache")  # a folder nobody may create
    assert "not writable" in _one_line_error(capsys, "models", "pull", "yolox-nano")


@needs_nano
def test_a_full_disk_is_one_line_and_leaves_nothing(cache, server, capsys):
    cache.mkdir(parents=True)
    (cache / "yolox-nano.onnx.part").symlink_to("/dev/full")  # every write: ENOSPC
    assert "disk full" in _one_line_error(capsys, "models", "pull", "yolox-nano")
    assert list(cache.iterdir()) == []


@needs_nano
def test_an_unpinned_model_is_checked_structurally_and_then_by_its_recorded_sha(cache, server, capsys):
    server.files["yolox_tiny.onnx"] = server.files["yolox_nano.onnx"]  # a recognised YOLOX layout
    assert main(["models", "pull", "yolox-tiny"]) == 0
    assert f"recorded sha256 {NANO_SHA}" in capsys.readouterr().err
    man = registry.read_manifest("yolox-tiny")
    assert man is not None and man.verified == "recorded" and man.sha256 == NANO_SHA
    assert registry.model_file("yolox-tiny") == cache / "yolox-tiny.onnx"
    data = bytearray((cache / "yolox-tiny.onnx").read_bytes())
    data[-10] ^= 0x01
    (cache / "yolox-tiny.onnx").write_bytes(bytes(data))
    with pytest.raises(DetectorError, match="does not match the recorded"):
        registry.model_file("yolox-tiny")
    server.files["yolox_s.onnx"] = b"\x08\x07" * 100  # not ONNX: refused, nothing left
    assert "refused" in _one_line_error(capsys, "models", "pull", "yolox-s")
    assert not (cache / "yolox-s.onnx").exists() and not (cache / "yolox-s.onnx.part").exists()


@needs_nano
def test_add_imports_a_file_verifies_a_pin_and_makes_custom_entries(cache, capsys, tmp_path):
    from hcviz.perception.detector.plugins import detector_identity_for, load_detector

    bad = tmp_path / "yolox_nano.onnx"
    data = bytearray(NANO.read_bytes())
    data[123] ^= 0x01
    bad.write_bytes(bytes(data))
    assert "pinned" in _one_line_error(capsys, "models", "add", "yolox-nano", str(bad))
    assert main(["models", "add", "yolox-nano", str(NANO)]) == 0
    assert main(["models", "add", "office-cam", str(NANO)]) == 0
    custom = registry.read_manifest("office-cam")
    assert (
        custom is not None and custom.custom and custom.classes[0] == "person" and len(custom.classes) == 80
    )
    # a pulled model and the same file given as onnx:PATH share one identity (and cached perception)
    assert detector_identity_for("office-cam") == detector_identity_for(f"onnx:{NANO}")
    assert load_detector("office-cam").classes == ("person", "chair")
    # auto prefers the registry model (known COCO mAP) to a custom one
    best = registry.best_pulled()
    assert best is not None and best.name == "yolox-nano"
    assert main(["models", "remove", "yolox-nano"]) == 0
    assert not (cache / "yolox-nano.onnx").exists() and not (cache / "yolox-nano.json").exists()
    best = registry.best_pulled()
    assert best is not None and best.name == "office-cam"
    with pytest.raises(DetectorError, match="hcviz models pull yolox-nano"):
        load_detector("yolox-nano")


@needs_nano
@pytest.mark.skipif(not COCO.is_dir(), reason=f"the shared COCO photos are not here ({COCO})")
def test_evaluate_detector_defaults_to_the_pulled_coco_model_on_photos(cache, server, capsys):
    args = ["evaluate-detector", "--images", str(COCO), "--labels", str(COCO / "instances_person_chair.json")]
    assert main([*args, "--json"]) == 0
    builtin = json.loads(capsys.readouterr().out)
    assert main(["models", "pull", "yolox-nano"]) == 0
    capsys.readouterr()
    assert main([*args, "--json"]) == 0
    pulled = json.loads(capsys.readouterr().out)
    assert pulled["detector"] == "yolox-nano" and builtin["detector"] == "builtin"
    assert pulled["person"]["ap50"] > 0.5 > 0.2 > builtin["person"]["ap50"]


@pytest.fixture(scope="module")
def small_sim(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from hcviz.sim.simulate import simulate

    rec = tmp_path_factory.mktemp("auto_sim") / "office.mcap"
    simulate("replica", 1, rec, pattern="medium", width=320, height=240, max_sweeps=2, progress=False)
    return rec


def _process_detector(rec: Path, out: Path, capsys: pytest.CaptureFixture[str]) -> dict:
    assert main(["process", str(rec), "--out", str(out)]) == 0
    said = capsys.readouterr().out
    summary = json.loads((out / "summary.json").read_text())
    assert f"detector: {summary['detector']['spec']}" in said
    ran = summary["detector"]["spec"]
    assert summary["params"]["perception"]["detector"] == ("auto" if ran == "builtin" else ran)
    return summary["detector"]


@needs_nano
def test_auto_takes_the_builtin_model_for_the_simulator_and_the_pulled_one_for_robot_formats(
    small_sim, cache, server, capsys, tmp_path
):
    from rosbags.convert.converter import convert
    from rosbags.typesys import Stores, get_typestore

    from hcviz.recording.reader import RecordingReader
    from hcviz_testkit.kth_fixture import write_kth_rooms

    # the same sweeps in the formats real robots record, none of them beside a truth file's name
    bag1 = tmp_path / "office.bag"
    noetic = get_typestore(Stores.ROS1_NOETIC)
    convert([small_sim], bag1, "sqlite3", 8, None, "file", None, noetic, [], [], [], [])
    bag2 = tmp_path / "office_r2"
    convert([small_sim], bag2, "sqlite3", 8, None, "file", None, None, [], [], [], [])
    rooms = tmp_path / "rooms"
    write_kth_rooms(list(RecordingReader(small_sim).sweeps()), rooms)
    (tmp_path / "office.truth.json").write_text((small_sim.with_suffix(".truth.json")).read_text())

    before = _process_detector(small_sim, tmp_path / "o0", capsys)
    assert before == {**before, "spec": "builtin", "requested": "auto"}
    assert "notice" not in before and "hcviz models pull" not in before["reason"]
    for rec in (bag1, bag2, rooms):  # nothing pulled: the built-in model, with the notice
        got = _process_detector(rec, tmp_path / f"b-{rec.name}", capsys)
        assert got["spec"] == "builtin" and "hcviz models pull yolox-nano" in got["reason"], got
    assert main(["models", "pull", "yolox-nano"]) == 0
    pulled_identity = None
    for rec in (bag1, bag2, rooms):
        got = _process_detector(rec, tmp_path / f"p-{rec.name}", capsys)
        assert got["spec"] == "yolox-nano" and got["requested"] == "auto", got
        pulled_identity = pulled_identity or got["identity"]
        assert got["identity"] == pulled_identity and got["identity"].startswith("onnx-")
    assert _process_detector(small_sim, tmp_path / "o1", capsys)["spec"] == "builtin"
    forced = tmp_path / "forced"
    assert main(["process", str(small_sim), "--out", str(forced), "--detector", "yolox-nano"]) == 0
    assert json.loads((forced / "summary.json").read_text())["detector"]["identity"] == pulled_identity
