"""The page applies a node's properties sent in one message (:func:`hcviz.app.viser_adapter.set_props`,
what the final regions' in-place updates send) as it does viser's one-per-property updates, and a
page that connects later shows the latest of them (headless Chromium, the system's Chromium)."""

from __future__ import annotations

import io
import time
from collections.abc import Iterator

import numpy as np
import pytest
import viser
from PIL import Image

from hcviz.app.viser_adapter import set_props
from hcviz_testkit.browser import chromium

pytestmark = pytest.mark.browser

LEFT = np.array([[-3.0, -1.0, 0.0], [-0.5, -1.0, 0.0], [-0.5, 1.0, 0.0], [-3.0, 1.0, 0.0]], np.float32)
FACES = np.array([[0, 1, 2], [0, 2, 3]], np.uint32)


def _colour_mask(page, which: str) -> np.ndarray:
    """Pixels of the view that are clearly red (``which='red'``) or green (below the notification
    and the panel, right of the axes gizmo)."""
    img = np.asarray(Image.open(io.BytesIO(page.screenshot())).convert("RGB")).astype(int)[280:520, 60:]
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    return ((r > g + 60) & (r > b + 60)) if which == "red" else ((g > r + 40) & (g > b + 40))


def _wait_for(page, cond, timeout_s: float = 60.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not cond(page):
        if time.monotonic() > deadline:
            raise AssertionError("the page did not show the expected colours in time")
        time.sleep(0.5)


@pytest.fixture(scope="module")
def server() -> Iterator[viser.ViserServer]:
    srv = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    srv.scene.set_up_direction("+z")
    srv.initial_camera.position = (0.0, -0.5, 9.0)
    srv.initial_camera.look_at = (0.0, 0.0, 0.0)
    yield srv
    srv.stop()


def test_one_message_moves_and_recolours_a_mesh_in_the_page(server: viser.ViserServer) -> None:
    mesh = server.scene.add_mesh_simple(
        "/m", LEFT, FACES, color=(255, 0, 0), side="double", flat_shading=True
    )
    url = f"http://127.0.0.1:{server.get_port()}"
    with chromium() as browser:
        ctx = browser.new_context(viewport={"width": 800, "height": 600})
        page = ctx.new_page()
        page.goto(url)
        _wait_for(page, lambda p: _colour_mask(p, "red").sum() > 2000)
        red = _colour_mask(page, "red")
        red_x = float(np.nonzero(red)[1].mean())
        moved = LEFT + np.array([3.5, 0.0, 0.0], np.float32)  # x from 0.5 to 3
        assert set_props(mesh, vertices=moved, color=(0, 255, 0)) == 2
        _wait_for(page, lambda p: _colour_mask(p, "green").sum() > 2000 and _colour_mask(p, "red").sum() < 50)
        green_x = float(np.nonzero(_colour_mask(page, "green"))[1].mean())
        assert abs(green_x - red_x) > 100  # moved across the view, not only recoloured
        # A page that connects now is sent the node as it is: the latest vertices and colour.
        late = browser.new_context(viewport={"width": 800, "height": 600}).new_page()
        late.goto(url)
        _wait_for(late, lambda p: _colour_mask(p, "green").sum() > 2000)
        assert _colour_mask(late, "red").sum() < 50
        late_x = float(np.nonzero(_colour_mask(late, "green"))[1].mean())
        assert abs(late_x - green_x) < 20
        late.context.close()
        ctx.close()
