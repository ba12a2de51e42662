"""When is each region used, in the app: a region's occupancy profile as a plot in the panel, and
a layer that colours the final regions by their predicted occupancy at the scrubbed sweep's time.

Click a final region (in the ``regions`` or ``occupancy`` layer) or pick it in the "Occupancy"
folder: the panel shows its presence by hour of day (the observed fraction, with the counts on
hover; hours no sweep observed are marked unknown, not drawn as zero) and the periodic model's
prediction by hour. The profiles come from :func:`hcviz.analysis.profiles.region_profiles` over
the current analysis (computed on demand, once per analysis, with a store connection of the
calling thread).
"""

from __future__ import annotations

import threading
from typing import Any

import numpy as np
import viser

from hcviz.analysis.profiles import Profiles, RegionProfile, region_profiles
from hcviz.app.layers import Layers
from hcviz.app.panel_base import NO_REGION, RegionClicks, show_value
from hcviz.app.recompute import AppAnalysis
from hcviz.app.scene import ROOT
from hcviz.app.state import AppState

LAYER = "occupancy"
Z_OCCUPANCY = 0.03
"""Height of the occupancy fills (just above the regions layer)."""


def occupancy_rgb(p: float) -> tuple[int, int, int]:
    """Colour of a predicted probability: blue (0) → yellow (0.5) → red (1); grey when unknown."""
    if not np.isfinite(p):
        return (150, 150, 150)
    p = float(np.clip(p, 0.0, 1.0))
    if p < 0.5:
        a = p / 0.5
        return (int(40 + 215 * a), int(90 + 130 * a), int(220 - 180 * a))
    a = (p - 0.5) / 0.5
    return (255, int(220 - 180 * a), 40)


def profile_figure(profile: RegionProfile) -> Any:
    """A plotly figure of one region's profile by hour of day."""
    import plotly.graph_objects as go

    observed, present, presence = profile.by_hour
    hours = np.arange(24)
    known = observed > 0
    fig = go.Figure()
    fig.add_bar(
        x=hours[known],
        y=presence[known],
        name="observed presence",
        marker_color="#1f77b4",
        hovertext=[f"{p} of {o} sweeps" for p, o in zip(present[known], observed[known])],
    )
    fig.add_scatter(
        x=hours[~known],
        y=np.zeros(int((~known).sum())),
        mode="markers",
        name="not observed (unknown)",
        marker={"symbol": "x", "color": "#999999", "size": 8},
    )
    fig.add_scatter(x=hours, y=profile.model_by_hour(), mode="lines", name="model", line={"color": "#d62728"})
    fig.update_layout(
        title=f"region {profile.region_id}: {int(profile.observed.sum())} observing sweeps",
        xaxis={"title": "hour of day", "dtick": 3, "range": [-0.5, 23.5]},
        yaxis={"title": "presence", "range": [0, 1.05]},
        margin={"l": 40, "r": 10, "t": 40, "b": 40},
        legend={"orientation": "h", "y": -0.3},
        height=320,
    )
    return fig


