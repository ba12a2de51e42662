"""What an export draws: the run's regions, tables, chair clusters and density, once as the run's
result and once per day as they formed (cumulative). No viser, no exporter library here."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from hcviz.memory.store import Store

MAX_STEPS = 62
"""At most this many steps over time (a longer recording groups its days)."""
DEFAULT_HEIGHT = 0.75
"""Extrusion height (m) of a region whose source table has no height."""


@dataclass(frozen=True)
class Snapshot:
    """The state of the reasoning at one time: what the sweeps up to ``t_ns`` gave."""

    t_ns: int
    """Log time from which this state holds (ns since the epoch, the recording's clock)."""
    label: str
    analysis: Any
    """:class:`hcviz.analysis.analyser.Analysis` of the sweeps up to ``t_ns``."""

    @property
    def reasoning(self) -> Any:
        return self.analysis.reasoning

    @property
    def density(self) -> Any:
        return self.analysis.density


@dataclass(frozen=True)
class Scene:
    """Everything an exporter writes."""

    recording: str
    start_ns: int
    """The recording's first log time: the run's result is stamped here, so that it shows over
    the whole recording."""
    final: Snapshot
    steps: tuple[Snapshot, ...]
    """Cumulative states over time, one per day (or group of days), in time order."""
    density_max: float
    """The largest density of the final map (every step's OccupancyGrid is scaled by it)."""
    occupancy: Any = None
    """The recording's :class:`~hcviz.recording.types.OccupancyMap`, if it has one (PNG background)."""
    viewpoints: Any = None
    """Region id → its best viewpoints ``[[x, y, yaw, visible_fraction], …]`` for the GeoJSON, as
    ``hcviz process`` writes them (``ViewpointResult.by_region``); None: no ``viewpoints`` property."""
    objects: Any = None
    """Region id → its office objects (:func:`hcviz.analysis.objects.objects_by_region`) for the
    GeoJSON, as ``hcviz process`` writes them."""
    region_use: Any = None
    """Region id → its use over time (:func:`hcviz.analysis.occupancy.occupancy_evidence` of the
    final regions' profiles) for the labels, as ``hcviz process`` weighs them."""


def region_height(reasoning: Any, region: Any) -> float:
    """The extrusion height of a region: its source table's mean height (m)."""
    heights = {t.id: t.height for t in reasoning.tables}
    h = float(heights.get(region.source_table, float("nan")))
    return h if np.isfinite(h) and h > 0 else DEFAULT_HEIGHT


def recording_start_ns(recording: Path, index: Sequence[Any]) -> int:
    """The recording's first log time: the earlier of the MCAP summary's first message (when it has
    statistics) and the first sweep's start."""
    times = [int(s.start_ns) for s in index]
    path = Path(recording)
    if path.is_file():
        try:
            from mcap.reader import make_reader

            with path.open("rb") as f:
                summary = make_reader(f).get_summary()
            stats = summary.statistics if summary is not None else None
            if stats is not None and stats.message_count:
                times.append(int(stats.message_start_time))
        except Exception:  # noqa: BLE001 - not an MCAP, or no summary: the sweep index decides
            pass
    return min(times, default=0)


def ring(polygon: Any) -> np.ndarray:
    """(N, 2) exterior vertices of a polygon, counter-clockwise, without the closing repeat."""
    from shapely.geometry.polygon import orient

    xy = np.asarray(orient(polygon, 1.0).exterior.coords, dtype=np.float64)[:, :2]
    return xy[:-1] if len(xy) > 1 and np.allclose(xy[0], xy[-1]) else xy


def prism(polygon: Any, z0: float, z1: float) -> tuple[np.ndarray, np.ndarray]:
    """A polygon extruded from ``z0`` to ``z1``: (V, 3) vertices and (T, 3) triangle indices
    (bottom and top caps from a constrained Delaunay triangulation, and the side walls)."""
    import shapely

    xy = ring(polygon)
    n = len(xy)
    key = {(round(x, 9), round(y, 9)): i for i, (x, y) in enumerate(xy)}
    caps = []
    for tri in shapely.get_parts(shapely.constrained_delaunay_triangles(polygon)):
        c = np.asarray(tri.exterior.coords)[:3, :2]
        idx = [key.get((round(x, 9), round(y, 9))) for x, y in c]
        if None not in idx:
            caps.append(idx)
    cap = np.asarray(caps, dtype=np.int64).reshape(-1, 3)
    verts = np.vstack([np.column_stack([xy, np.full(n, z0)]), np.column_stack([xy, np.full(n, z1)])])
    i = np.arange(n)
    j = (i + 1) % n
    sides = np.vstack([np.column_stack([i, j, j + n]), np.column_stack([i, j + n, i + n])])
    tris = np.vstack([cap[:, ::-1], cap + n, sides])
    return verts, tris


def day_groups(
    index: Sequence[Any], sweep_ids: Sequence[int], max_steps: int = MAX_STEPS
) -> list[tuple[str, int, list[int]]]:
    """(label, t_ns, cumulative sweep ids) per UTC day of the selected sweeps, ``t_ns`` the end of
    the day's last selected sweep; more than ``max_steps`` days are grouped evenly."""
    chosen = set(int(s) for s in sweep_ids)
    sweeps = sorted((s for s in index if int(s.sweep_id) in chosen), key=lambda s: (s.start_ns, s.sweep_id))
    days: dict[str, list[Any]] = {}
    for s in sweeps:
        day = datetime.fromtimestamp(s.start_ns * 1e-9, UTC).strftime("%Y-%m-%d")
        days.setdefault(day, []).append(s)
    keys = list(days)
    if len(keys) > max_steps:
        edges = np.linspace(0, len(keys), max_steps + 1).round().astype(int)
        groups = [keys[a:b] for a, b in zip(edges[:-1], edges[1:], strict=True) if b > a]
    else:
        groups = [[k] for k in keys]
    out: list[tuple[str, int, list[int]]] = []
    done: list[int] = []
    for g in groups:
        members = [s for k in g for s in days[k]]
        done.extend(int(s.sweep_id) for s in members)
        label = g[0] if len(g) == 1 else f"{g[0]}…{g[-1]}"
        out.append((label, max(int(s.end_ns) for s in members), sorted(done)))
    return out


def build_scene(
    recording: Path,
    store: Store,
    params: Any,
    sweep_ids: Sequence[int],
    index: Sequence[Any],
    *,
    final: Any = None,
    over_time: bool = True,
    occupancy: Any = None,
    max_steps: int = MAX_STEPS,
) -> Scene:
    """The scene of a run: ``final`` (the :class:`~hcviz.analysis.analyser.Analysis` that ``process``
    computes; computed here when None) and, with ``over_time``, the same analysis of the sweeps up
    to each day's end. The store holds the perception of ``sweep_ids`` already."""
    from hcviz.analysis.analyser import Analyser
    from hcviz.analysis.objects import objects_by_region, office_objects
    from hcviz.analysis.occupancy import occupancy_evidence
    from hcviz.analysis.profiles import region_profiles

    ids = [int(s) for s in sweep_ids]
    analyser = Analyser(store)
    if final is None:
        final = analyser.analyse(params, ids)
    start = recording_start_ns(recording, index)
    steps: list[Snapshot] = []
    if over_time:
        for label, t_ns, upto in day_groups(index, ids, max_steps):
            a = final if len(upto) == len(ids) else analyser.analyse(params, upto)
            steps.append(Snapshot(t_ns, label, a))
    return Scene(
        recording=str(recording),
        start_ns=start,
        final=Snapshot(start, "result", final),
        steps=tuple(steps),
        density_max=max(float(final.density.max), 0.0),
        occupancy=occupancy,
        objects=objects_by_region(office_objects(final.observations), final.reasoning.regions),
        region_use=occupancy_evidence(region_profiles(store, final, params.profiles)),
    )


def density_occupancy(density: Any, vmax: float) -> np.ndarray:
    """A density map as OccupancyGrid cells: 0–100 (of ``vmax``), −1 where unobserved."""
    vals = np.asarray(density.values, dtype=np.float64)
    obs = np.asarray(density.observed, dtype=bool) & np.isfinite(vals)
    scaled = np.zeros(vals.shape, np.int8)
    if vmax > 0:
        scaled = np.clip(np.rint(np.where(obs, vals, 0.0) / vmax * 100.0), 0, 100).astype(np.int8)
    return np.where(obs, scaled, np.int8(-1)).astype(np.int8)
