"""Region labels in headless Chromium (Playwright, the system's Chromium): a click on a region in
the 3D view shows its label and evidence; a corrected label is saved beside the recording and
changes the labels' score the page shows."""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import pytest
from shapely.geometry import Point

from hcviz.app.server import AppHandle, serve
from hcviz_testkit.browser import chromium, open_page
from hcviz_testkit.profile_data import desk_recording

pytestmark = pytest.mark.browser


def _wait(cond, timeout: float = 30.0) -> None:
    deadline = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError("timed out")
        time.sleep(0.05)


@pytest.fixture(scope="module")
def app(tmp_path_factory: pytest.TempPathFactory):
    rec = desk_recording(tmp_path_factory.mktemp("labels-e2e") / "desk.mcap", days=3)
    handle = serve(rec, host="127.0.0.1", port=0, block=False)
    assert handle.wait_until_processed(120)
    assert handle.state.wait_idle(60)
    yield handle
    handle.stop()


@pytest.fixture(scope="module")
def page(app: AppHandle):
    with chromium() as b:
        pg = open_page(b, app.url, width=1400, height=900, timeout_s=120)
        yield pg
        pg.context.close()


def _pixel(app: AppHandle, page, xy: tuple[float, float]) -> tuple[float, float]:
    """Where the floor point ``xy`` is on the page's canvas (the camera the browser reports)."""
    import viser.transforms as vtf

    (client,) = app.server.get_clients().values()
    cam = client.camera
    rot = vtf.SO3(np.asarray(cam.wxyz)).as_matrix()
    local = (np.array([xy[0], xy[1], 0.02]) - np.asarray(cam.position)) @ rot  # x right, y down, z forward
    assert local[2] > 0
    ty = np.tan(cam.fov / 2)
    u, v = local[0] / local[2] / (ty * cam.aspect), local[1] / local[2] / ty
    box = page.locator("canvas").first.bounding_box()
    return box["x"] + (u + 1) / 2 * box["width"], box["y"] + (v + 1) / 2 * box["height"]


def test_click_a_region_for_its_label_then_correct_it(app: AppHandle, page) -> None:
    a = app.state.analysis
    region = a.reasoning.regions[0]
    rid, lab = str(region.id), a.labels[str(region.id)]
    time.sleep(1.0)  # the page has framed the floor and reported its camera
    # a point of the region away from its written label (the label is an overlay over the canvas)
    inner = region.polygon.buffer(-0.1)
    label_at = region.polygon.representative_point()
    x0, y0, x1, y1 = inner.bounds
    grid = [
        (x, y) for x in np.linspace(x0, x1, 9) for y in np.linspace(y0, y1, 9) if inner.contains(Point(x, y))
    ]
    target = max(grid, key=lambda p: Point(p).distance(label_at))
    page.mouse.click(*_pixel(app, page, target))
    _wait(lambda: app.labels.region.value == rid)
    page.get_by_text(f"{lab.label} (confidence {lab.confidence:.2f})", exact=False).first.wait_for(
        timeout=20_000
    )
    page.get_by_text(f"rule: {lab.evidence['rule']}", exact=False).first.wait_for(timeout=20_000)
    page.get_by_text("label accuracy: –", exact=False).first.wait_for(timeout=20_000)

    wrong = "meeting" if lab.label != "meeting" else "kitchen"
    page.get_by_role("combobox", name="True kind").click()
    page.get_by_role("option", name=wrong, exact=True).click()
    _wait(lambda: app.labels.kind.value == wrong)
    page.get_by_role("button", name="Save label correction").click()
    ref: Path = app.state.book.path
    _wait(lambda: ref.exists() and json.loads(ref.read_text())["features"])
    feats = json.loads(ref.read_text())["features"]
    assert [f["properties"]["kind"] for f in feats] == [wrong]
    page.get_by_text("label accuracy: 0% over 1 region", exact=False).first.wait_for(timeout=30_000)

    page.get_by_role("combobox", name="True kind").click()
    page.get_by_role("option", name=lab.label, exact=True).click()
    _wait(lambda: app.labels.kind.value == lab.label)
    page.get_by_role("button", name="Save label correction").click()
    _wait(lambda: json.loads(ref.read_text())["features"][0]["properties"]["kind"] == lab.label)
    page.get_by_text("label accuracy: 100% over 1 region", exact=False).first.wait_for(timeout=30_000)
