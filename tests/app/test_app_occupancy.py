"""The occupancy panel and layer without a browser: a real viser server and app on the desk
recording (a desk used 8:30–17:00 on weekdays, its real store), driven by setting handle values
and calling the click handlers from Python."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from hcviz.app.occupancy import occupancy_rgb
from hcviz.app.panel_base import NO_REGION
from hcviz.app.server import AppHandle
from hcviz_testkit.app_fixtures import processed_app
from hcviz_testkit.profile_data import DESK, T0, UNOBSERVED_HOURS, desk_recording

DAY, HOUR = 86400.0, 3600.0


@pytest.fixture(scope="module")
def app(tmp_path_factory: pytest.TempPathFactory):
    handle = processed_app(desk_recording(tmp_path_factory.mktemp("occupancy") / "desk.mcap", days=7))
    yield handle
    handle.stop()


def _sweep_at(app: AppHandle, t: float) -> int:
    return min(range(len(app.state.index)), key=lambda i: abs(app.state.index[i].start_ns * 1e-9 - t))


def test_clicking_the_desk_shows_its_profile(app: AppHandle) -> None:
    occ = app.occupancy
    assert occ.click(DESK[0] + 10.0, DESK[1]) is None and occ.region.value == NO_REGION
    assert not occ.plot.visible
    # a click on the regions' fill: the ray from above the desk
    occ.click_event(SimpleNamespace(ray_origin=(DESK[0], DESK[1], 10.0), ray_direction=(0.0, 0.0, -1.0)))
    rid = occ.region.value
    assert rid != NO_REGION and occ.plot.visible
    bars, unknown, model = occ.plot.figure.data
    presence = dict(zip(bars.x.tolist(), bars.y.tolist()))
    assert sorted(unknown.x.tolist()) == list(UNOBSERVED_HOURS)  # unknown, not zero bars
    assert not set(presence) & set(UNOBSERVED_HOURS)
    assert presence[11] > 0.6 and presence[3] == 0.0  # five workdays of seven at 11h
    assert np.nanargmax(np.asarray(model.y, float)) in range(9, 17)
    assert "of" in occ.md.content and rid in occ.md.content


def test_layer_colours_regions_by_predicted_occupancy_at_the_scrubbed_time(app: AppHandle) -> None:
    p = app.panels
    p.view.layer_boxes["occupancy"].value = True
    assert app.state.layers["occupancy"]
    p.time.sweep.value = _sweep_at(app, T0 + 2 * DAY + 11 * HOUR)  # Wednesday 11:20
    busy = dict(app.occupancy.colours)
    now = app.occupancy.predicted_now()
    assert len(busy) == 1 and list(now.values())[0] > 0.5
    p.time.sweep.value = _sweep_at(app, T0 + 2 * DAY + 3 * HOUR)  # Wednesday 03:20
    quiet = dict(app.occupancy.colours)
    assert list(app.occupancy.predicted_now().values())[0] < 0.2
    rid = next(iter(busy))
    assert busy[rid] == occupancy_rgb(now[rid]) and busy[rid] != quiet[rid]
    assert busy[rid][0] > quiet[rid][0] and busy[rid][2] < quiet[rid][2]  # red when busy, blue when quiet
    assert "predicted" in app.occupancy.md_at.content or app.occupancy.region.value == NO_REGION
