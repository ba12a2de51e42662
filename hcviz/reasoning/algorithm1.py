"""The whole of Algorithm 1 from a mixed observation batch (its GeoJSON is written by
``hcviz.analysis.geojson.reasoning_to_geojson``)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from shapely.geometry import Polygon
from shapely.geometry.base import BaseGeometry

from hcviz.observations import ObservationBatch
from hcviz.params import Params, ReasoningParams
from hcviz.reasoning._geom import kind_mask, take
from hcviz.reasoning.chairs import ChairCluster, cluster_chairs, dedupe_chairs
from hcviz.reasoning.regions import Association, Region, shaped_regions
from hcviz.reasoning.tables import TrackedTable, filter_tabletops, track_tables

if TYPE_CHECKING:
    from hcviz.reasoning.incremental import RegionBuilder


@dataclass(frozen=True)
class ReasoningResult:
    """Everything Algorithm 1 produced for one time window.

    ``counts`` keys: ``chair_detections`` (after per-sweep de-duplication by tau_d, the paper's
    figure), ``chair_detections_raw``, ``chair_clusters``, ``tabletop_candidates`` (all stored
    horizontal planes in the window), ``tabletop_observations`` (those passing the table rules),
    ``tabletops`` (tracked tables), ``initial_regions`` (table + chair initial regions),
    ``expanded_regions`` (table regions that a chair region expanded), ``regions``.
    """

    tables: list[TrackedTable]
    clusters: list[ChairCluster]
    table_regions_initial: list[Polygon]
    chair_regions_initial: list[Polygon]
    regions: list[Region]
    chair_detections: int
    counts: dict[str, int]
    warnings: tuple[str, ...] = ()
    chairs: ObservationBatch = field(default_factory=ObservationBatch.empty, repr=False)
    """The de-duplicated chair detections (``ChairCluster.members`` index these rows)."""
    tabletops: ObservationBatch = field(default_factory=ObservationBatch.empty, repr=False)
    """The tabletop observations that passed the rules (``TrackedTable.members`` index these rows)."""
    unused_regions: list[Region] = field(default_factory=list)
    """Regions left out for lack of use (``unused_min_sweeps``; filled by the analysis, which has
    the coverage and the people): observed often, no person seen, no chair cluster."""
    usage: dict[int, tuple[int, int]] = field(default_factory=dict)
    """Region id → (observed sweeps, people seen) when usage evidence was weighed; else empty."""


def run_reasoning(
    obs: ObservationBatch,
    params: Params,
    *,
    t0: float | None = None,
    t1: float | None = None,
    association: Association | None = None,
) -> ReasoningResult:
    """Algorithm 1 on a mixed batch (tabletop candidates, chairs, people are ignored).

    Restricts to ``t0 <= t <= t1`` when given, filters the tabletop candidates by the table rules,
    de-duplicates chairs per sweep by ``tau_d``, clusters them (DBSCAN), tracks the tables and
    builds the regions (:func:`~hcviz.reasoning.regions.compute_regions`). An empty window, chairs
    without tables or tables without chairs give an empty or partial result, never an error.
    """
    warnings: list[str] = []
    if len(obs) and (t0 is not None or t1 is not None):
        w = np.ones(len(obs), bool)
        if t0 is not None:
            w &= obs.t >= t0
        if t1 is not None:
            w &= obs.t <= t1
        obs = take(obs, w)
    if len(obs) == 0:
        obs = ObservationBatch.empty()
    is_top = kind_mask(obs, "tabletop")
    is_chair = kind_mask(obs, "chair")
    n_candidates = int(is_top.sum())
    n_raw_chairs = int(is_chair.sum())
    # one gather per kind: rules as a mask over the whole batch
    tops = filter_tabletops(obs, params.table_rules)
    chairs = dedupe_chairs(obs, params.reasoning.tau_d)
    clusters = cluster_chairs(chairs, params.reasoning, warnings=warnings)
    tables = track_tables(tops, warnings=warnings)
    return assemble_result(
        tables,
        clusters,
        chairs,
        tops,
        params.reasoning,
        n_raw_chairs=n_raw_chairs,
        n_candidates=n_candidates,
        warnings=warnings,
        association=association,
    )


def assemble_result(
    tables: list[TrackedTable],
    clusters: list[ChairCluster],
    chairs: ObservationBatch,
    tops: ObservationBatch,
    params: ReasoningParams,
    *,
    n_raw_chairs: int,
    n_candidates: int,
    warnings: list[str],
    association: Association | None = None,
    walls: BaseGeometry | None = None,
    builder: RegionBuilder | None = None,
) -> ReasoningResult:
    """Algorithm 1 steps 3–4 on tracked tables and chair clusters, with the paper's counts.
    ``walls``: the occupancy map's walls (a shapely geometry) for ``params.clip_walls``;
    ``builder``: a :class:`~hcviz.reasoning.incremental.RegionBuilder` whose caches to use."""
    association = params.association if association is None else association
    t_init, c_init, regions = shaped_regions(tables, clusters, params, association, walls, builder)
    warnings = list(warnings)
    if not tables and clusters:
        warnings.append(f"{len(clusters)} chair cluster(s) but no table: no region")
    counts = {
        "chair_detections": len(chairs),
        "chair_detections_raw": n_raw_chairs,
        "chair_clusters": len(clusters),
        "tabletop_candidates": n_candidates,
        "tabletop_observations": len(tops),
        "tabletops": len(tables),
        "initial_regions": len(t_init) + len(c_init),
        "expanded_regions": sum(r.expanded for r in regions),
        "regions": len(regions),
    }
    return ReasoningResult(
        tables=tables,
        clusters=clusters,
        table_regions_initial=list(t_init),
        chair_regions_initial=list(c_init),
        regions=regions,
        chair_detections=len(chairs),
        counts=counts,
        warnings=tuple(warnings),
        chairs=chairs,
        tabletops=tops,
    )
