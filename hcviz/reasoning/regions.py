"""Initial regions and the chair–table association (Algorithm 1, steps 3–4)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, cast

import numpy as np
import shapely
from shapely.geometry import Polygon

from hcviz.params import ReasoningParams
from hcviz.reasoning._geom import as_region_polygon, scale_about_centroids
from hcviz.reasoning.chairs import ChairCluster
from hcviz.reasoning.tables import TrackedTable

TauEMode = Literal["scale", "buffer"]
Association = Literal["all", "nearest"]


@dataclass(frozen=True)
class Region:
    """A human-centric region: a table region, expanded by the chair regions near it."""

    id: int
    polygon: Polygon
    source_table: int
    """Id of the tracked table the region grew from."""
    chair_clusters: tuple[int, ...]
    """Ids of the chair clusters associated with it."""
    expanded: bool
    area: float


def initial_regions(footprints: np.ndarray, tau_e: float, mode: TauEMode) -> np.ndarray:
    """Vectorised :func:`initial_region` over a shapely array."""
    if tau_e < 0:
        raise ValueError(f"tau_e must be >= 0, got {tau_e}")
    footprints = np.asarray(footprints, dtype=object)
    if len(footprints) == 0:
        return footprints
    if mode == "scale":
        return scale_about_centroids(footprints, 1.0 + tau_e)
    if mode == "buffer":
        return shapely.convex_hull(shapely.buffer(footprints, tau_e)) if tau_e > 0 else footprints.copy()
    raise ValueError(f"unknown tau_e mode {mode!r} (use 'scale' or 'buffer')")


def initial_region(footprint: Polygon, tau_e: float, mode: TauEMode = "scale") -> Polygon:
    """A footprint expanded by ``tau_e`` into an initial (convex) region.

    ``scale`` (the default reading of the paper): scaled by ``1 + tau_e`` about its centroid, so the
    area grows by ``(1 + tau_e)**2``. ``buffer``: buffered by ``tau_e`` metres, then its convex hull.
    A degenerate footprint (point, line, zero area) is first buffered by a few centimetres.
    """
    fp = as_region_polygon(footprint)
    return initial_regions(np.array([fp], dtype=object), tau_e, mode)[0]


def associate(
    table_regions: np.ndarray, chair_regions: np.ndarray, tau_p: float, association: Association = "all"
) -> np.ndarray:
    """Boolean (tables × chairs) matrix: chair region j expands table region i.

    ``all`` (the paper's wording, the default): a chair region expands every table region whose
    shapely distance to it is at most ``tau_p``. ``nearest``: only the nearest such table region.
    """
    nt, nc = len(table_regions), len(chair_regions)
    if nt == 0 or nc == 0:
        return np.zeros((nt, nc), bool)
    tree = shapely.STRtree(np.asarray(chair_regions, object))
    ti, cj = tree.query(np.asarray(table_regions, object), predicate="dwithin", distance=tau_p)
    d = shapely.distance(np.asarray(table_regions, object)[ti], np.asarray(chair_regions, object)[cj])
    ok = d <= tau_p
    ti, cj, d = ti[ok], cj[ok], d[ok]
    if association == "nearest" and len(ti):
        o = np.lexsort((ti, d, cj))  # per chair region: the nearest table region first
        first = np.ones(len(o), bool)
        first[1:] = cj[o][1:] != cj[o][:-1]
        ti, cj = ti[o][first], cj[o][first]
    elif association not in ("all", "nearest"):
        raise ValueError(f"unknown association {association!r} (use 'all' or 'nearest')")
    near = np.zeros((nt, nc), bool)
    near[ti, cj] = True
    return near


def regions_and_initial(
    tables: list[TrackedTable],
    clusters: list[ChairCluster],
    params: ReasoningParams,
    association: Association,
) -> tuple[np.ndarray, np.ndarray, list[Region]]:
    """The initial regions of the tables and of the chair clusters (shapely arrays) and the
    regions (:func:`compute_regions`, which returns only the last)."""
    t_fp = np.array([t.polygon for t in tables], dtype=object)
    c_fp = np.array([c.footprint for c in clusters], dtype=object)
    t_init = initial_regions(t_fp, params.tau_e, params.tau_e_mode)
    c_init = initial_regions(c_fp, params.tau_e, params.tau_e_mode)
    near = associate(t_init, c_init, params.tau_p, association)
    regions: list[Region] = []
    for i, table in enumerate(tables):
        js = np.flatnonzero(near[i])
        if len(js):
            coords = np.concatenate([shapely.get_coordinates(t_init[i]), shapely.get_coordinates(c_init[js])])
            poly = cast(Polygon, shapely.convex_hull(shapely.multipoints(coords)))  # hull of two regions
        else:
            poly = cast(Polygon, t_init[i])
        regions.append(
            Region(
                id=i,
                polygon=poly,
                source_table=table.id,
                chair_clusters=tuple(clusters[j].id for j in js),
                expanded=bool(len(js)),
                area=float(poly.area),
            )
        )
    return t_init, c_init, regions


def compute_regions(
    tables: list[TrackedTable],
    clusters: list[ChairCluster],
    params: ReasoningParams,
    *,
    association: Association = "all",
) -> list[Region]:
    """Algorithm 1, steps 3–4: initial regions, then chair regions expand the table regions.

    Every table and every chair cluster gets an initial region (:func:`initial_region`, ``tau_e``,
    ``tau_e_mode``). A chair region within ``tau_p`` (shapely distance between the two *initial*
    regions, ``<=``) of a table region expands that table region to the convex hull of both; with
    ``association="all"`` (default) a chair region expands every table region within reach, with
    ``"nearest"`` only the nearest. The final regions are the (expanded) table regions, one per
    table, ids in table order; chair regions near no table make no region.
    """
    return regions_and_initial(tables, clusters, params, association)[2]
