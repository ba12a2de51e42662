"""The app on a floor of a shared PostGIS memory (`hcviz view [REC] --store URL`): every robot's
and recording's sweeps of the floor in one index, a robot/recording filter on the selection, the
regions equal to those the memory gives for the same scope; a recording that is not on this
machine still counts through its stored observations."""

from __future__ import annotations

import csv
import json
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from hcviz.analysis import reasoning_to_geojson
from hcviz.analysis.analyser import Analyser
from hcviz.app.floor_source import FloorSource
from hcviz.app.state import AppState
from hcviz.cli import main
from hcviz.errors import HcvizError, StoreError
from hcviz.io_util import dumps_json
from hcviz.memory.postgis import SWEEP_SHIFT, PostGISStore
from hcviz_testkit.replica import small_replica_args


def _polygons(geojson: dict) -> list[list]:
    """The region polygons of a regions GeoJSON, rounded and sorted (viewpoints left aside)."""
    polys = [np.round(np.asarray(f["geometry"]["coordinates"][0]), 6).tolist() for f in geojson["features"]]
    return sorted(polys)


def _memory_regions(url: str, params, **scope) -> list[list]:
    """The regions the memory itself gives for ``scope`` (floor, robot), every stored sweep."""
    with PostGISStore(url, readonly=True, **scope) as view:
        return _polygons(reasoning_to_geojson(Analyser(view).analyse(params).reasoning))


def _recording_regions(url: str, recording: Path, params) -> list[list]:
    """The regions of one recording's part of the memory alone."""
    with PostGISStore(url, recording=str(recording.resolve()), readonly=True) as part:
        return _polygons(reasoning_to_geojson(Analyser(part).analyse(params).reasoning))


@dataclass
class Floor:
    url: str
    a: Path
    b: Path
    tmp: Path


@pytest.fixture(scope="module")
def floor(postgres_server, tmp_path_factory: pytest.TempPathFactory) -> Floor:
    """Two robots' recordings of one floor; robot b processed into a fresh PostGIS memory by
    another process (`hcviz process B --store URL --robot rb`), robot a not yet."""
    tmp = tmp_path_factory.mktemp("floor")
    url = postgres_server.new_database()
    a, b = tmp / "a" / "robot_a.mcap", tmp / "b" / "robot_b.mcap"
    assert main([*small_replica_args(a, sweeps=3, width=160, height=120, workers=1), "--seed", "3"]) == 0
    assert main([*small_replica_args(b, sweeps=3, width=160, height=120, workers=1), "--seed", "7"]) == 0
    assert main(["process", str(b), "--store", url, "--robot", "rb", "--out", str(tmp / "pg_b")]) == 0
    return Floor(url, a, b, tmp)


def test_floor_view_shows_every_robot_with_a_filter(floor: Floor) -> None:
    url, a, b, tmp_path = floor.url, floor.a, floor.b, floor.tmp
    # the app is opened on robot a: it perceives a into the memory and shows b's sweeps too
    source = FloorSource(url, recording=a, robot="ra")
    assert source.floor == "map" and source.robots() == ["ra", "rb"]
    assert source.recording_names() == sorted([str(a.resolve()), str(b.resolve())])
    state = AppState(source)
    assert len(state.index) == 6 and len({int(s.sweep_id) for s in state.index}) == 6
    state.start()
    try:
        assert state.wait_until_processed(600)
        assert len(state.selected_sweep_ids()) == 6  # a perceived by the app, b from the memory
        params = state.params
        whole = _polygons(state.regions_geojson())
        assert whole and whole == _memory_regions(url, params, floor="map")
        # the same floor through `hcviz process A B --store URL` (regions per floor)
        out = tmp_path / "fleet"
        assert main(["process", str(a), str(b), "--store", url, "--out", str(out)]) == 0
        fleet = json.loads((out / "map" / "regions.geojson").read_text())
        assert whole == _polygons(fleet)
        # the same file as the app's, viewpoints included; profiles per floor as for one recording
        assert fleet == json.loads(dumps_json(state.regions_geojson()))
        assert all(f["properties"]["viewpoints"] for f in fleet["features"])
        rows = list(csv.DictReader((out / "map" / "profiles.csv").open()))
        assert {r["region_id"] for r in rows} == {str(f["properties"]["id"]) for f in fleet["features"]}
        observed = sum(int(r["observed_sweeps"]) for r in rows if r["region_id"] == rows[0]["region_id"])
        assert 0 < observed <= 6

        b_keys = {int(s.sweep_id) for s in state.index if s.robot == "rb"}
        state.set_sweep_filter(robot="rb")
        assert state.wait_idle(60)
        assert set(state.analysis.sweep_ids) == b_keys and len(b_keys) == 3
        only_b = _polygons(state.regions_geojson())
        assert only_b == _memory_regions(url, params, floor="map", robot="rb")
        assert only_b == _polygons(json.loads((tmp_path / "pg_b" / "regions.geojson").read_text()))
        assert state.summary()["floor"] == {"floor": "map", "robot": "rb", "recording": None}

        state.set_sweep_filter(recording=str(a.resolve()))
        assert state.wait_idle(60)
        assert len(state.analysis.sweep_ids) == 3 and not set(state.analysis.sweep_ids) & b_keys
        assert _polygons(state.regions_geojson()) == _recording_regions(url, a, params)
        assert whole != only_b or whole != _polygons(state.regions_geojson())  # the filter matters

        with pytest.raises(HcvizError, match="robot 'nobody' is not on this floor"):
            state.set_sweep_filter(robot="nobody")
        assert state.sweep_filter == (None, str(a.resolve()))  # unchanged
    finally:
        state.stop()

    # robot b's file is gone from this machine: its sweeps still come from the memory
    shutil.move(b.parent, tmp_path / "elsewhere")
    try:
        only_memory = FloorSource(url)  # no recording: the memory's one floor
        assert only_memory.floor == "map" and len(only_memory.sweep_index()) == 6
        b_key = min(b_keys)
        with pytest.raises(HcvizError, match="not on this machine"):
            only_memory.read_sweep(b_key)
        a_key = min(int(s.sweep_id) for s in only_memory.sweep_index() if s.robot == "ra")
        assert a_key >> SWEEP_SHIFT != b_key >> SWEEP_SHIFT
        assert only_memory.read_sweep(a_key).frames
        state2 = AppState(only_memory)
        state2.start()
        try:
            assert state2.wait_until_processed(120)
            assert _polygons(state2.regions_geojson()) == whole
        finally:
            state2.stop()
    finally:
        shutil.move(tmp_path / "elsewhere", b.parent)

    with pytest.raises(StoreError, match="floor 'roof' is not in the memory"):
        FloorSource(url, floor="roof")


