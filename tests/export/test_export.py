"""`hcviz export`: the Foxglove sidecar (opened with the mcap library, its SceneUpdates decoded from
their protobuf schema, the density OccupancyGrid from its ros2msg schema) against regions.geojson,
the rerun .rrd, the PNG, and one-line refusals. The recording comes with a pre-filled store
(hcviz_testkit.app_fixtures), so no perception runs."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from hcviz.cli import main
from hcviz.export.foxglove import DENSITY_BY_DAY_TOPIC, DENSITY_TOPIC, REGIONS_BY_DAY_TOPIC, REGIONS_TOPIC
from hcviz.params import Params
from hcviz.workflows.process import analyse, store_for
from hcviz_testkit.app_fixtures import synthetic_recording_with_store

pytest.importorskip("foxglove")


@pytest.fixture(scope="module")
def rec(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return synthetic_recording_with_store(
        tmp_path_factory.mktemp("export") / "rec.mcap", 48, seed=1, frames_per_sweep=1, image_size=(32, 24)
    )


@pytest.fixture(scope="module")
def analysis(rec: Path):
    store = store_for(rec, readonly=True)
    try:
        return analyse(store, Params())
    finally:
        store.close()


@pytest.fixture(scope="module")
def sidecar(rec: Path) -> Path:
    out = rec.with_name("side.mcap")
    assert main(["export", str(rec), "--format", "foxglove", "--out", str(out)]) == 0
    return out


@pytest.fixture(scope="module")
def geojson(rec: Path) -> dict:
    out = rec.with_name("regions.geojson")
    assert main(["export", str(rec), "--format", "geojson", "--out", str(out)]) == 0
    return json.loads(out.read_text())


def _protobuf_class(schema):
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    pool = descriptor_pool.DescriptorPool()
    for fd in descriptor_pb2.FileDescriptorSet.FromString(schema.data).file:
        pool.Add(fd)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(schema.name))


def _messages(path: Path) -> dict[str, list[tuple[int, object, bytes]]]:
    out: dict[str, list] = {}
    with path.open("rb") as f:
        for schema, channel, message in make_reader(f).iter_messages(log_time_order=True):
            out.setdefault(channel.topic, []).append((message.log_time, schema, message.data))
    return out


def _scene_updates(path: Path, topic: str) -> list[tuple[int, object]]:
    pytest.importorskip("google.protobuf")
    msgs = _messages(path)[topic]
    assert msgs[0][1].name == "foxglove.SceneUpdate" and msgs[0][1].encoding == "protobuf"
    cls = _protobuf_class(msgs[0][1])
    return [(t, cls.FromString(data)) for t, _s, data in msgs]


def _recording_start(rec: Path) -> int:
    with rec.open("rb") as f:
        return make_reader(f).get_summary().statistics.message_start_time


def test_sidecar_regions_match_geojson(sidecar: Path, geojson: dict, rec: Path, analysis) -> None:
    ((t, update),) = _scene_updates(sidecar, REGIONS_TOPIC)
    assert t == _recording_start(rec)  # shows from the recording's first message on
    assert len(update.deletions) == 1 and update.deletions[0].type == 1  # ALL: each update stands alone
    ents = {e.id: e for e in update.entities}
    features = geojson["features"]
    assert len(features) == analysis.summary["regions"]["generated"] > 0
    assert {f"region/{f['properties']['id']}" for f in features} == {
        k for k in ents if k.startswith("region/")
    }
    assert sum(k.startswith("table/") for k in ents) == analysis.summary["counts"]["tabletops"]
    assert sum(k.startswith("chair_cluster/") for k in ents) == analysis.summary["counts"]["chair_clusters"]
    for f in features:
        e = ents[f"region/{f['properties']['id']}"]
        assert e.frame_id == "map"
        assert e.timestamp.seconds * 10**9 + e.timestamp.nanos == t
        ring = np.asarray(f["geometry"]["coordinates"][0], dtype=np.float64)[:-1]
        top = np.array([[p.x, p.y, p.z] for p in e.lines[0].points])
        assert len(top) == len(ring)
        dist = np.linalg.norm(ring[:, None, :] - top[None, :, :2], axis=2)
        assert dist.min(axis=1).max() < 1e-6  # every vertex of the GeoJSON polygon, to 1e-6 m
        assert np.allclose(top[:, 2], f["properties"]["height"], atol=1e-6) or not np.isfinite(
            f["properties"]["height"]
        )
        assert len(e.triangles[0].points) % 3 == 0 and len(e.triangles[0].points) >= 3 * (2 * len(ring) + 2)
        assert e.texts and f"region {f['properties']['id']}" in e.texts[0].text
        meta = {kv.key: kv.value for kv in e.metadata}
        assert meta["kind"] == "region" and json.loads(meta["area"]) == pytest.approx(f["properties"]["area"])


def test_sidecar_regions_over_time(sidecar: Path, geojson: dict) -> None:
    steps = _scene_updates(sidecar, REGIONS_BY_DAY_TOPIC)
    times = [t for t, _u in steps]
    assert len(steps) > 1 and times == sorted(times) and len(set(times)) == len(times)
    counts = [sum(e.id.startswith("region/") for e in u.entities) for _t, u in steps]
    assert counts[-1] == len(geojson["features"])  # the last day's state is the run's result
    assert all(u.deletions[0].type == 1 for _t, u in steps)


def test_sidecar_density_is_an_occupancy_grid(sidecar: Path, rec: Path, analysis) -> None:
    from mcap_ros2.decoder import DecoderFactory
    from rosbags.typesys import Stores, get_typestore

    msgs = _messages(sidecar)
    ((t, schema, data),) = msgs[DENSITY_TOPIC]
    assert schema.name == "nav_msgs/msg/OccupancyGrid" and schema.encoding == "ros2msg"
    assert t == _recording_start(rec)
    grid = get_typestore(Stores.ROS2_HUMBLE).deserialize_cdr(data, "nav_msgs/msg/OccupancyGrid")
    g = analysis.density.grid
    assert (grid.info.height, grid.info.width) == g.shape
    assert (grid.info.origin.position.x, grid.info.origin.position.y) == pytest.approx(g.origin, abs=1e-9)
    assert grid.info.resolution == pytest.approx(g.resolution)
    cells = np.asarray(grid.data, np.int8).reshape(g.shape)
    np.testing.assert_array_equal(cells < 0, ~np.asarray(analysis.density.observed))
    assert cells.max() == 100
    # the peak cell of the density is the 100 cell
    vals = np.where(analysis.density.observed, analysis.density.values, -np.inf)
    assert cells.flat[int(np.argmax(vals))] == 100
    # and a ROS 2 decoder built from the schema text decodes every density message
    with sidecar.open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        decoded = [
            m for _s, _c, _m, m in reader.iter_decoded_messages(topics=[DENSITY_TOPIC, DENSITY_BY_DAY_TOPIC])
        ]
    assert len(decoded) == 1 + len(msgs[DENSITY_BY_DAY_TOPIC]) and all(
        m.header.frame_id == "map" for m in decoded
    )


def test_default_output_beside_the_recording(rec: Path) -> None:
    assert main(["export", str(rec), "--format", "png"]) == 0
    png = rec.with_name("rec.regions.png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    folder = rec.parent / "outdir"
    folder.mkdir()
    assert main(["export", str(rec), "--format", "geojson", "--out", str(folder)]) == 0
    assert (folder / "rec.regions.geojson").is_file()


def test_rerun_rrd_has_the_entities(rec: Path, geojson: dict, analysis) -> None:
    pytest.importorskip("rerun")
    out = rec.with_name("rec.rrd")
    assert main(["export", str(rec), "--format", "rerun", "--out", str(out)]) == 0
    assert out.stat().st_size > 0
    try:
        from rerun.chunk import RrdReader
    except ImportError:
        pytest.skip("this rerun-sdk has no RRD reader")
    schema = RrdReader(out).store().schema()
    paths = set(schema.entity_paths())
    for f in geojson["features"]:
        assert f"/result/regions/{f['properties']['id']}" in paths
        assert f"/by_day/regions/{f['properties']['id']}" in paths
    assert sum(p.startswith("/result/tables/") for p in paths) == analysis.summary["counts"]["tabletops"]
    assert {"/result/chair_clusters", "/result/density", "/result/density/values"} <= paths
    assert "time" in {c.name for c in schema.index_columns()}


def _one_line_error(capsys: pytest.CaptureFixture[str], argv: list[str], needle: str) -> None:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and needle in err and "Traceback" not in err, err


def test_bad_input_is_one_line(
    rec: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    _one_line_error(capsys, ["export", str(rec), "--format", "kml"], "unknown format 'kml'")
    _one_line_error(
        capsys, ["export", str(rec), "--out", str(tmp_path / "missing" / "x.mcap")], "does not exist"
    )
    _one_line_error(capsys, ["export", str(rec), "--out", str(rec / "x.mcap")], "is a file, not a folder")
    _one_line_error(
        capsys, ["export", str(rec), "--format", "geojson", "--out", str(rec)], "overwrite the recording"
    )
    _one_line_error(
        capsys,
        ["export", str(tmp_path / "nope.mcap"), "--format", "geojson", "--out", str(tmp_path / "x.geojson")],
        "nope.mcap",
    )
    monkeypatch.setitem(sys.modules, "rerun", None)  # rerun-sdk not installed
    _one_line_error(
        capsys,
        ["export", str(rec), "--format", "rerun", "--out", str(tmp_path / "x.rrd")],
        "pip install 'hcviz[rerun]'",
    )
    assert not (tmp_path / "x.rrd").exists() and not list(tmp_path.glob(".x.rrd*"))


def test_app_export_panel_writes_and_downloads(tmp_path: Path) -> None:
    import viser

    from hcviz.app.server import build_app
    from hcviz_testkit.app_fixtures import ObservedSource

    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    handle = build_app(
        ObservedSource(
            synthetic_recording_with_store(
                tmp_path / "app.mcap", 24, seed=2, frames_per_sweep=1, image_size=(32, 24)
            )
        ),
        server,
    )
    try:
        assert handle.wait_until_processed(60) and handle.state.wait_idle(20)
        sent: list[tuple[str, int]] = []

        class Client:
            def send_file_download(self, name: str, content: bytes) -> None:
                sent.append((name, len(content)))

        class Event:
            client = Client()

        path = handle.panels.export.export_for_tool(Event(), "foxglove")
        assert path == handle.state.export_dir() / "app.hcviz.mcap" and path.is_file()
        assert sent == [("app.hcviz.mcap", path.stat().st_size)]
        ((_t, update),) = _scene_updates(path, REGIONS_TOPIC)
        assert sum(e.id.startswith("region/") for e in update.entities) == handle.state.analysis.n_regions
        handle.panels.export.export_foxglove.value = True  # the button runs the same (no client: no download)
        assert "wrote" in handle.panels.export.md_export.content
    finally:
        handle.stop()


def test_geojson_export_labels_equal_process(rec: Path, geojson: dict, tmp_path: Path) -> None:
    """The export labels the regions as `hcviz process` does: the same label, confidence and
    evidence, the regions' use over time included."""
    assert main(["process", str(rec), "--out", str(tmp_path / "out")]) == 0
    want = json.loads((tmp_path / "out" / "regions.geojson").read_text())["features"]
    keys = ("id", "label", "label_confidence", "label_evidence")
    got = [{k: f["properties"][k] for k in keys} for f in geojson["features"]]
    assert got == [{k: f["properties"][k] for k in keys} for f in want]
    assert all("occupancy" in f["properties"]["label_evidence"] for f in want)
