"""Where to watch each region from: the robot's waypoints and the viewpoints reachable from them
(what ``hcviz process`` writes into the regions' ``viewpoints`` property)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from hcviz.analysis.analyser import Analysis
from hcviz.errors import HcvizError
from hcviz.params import Params
from hcviz.workflows.sweeps import camera_xy

__all__ = ["run_viewpoints", "waypoint_positions"]


def waypoint_positions(
    reader: Any, index: Sequence[Any], known: dict[int, tuple[float, float]] | None = None
) -> dict[str, tuple[float, float]]:
    """Where the robot stood at each waypoint (map xy): the mean camera position of the first
    readable sweep of each waypoint in ``index``. One sweep is read per waypoint, unless its
    position is in ``known`` (sweep id → :func:`~hcviz.workflows.sweeps.camera_xy`, e.g.
    :attr:`hcviz.workflows.process.ProcessReport.camera_xy`)."""
    out: dict[str, tuple[float, float]] = {}
    known = known or {}
    for info in index:
        wp = str(info.waypoint)
        if wp in out:
            continue
        xy = known.get(int(info.sweep_id))
        if xy is None:
            try:
                xy = camera_xy(reader.read_sweep(int(info.sweep_id)))
            except (HcvizError, ValueError, OSError):
                continue  # unreadable: the waypoint's next sweep is tried
        if xy is not None:
            out[wp] = xy
    return out


def run_viewpoints(
    reader: Any,
    index: Sequence[Any],
    occupancy: Any,
    analysis: Analysis,
    params: Params,
    known: dict[int, tuple[float, float]] | None = None,
) -> Any:
    """Where to watch each final region of ``analysis`` from
    (:func:`hcviz.analysis.viewpoints.viewpoints_for_reasoning`) on ``occupancy``, reachable from
    the recording's waypoints; None without a map or with ``viewpoints.enabled`` off.
    ``known``: camera positions of sweeps already decoded (:func:`waypoint_positions`)."""
    if occupancy is None or not params.viewpoints.enabled:
        return None
    from hcviz.analysis.viewpoints import viewpoints_for_reasoning

    robot = np.array(list(waypoint_positions(reader, index, known).values()), float).reshape(-1, 2)
    return viewpoints_for_reasoning(occupancy, analysis.reasoning, params.viewpoints, robot_xy=robot)