def test_view_without_a_recording_needs_a_shared_memory(capsys: pytest.CaptureFixture) -> None:
    assert main(["view"]) == 2
    assert "give a recording (or --store postgresql://" in capsys.readouterr().err


@pytest.mark.browser
def test_floor_page_filters_by_robot(floor: Floor) -> None:
    """`hcviz view --store URL` in headless Chromium: the Robot dropdown restricts the regions to
    that robot's sweeps, as the memory gives them."""
    from hcviz.app.server import serve
    from hcviz.params import Params
    from hcviz_testkit.browser import chromium, open_page, regions_line

    assert (
        main(
            ["process", str(floor.a), "--store", floor.url, "--robot", "ra", "--out", str(floor.tmp / "pg_a")]
        )
        == 0
    )
    params = Params()
    n_all = len(_memory_regions(floor.url, params, floor="map"))
    n_rb = len(_memory_regions(floor.url, params, floor="map", robot="rb"))
    assert n_all != n_rb  # else the page could not show the filter working
    app = serve(None, host="127.0.0.1", port=0, block=False, store=floor.url)
    try:
        assert app.wait_until_processed(120)
        with chromium() as browser:
            page = open_page(browser, app.url, timeout_s=120)
            page.get_by_text("floor map: 2 recording(s) of 2 robot(s)").wait_for(timeout=20_000)
            page.wait_for_function(
                "n => [...document.querySelectorAll('p')].some(p => p.textContent.trim() === `regions: ${n}`)",
                arg=n_all,
                timeout=30_000,
            )
            page.get_by_role("combobox", name="Robot").click()
            page.get_by_role("option", name="rb").click()
            page.wait_for_function(
                "n => [...document.querySelectorAll('p')].some(p => p.textContent.trim() === `regions: ${n}`)",
                arg=n_rb,
                timeout=30_000,
            )
            assert app.state.sweep_filter == ("rb", None)
            assert regions_line(page) == f"regions: {n_rb}"
            assert not page.hc_errors
            page.context.close()
    finally:
        app.stop()


def test_export_reads_the_recordings_part_of_the_memory(floor: Floor) -> None:
    """`hcviz export B --store URL`: from robot b's rows in PostGIS, nothing written beside B."""
    out = floor.tmp / "export_b.geojson"
    assert main(["export", str(floor.b), "--format", "geojson", "--store", floor.url, "--out", str(out)]) == 0
    assert json.loads(out.read_text()) == json.loads((floor.tmp / "pg_b" / "regions.geojson").read_text())
    assert not floor.b.with_suffix(".hcdb").exists()
    rrd = floor.tmp / "b.rrd"
    assert (
        main(
            [
                "export",
                str(floor.b),
                "--format",
                "rerun",
                "--store",
                floor.url,
                "--out",
                str(rrd),
                "--over-time",
            ]
        )
        == 0
    )
    assert rrd.stat().st_size > 0 and not floor.b.with_suffix(".hcdb").exists()


def test_follow_a_growing_recording_into_the_memory(tmp_path: Path, postgis_url: str, capsys) -> None:
    """`process REC --follow --store URL`: each sweep into the recording's part of the memory as it
    completes; the regions of the finished file, nothing written beside it."""
    from hcviz_testkit.growing import GrowingCopy, finished_replica

    src, regions = finished_replica(tmp_path / "src")
    grow = tmp_path / "live" / "live.mcap"
    grow.parent.mkdir()
    writer = GrowingCopy(src, grow, piece=16 << 10, pause_s=0.03)
    writer.start()
    rc = main(
        [
            "process",
            str(grow),
            "--out",
            str(tmp_path / "out"),
            "--follow",
            "--store",
            postgis_url,
            "--robot",
            "rf",
        ]
    )
    err = capsys.readouterr().err
    writer.join()
    assert rc == 0, err
    assert json.loads((tmp_path / "out" / "regions.geojson").read_text()) == regions
    assert not grow.with_suffix(".hcdb").exists()
    with PostGISStore(postgis_url, recording=str(grow.resolve()), readonly=True) as part:
        assert part.robot == "rf" and len(part.sweeps()) == 3
    assert main(["evaluate", str(grow), "--follow", "--store", postgis_url, "--json"]) == 2  # no truth beside
    shutil.copy(src.with_suffix(".truth.json"), grow.with_suffix(".truth.json"))
    capsys.readouterr()
    assert main(["evaluate", str(grow), "--follow", "--store", postgis_url, "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["sweeps"]["cached"] == 3
