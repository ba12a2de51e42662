"""End to end in headless Chromium (Playwright, sync API, the system's /usr/bin/chromium):
the app on a small simulated recording, perception running live, then the GUI driven like a user.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import pytest

from hcviz.app.server import AppHandle, serve
from hcviz.params import Params
from hcviz_testkit.browser import (
    chromium,
    close_notifications,
    input_by_label,
    open_page,
    regions_line,
    set_slider_and_time,
)

pytestmark = pytest.mark.browser

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from hcviz.sim.simulate import simulate

    out = tmp_path_factory.mktemp("app-e2e") / "office.mcap"
    simulate(
        "replica",
        2,
        out,
        seed=0,
        pattern="medium",
        width=320,
        height=240,
        workers=2,
        progress=False,
        max_sweeps=6,
    )
    return out


@pytest.fixture(scope="module")
def app(recording: Path):
    handle = serve(recording, host="127.0.0.1", port=0, block=False)
    yield handle
    handle.stop()


@pytest.fixture(scope="module")
def browser():
    with chromium() as b:
        yield b


@pytest.fixture(scope="module")
def page(app: AppHandle, browser):
    pg = open_page(browser, app.url, width=1400, height=900, timeout_s=120)
    yield pg
    pg.context.close()


def _expected(app: AppHandle, params: Params) -> dict[str, int]:
    """The counts Algorithm 1 gives for ``params`` on the stored observations (independently)."""
    from hcviz.reasoning import run_reasoning

    store = app.state.source.open_store()
    try:
        batch = store.query(None, sweep_ids=app.state.selected_sweep_ids())
    finally:
        store.close()
    return run_reasoning(batch, params).counts


def test_perception_runs_live_with_progress(app: AppHandle, page) -> None:
    # The progress line counts up while perception runs; at the end every sweep is processed.
    total = len(app.state.index)
    page.get_by_text(f"processed: {total} / {total} sweeps", exact=True).wait_for(timeout=170_000)
    assert app.wait_until_processed(30)
    assert app.state.progress.error is None, app.state.progress.error
    a = app.state.analysis
    assert a.sweep_ids == sorted(int(s.sweep_id) for s in app.state.index)
    assert a.n_regions > 0, "the simulated office's tables make regions"
    page.get_by_text(f"regions: {a.n_regions}", exact=True).wait_for(timeout=20_000)
    page.get_by_text(f"expanded regions: {a.n_expanded}", exact=True).wait_for(timeout=20_000)


def test_second_open_is_instant(app: AppHandle, recording: Path) -> None:
    assert app.state.progress.finished
    t = time.perf_counter()
    again = serve(recording, host="127.0.0.1", port=0, block=False)
    try:
        assert not again.state.progress.running  # nothing left to process
        assert again.wait_until_processed(20)
        assert time.perf_counter() - t < 15
        assert again.state.analysis.n_regions == app.state.analysis.n_regions
    finally:
        again.stop()


def test_lowering_tau_p_lowers_expanded_regions(app: AppHandle, page) -> None:
    wide = dataclass_replace(app.state.params, "reasoning", tau_p=3.0)
    narrow = dataclass_replace(app.state.params, "reasoning", tau_p=0.0)
    want_wide, want_narrow = _expected(app, wide), _expected(app, narrow)
    set_slider_and_time_or_same(page, "τp (m)", 3.0, "expanded regions", want_wide["expanded_regions"])
    assert app.state.params.reasoning.tau_p == 3.0
    _, line = set_slider_and_time_or_same(
        page, "τp (m)", 0.0, "expanded regions", want_narrow["expanded_regions"]
    )
    assert app.state.params.reasoning.tau_p == 0.0
    assert line == f"expanded regions: {want_narrow['expanded_regions']}"
    assert want_narrow["expanded_regions"] <= want_wide["expanded_regions"]
    if want_wide["expanded_regions"] > 0 and want_wide["chair_clusters"] > 0:
        assert want_narrow["expanded_regions"] < want_wide["expanded_regions"]


def test_raising_table_min_area_lowers_regions(app: AppHandle, page) -> None:
    before = app.state.analysis.n_regions
    assert regions_line(page) == f"regions: {before}"
    want = _expected(app, dataclass_replace(app.state.params, "table_rules", min_area=4.0))["regions"]
    assert want < before
    _ms, line = set_slider_and_time(page, "Table min area", 4.0)
    assert line == f"regions: {want}"
    assert app.state.params.table_rules.min_area == 4.0


def test_draw_a_reference_polygon_by_clicking(app: AppHandle, page) -> None:
    ref = app.state.book.path
    assert ref == app.state.source.recording.with_name("office.reference.geojson")
    page.get_by_role("combobox", name="Mode").click()
    page.get_by_role("option", name="draw").click()
    _wait(lambda: app.panels.annotation.mode.value == "draw")
    box = page.locator("canvas").first.bounding_box()
    cx, cy = box["x"] + box["width"] * 0.42, box["y"] + box["height"] * 0.55
    for dx, dy in [(-90, 60), (60, 60), (60, -50), (-90, -50)]:
        n = len(app.state.draft)
        page.mouse.click(cx + dx, cy + dy)
        _wait(lambda n=n: len(app.state.draft) == n + 1)  # the click hit the floor
    drawn = list(app.state.draft)
    label = input_by_label(page, "Label")
    label.fill("meeting corner")
    label.press("Enter")
    _wait(lambda: app.panels.annotation.label.value == "meeting corner")
    page.get_by_role("button", name="Finish polygon").click()
    _wait(lambda: ref.exists() and json.loads(ref.read_text())["features"])
    feats = json.loads(ref.read_text())["features"]
    assert len(feats) == 1
    ring = feats[0]["geometry"]["coordinates"][0]
    assert ring[0] == ring[-1] and len(ring) == 5
    assert np.allclose(np.array(ring[:-1]), np.array(drawn))
    assert feats[0]["properties"]["label"] == "meeting corner"
    page.get_by_role("combobox", name="Mode").click()
    page.get_by_role("option", name="navigate").click()
    _wait(lambda: app.panels.annotation.mode.value == "navigate")


def test_toggle_the_heatmap(app: AppHandle, page) -> None:
    assert not app.state.layers["heatmap"]
    page.get_by_text("Density heatmap", exact=True).click()
    _wait(lambda: app.state.layers["heatmap"] and app.layers.scene.roots["heatmap"].visible)
    assert app.server.scene.get_handle_by_name("/hcviz/heatmap/image") is not None
    page.get_by_text("Density heatmap", exact=True).click()
    _wait(lambda: not app.state.layers["heatmap"] and not app.layers.scene.roots["heatmap"].visible)


def test_a_second_browser_shares_the_state_with_its_own_camera(app: AppHandle, page, browser) -> None:
    other = open_page(browser, app.url, width=900, height=700, timeout_s=120)
    try:
        assert regions_line(other) == regions_line(page) == f"regions: {app.state.analysis.n_regions}"
        clients = list(app.server.get_clients().values())
        assert len(clients) >= 2
        # A change made in the first browser shows in the second.
        want = _expected(app, dataclass_replace(app.state.params, "table_rules", min_area=0.3))["regions"]
        set_slider_and_time(page, "Table min area", 0.3)
        other.get_by_text(f"regions: {want}", exact=True).wait_for(timeout=20_000)
        # Own cameras: moving one client's camera leaves the other's where it was.
        a, b = clients[0], clients[1]
        _wait(lambda: a.camera.position is not None and b.camera.position is not None)
        before = np.asarray(b.camera.position).copy()
        pos = np.asarray(a.camera.position)
        a.camera.position = (pos[0] + 2.0, pos[1], pos[2])
        _wait(lambda: np.allclose(np.asarray(a.camera.position), (pos[0] + 2.0, pos[1], pos[2]), atol=1e-3))
        time.sleep(0.5)
        assert np.allclose(np.asarray(b.camera.position), before)
        assert [e for e in other.hc_errors if "WebGL" not in e] == []
    finally:
        other.context.close()


def test_a_new_page_frames_the_floor_and_scores_against_truth(app: AppHandle, page, browser) -> None:
    import viser.transforms as vtf

    # A page that connects gets a camera (as the browser reports it) looking down at all the floor.
    before = set(app.server.get_clients())
    other = open_page(browser, app.url, width=1100, height=800, timeout_s=120)
    try:
        _wait(lambda: set(app.server.get_clients()) - before)
        (cid,) = set(app.server.get_clients()) - before
        x0, y0, x1, y1 = app.layers.floor.bounds
        corners = np.array([[x, y, 0.0] for x in (x0, x1) for y in (y0, y1)])

        def floor_in_view() -> tuple[bool, np.ndarray]:
            """Whether every floor corner is in front of the camera and inside its image."""
            cam = app.server.get_clients()[cid].camera
            rot = vtf.SO3(np.asarray(cam.wxyz)).as_matrix()
            local = (corners - np.asarray(cam.position)) @ rot  # x right, y down, z forward
            ty = np.tan(cam.fov / 2)
            u, v = local[:, 0] / local[:, 2] / (ty * cam.aspect), local[:, 1] / local[:, 2] / ty
            ok = (local[:, 2] > 0).all() and np.abs(v).max() < 1 and u.min() > -1 and u.max() < 1
            return bool(ok), np.stack([u, v, local[:, 2]])

        # The page is framed again once its first camera report arrives (its own field of view and
        # size): wait for that round trip rather than a fixed time, which a busy machine outlasts.
        deadline = time.monotonic() + 30.0
        ok, seen = floor_in_view()
        while not ok and time.monotonic() < deadline:
            time.sleep(0.25)
            ok, seen = floor_in_view()
        assert ok, f"all of the floor in view, in front of the camera (u, v, depth of the corners: {seen})"
    finally:
        other.context.close()
    # One click scores against the truth's reference regions; the metrics show it.
    page.get_by_role("button", name="Reset to paper defaults").click()  # earlier tests moved sliders
    _wait(lambda: app.state.params == Params())
    n_truth = len(app.state.truth_references)
    assert n_truth > 0
    page.get_by_role("button", name="Score against truth references").click()
    _wait(lambda: app.state.score_set == "truth")
    assert app.state.wait_idle(30)
    r = app.state.analysis.summary["regions"]
    assert r["reference"] == n_truth and r["reference_covered"] > 0
    for text in (
        "scored against: truth references",
        f"reference covered: {r['reference_covered']} / {n_truth}",
        f"mean IoU: {r['mean_iou']:.2f}",
    ):
        page.get_by_text(text, exact=False).first.wait_for(timeout=20_000)
    page.get_by_role("button", name="Score against my reference regions").wait_for(timeout=20_000)
    # (left on: the README screenshot shows the score against the truth)


def test_screenshot_for_the_readme(app: AppHandle, page) -> None:
    page.get_by_role("button", name="Reset to paper defaults").click()
    _wait(lambda: app.state.params == Params())
    assert app.state.wait_idle(20)
    line = page.get_by_text(f"regions: {app.state.analysis.n_regions}", exact=True)
    line.wait_for(timeout=20_000)
    line.scroll_into_view_if_needed()  # the metrics at the top of the panel
    close_notifications(page)
    time.sleep(4.0)  # let the software renderer draw the last frames
    out = ROOT / "docs" / "screenshot.png"
    out.parent.mkdir(parents=True, exist_ok=True)
    page.screenshot(path=str(out))
    from PIL import Image

    img = np.asarray(Image.open(out).convert("RGB")).astype(float)
    assert img.shape[:2] == (900, 1400)
    scene = img[:, : int(1400 * 0.68)]
    # The final regions are visible: hiding their layer changes the picture where they are (each
    # region is filled by its label's colour, so no one colour marks them all).
    app.state.set_layer("regions", False)
    _wait(lambda: not app.layers.scene.roots["regions"].visible)
    time.sleep(4.0)
    hidden_png = out.with_name("screenshot-without-regions.png")
    page.screenshot(path=str(hidden_png))
    app.state.set_layer("regions", True)
    hidden = np.asarray(Image.open(hidden_png).convert("RGB")).astype(float)[:, : int(1400 * 0.68)]
    hidden_png.unlink()
    changed = np.abs(scene - hidden).sum(axis=2) > 30
    assert changed.mean() > 0.001, "the final regions are visible in the screenshot"
    assert page.hc_errors == [] or all("WebGL" in e for e in page.hc_errors), page.hc_errors
    # Export: a PNG of the view rendered by the browser, saved beside the recording.
    png = app.panels.export.export_view_png(None)
    view = np.asarray(Image.open(png).convert("RGB")).astype(float)
    assert png.parent == app.state.export_dir() and view.shape[0] > 100 and view.std() > 5


# ----------------------------------------------------------------------------------------------


def dataclass_replace(params: Params, section: str, **kw: float) -> Params:
    import dataclasses

    return dataclasses.replace(params, **{section: dataclasses.replace(getattr(params, section), **kw)})


def set_slider_and_time_or_same(page, label: str, value: float, which: str, want: int) -> tuple[float, str]:
    """Set a slider; when the expected line already shows (no change to wait for), just set it."""
    if regions_line(page, which) == f"{which}: {want}":
        from hcviz_testkit.browser import mark_slider_input

        box = mark_slider_input(page, label)
        box.fill(str(value))
        box.press("Enter")
        time.sleep(1.0)
        line = regions_line(page, which)
        assert line == f"{which}: {want}"
        return 0.0, line
    return set_slider_and_time(page, label, value, which=which)


def _wait(cond, timeout: float = 20.0) -> None:
    deadline = time.monotonic() + timeout
    while not cond():
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.05)