class OccupancyView(RegionClicks):
    """The "Occupancy" panel folder and the ``occupancy`` layer of one app."""

    region: viser.GuiDropdownHandle[str]

    def __init__(self, server: viser.ViserServer, state: AppState, layers: Layers) -> None:
        import plotly.graph_objects as go

        self.server = server
        self.state = state
        self.click_z = Z_OCCUPANCY
        self.layers = layers
        self._lock = threading.RLock()
        self._profiles: tuple[int, Profiles] | None = None
        self._drawn: list[str] = []
        self.colours: dict[str, tuple[int, int, int]] = {}
        """The colour each region was last drawn with in the layer."""
        gui = server.gui
        with gui.add_folder("Occupancy", order=7):
            self.md = gui.add_markdown("click a final region (or pick one) for its occupancy profile")
            self.region = gui.add_dropdown("Region", (NO_REGION,), initial_value=NO_REGION)
            self.plot = gui.add_plotly(go.Figure(), aspect=1.3, visible=False)
            self.md_at = gui.add_markdown("")

        @self.region.on_update
        def _(_e: Any) -> None:
            self.show_region(None if self.region.value == NO_REGION else self.region.value)

        layers.analysis.region_click_handlers.append(self.click_event)
        state.on("analysis", lambda a: self.on_analysis(a))
        state.on("sweep", lambda _s: self.draw_layer())
        state.on("layers", lambda name, visible: self.draw_layer() if name == LAYER and visible else None)

    # -- data ------------------------------------------------------------------------------------

    def profiles(self) -> Profiles | None:
        """The profiles of the current analysis (computed once per analysis)."""
        a = self.state.analysis
        if a is None:
            return None
        with self._lock:
            if self._profiles is not None and self._profiles[0] == a.version:
                return self._profiles[1]
            store = self.state.source.open_store()
            try:
                found = region_profiles(store, a.analysis, a.params.profiles)
            finally:
                store.close()
            self._profiles = (a.version, found)
            return found

    def scrub_time(self) -> float | None:
        """The time under the scrubber: the current sweep's start."""
        st = self.state
        for info in st.index:
            if int(info.sweep_id) == st.current_sweep:
                t: float = info.start_ns * 1e-9
                return t
        return None

    # -- events ----------------------------------------------------------------------------------

    def on_analysis(self, a: AppAnalysis) -> None:
        ids = tuple(str(r.id) for r in a.reasoning.regions)
        with self._lock:
            self._profiles = None
        keep = self.region.value if self.region.value in ids else NO_REGION
        if tuple(self.region.options) != (NO_REGION, *ids):  # unchanged options are not sent again
            self.region.options = (NO_REGION, *ids)
        show_value(self.region, keep)
        if keep != NO_REGION:
            self.show_region(keep)
        self.draw_layer()

    def show_region(self, rid: str | None) -> None:
        profiles = self.profiles() if rid is not None else None
        if profiles is None or rid is None:
            self.plot.visible = False
            self.md.content = "click a final region (or pick one) for its occupancy profile"
            self.md_at.content = ""
            return
        prof = profiles.region(rid)
        self.plot.figure = profile_figure(prof)
        self.plot.visible = True
        s = prof.summary()
        seen = "–" if s["presence"] is None else f"{s['presence']:.0%}"
        self.md.content = (
            f"region **{rid}**: someone present in {s['present_sweeps']} of {s['observed_sweeps']} "
            f"observing sweeps ({seen}); {s['observed_hours']} of 24 hours observed"
        )
        t = self.scrub_time()
        if t is not None:
            ans = prof.at(t)
            obs = "unknown" if ans["presence"] is None else f"{ans['presence']:.0%}"
            pred = "unknown" if ans["predicted"] is None else f"{ans['predicted']:.2f}"
            self.md_at.content = (
                f"at {ans['weekday_name']} {ans['hour']:02d}h: predicted {pred}, "
                f"observed {obs} ({ans['present_sweeps']} of {ans['observed_sweeps']})"
            )

    def predicted_now(self) -> dict[str, float]:
        """Each region's predicted occupancy at the scrubbed time (NaN where unknown)."""
        profiles, t = self.profiles(), self.scrub_time()
        if profiles is None or t is None:
            return {}
        return {str(r.region_id): float(r.model.predict(t)) for r in profiles.regions}

    def draw_layer(self) -> None:
        """Colour the final regions by predicted occupancy at the scrubbed time (when shown)."""
        if not self.state.layers.get(LAYER, False) or self.state.analysis is None:
            return
        from hcviz.app.scene_geometry import polygon_triangles

        now = self.predicted_now()
        regions = {str(r.id): r for r in self.state.analysis.reasoning.regions}
        scene = self.server.scene
        with self._lock, self.server.atomic():
            for path in self._drawn:
                scene.remove_by_name(path)
            self._drawn = []
            self.colours = {}
            for rid, p in now.items():
                v, f = polygon_triangles([regions[rid].polygon], Z_OCCUPANCY)
                if len(f) == 0:
                    continue
                path = f"{ROOT}/{LAYER}/r{rid}"
                handle = scene.add_mesh_simple(
                    path, v, f, color=occupancy_rgb(p), opacity=0.6, side="double", flat_shading=True
                )

                def pick(_e: object, rid: str = rid) -> None:
                    show_value(self.region, rid)

                handle.on_click(pick)
                self._drawn.append(path)
                self.colours[rid] = occupancy_rgb(p)
