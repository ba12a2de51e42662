"""What the app writes out (no viser; a part of :class:`hcviz.app.state.AppState`): the regions
GeoJSON with each region's viewpoints, the summary JSON, the export folder beside the recording."""

from __future__ import annotations

import copy
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any, cast

import numpy as np

from hcviz.analysis.geojson import reasoning_to_geojson
from hcviz.analysis.viewpoints import ViewpointResult
from hcviz.app.recompute import AppAnalysis
from hcviz.app.sources import DataSource
from hcviz.app.timeline import Timeline
from hcviz.io_util import atomic_write_text, dumps_json
from hcviz.params import Params


class Exports:
    """Regions, viewpoints and the summary of the last analysis (``analysis``: the last one, or a
    recompute now when there is none yet)."""

    def __init__(
        self,
        source: DataSource,
        timeline: Timeline,
        params: Callable[[], Params],
        analysis: Callable[[], AppAnalysis],
    ) -> None:
        self.source = source
        self._timeline = timeline
        self._params = params
        self._analysis = analysis
        self._vp_lock = threading.Lock()
        self._vp_cache: tuple[Any, ViewpointResult | None] | None = None
        self._robot_xy: np.ndarray | None = None

    def export_dir(self) -> Path:
        rec = self.source.recording
        return Path("exports") if rec is None else rec.with_name(rec.stem + ".exports")

    def regions_geojson(self) -> dict[str, Any]:
        """The final regions of the last analysis as GeoJSON (a planner's input), with each
        region's viewpoints as ``hcviz process`` writes them."""
        a = self._analysis()
        vp = self.viewpoints(a)
        from hcviz.analysis.objects import objects_by_region, office_objects

        objects = objects_by_region(office_objects(a.analysis.observations), a.reasoning.regions)
        return reasoning_to_geojson(a.reasoning, None if vp is None else vp.by_region(), objects, a.occupancy)

    def viewpoints(self, a: AppAnalysis | None = None) -> ViewpointResult | None:
        """Where to watch each final region of ``a`` (default: the last analysis) from — the
        ``ViewpointResult`` of :func:`hcviz.analysis.viewpoints.viewpoints_for_reasoning`, cached
        per analysis and viewpoint parameters; None without a map or with ``viewpoints.enabled``
        off. Seconds on a month's regions: call it off the GUI callbacks."""
        a = a or self._analysis()
        if not a.params.viewpoints.enabled:
            return None
        key = (id(a.reasoning), a.params.viewpoints)
        with self._vp_lock:
            if self._vp_cache is not None and self._vp_cache[0] == key:
                return self._vp_cache[1]
            occupancy = self.source.read_map()
            result: ViewpointResult | None = None
            if occupancy is not None:
                from hcviz.analysis.viewpoints import viewpoints_for_reasoning
                from hcviz.workflows.viewpoints import waypoint_positions

                if self._robot_xy is None:
                    pos = waypoint_positions(self.source, self._timeline.index)
                    self._robot_xy = np.array(list(pos.values()), float).reshape(-1, 2)
                result = viewpoints_for_reasoning(
                    occupancy, a.reasoning, a.params.viewpoints, robot_xy=self._robot_xy
                )
            self._vp_cache = (key, result)
            return result

    def summary(self) -> dict[str, Any]:
        """The summary JSON (the DESIGN §4 evaluate keys, plus the parameters and the window)."""
        a = self._analysis()
        tl = self._timeline
        out = cast("dict[str, Any]", copy.deepcopy(a.summary))  # the analysis keys and more
        out["parameters"] = self._params().to_dict()
        out["window"] = {
            "preset": tl.preset,
            "t0": tl.window[0],
            "t1": tl.window[1],
            "sweep_ids": list(a.sweep_ids),
        }
        out["recording"] = None if self.source.recording is None else str(self.source.recording)
        floor = getattr(self.source, "floor", None)
        if floor is not None:  # a floor of a shared memory
            robot, recording = tl.sweep_filter
            out["floor"] = {"floor": floor, "robot": robot, "recording": recording}
        return out

    def export_files(self) -> dict[str, Path]:
        """Write regions.geojson and summary.json into the export folder beside the recording."""
        out = self.export_dir()
        paths = {"regions": out / "regions.geojson", "summary": out / "summary.json"}
        atomic_write_text(paths["regions"], dumps_json(self.regions_geojson(), indent=1))
        atomic_write_text(paths["summary"], dumps_json(self.summary(), indent=2, default=str))
        return paths
