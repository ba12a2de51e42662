"""Initial regions and the chair–table association (Algorithm 1, steps 3–4)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Literal, cast

import numpy as np
import shapely
from shapely.geometry import Polygon
from shapely.geometry.base import BaseGeometry

from hcviz.params import ReasoningParams
from hcviz.reasoning._geom import as_region_polygon, scale_about_centroids
from hcviz.reasoning.chairs import ChairCluster
from hcviz.reasoning.tables import TrackedTable

if TYPE_CHECKING:
    from hcviz.reasoning.incremental import RegionBuilder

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


def initial_regions(
    footprints: np.ndarray, tau_e: float, mode: TauEMode, centroids: np.ndarray | None = None
) -> np.ndarray:
    """Vectorised :func:`initial_region` over a shapely array (``centroids``: the footprints'
    centroids, (N, 2), when the caller keeps them; used by the 'scale' reading)."""
    if tau_e < 0:
        raise ValueError(f"tau_e must be >= 0, got {tau_e}")
    footprints = np.asarray(footprints, dtype=object)
    if len(footprints) == 0:
        return footprints
    if mode == "scale":
        return scale_about_centroids(footprints, 1.0 + tau_e, centroids)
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
    typed: Polygon = initial_regions(np.array([fp], dtype=object), tau_e, mode)[0]
    return typed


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


def _largest_piece(geom: Any, table: Polygon) -> Polygon:
    """The polygon piece of ``geom`` that overlaps ``table`` most (the largest when none does),
    its holes filled; an empty Polygon when ``geom`` has no area."""
    parts = [g for g in getattr(geom, "geoms", [geom]) if isinstance(g, Polygon) and g.area > 0]
    if not parts:
        return Polygon()
    best = max(parts, key=lambda g: (g.intersection(table).area, g.area))
    return Polygon(best.exterior)


def _keep_table(cut: Any, whole: Polygon, table: Polygon) -> Polygon:
    """The piece of ``cut`` on the table's side with the table's own footprint (within ``whole``)
    put back; ``whole`` when nothing is left."""
    piece = _largest_piece(cut, table)
    piece = _largest_piece(piece.union(table.intersection(whole)), table)
    return whole if piece.is_empty else piece


def tight_regions(
    tables: list[TrackedTable],
    clusters: list[ChairCluster],
    near: np.ndarray,
    params: ReasoningParams,
    walls: BaseGeometry | None = None,
    base: np.ndarray | None = None,
) -> list[Polygon]:
    """Region polygons beyond the paper's hull (``params.shape``, ``clip_walls``, ``clip_overlaps``).

    ``near``: the (tables × chairs) association. With shape ``reach`` a region is the convex hull
    of the table's footprint and its associated clusters (``params.chair_size`` squares about their
    centroids, or their footprints) buffered by ``params.reach``;
    with ``hull`` it is ``base[i]`` (the paper's polygon). ``walls`` (a shapely geometry in map
    coordinates, e.g. the occupancy map's walls) is cut out when ``clip_walls``, keeping the piece
    on the table's side. With ``clip_overlaps`` the overlap of two regions goes to the region whose
    table centroid is nearer (the bisector of the two centroids). Each region keeps at least its
    table's footprint.
    """
    polys: list[Polygon] = []
    for i, table in enumerate(tables):
        if params.shape == "reach":
            half = params.chair_size / 2
            parts = [table.polygon] + [
                shapely.box(cx - half, cy - half, cx + half, cy + half) if half > 0 else c.footprint
                for c in (clusters[j] for j in np.flatnonzero(near[i]))
                for cx, cy in [c.centroid]
            ]
            hull = shapely.convex_hull(shapely.union_all(parts))
            poly = cast(Polygon, hull.buffer(params.reach, join_style="mitre") if params.reach > 0 else hull)
        else:
            assert base is not None, "shape 'hull' needs the paper's polygons"
            poly = cast(Polygon, base[i])
        polys.append(as_region_polygon(poly))
    if params.clip_walls and walls is not None and not walls.is_empty:
        polys = [
            _keep_table(p.difference(shapely.clip_by_rect(walls, *p.bounds)), p, t.polygon)
            for p, t in zip(polys, tables)
        ]
    if params.clip_overlaps and len(polys) > 1:
        arr = np.array(polys, dtype=object)
        tree = shapely.STRtree(arr)
        a, b = tree.query(arr, predicate="intersects")
        cents = [np.asarray(t.polygon.centroid.coords[0]) for t in tables]
        clipped = list(polys)
        for i in range(len(polys)):
            others = b[(a == i) & (b != i)]
            cut = polys[i]
            for j in others.tolist():
                ci, cj = cents[i], cents[j]
                d = cj - ci
                if not np.any(d):
                    continue
                # the half-plane nearer j than i, as a large box beyond the bisector
                mid, u = (ci + cj) / 2, d / np.linalg.norm(d)
                v = np.array([-u[1], u[0]])
                big = 1e3
                halfplane = Polygon(
                    [mid + v * big, mid + v * big + u * big, mid - v * big + u * big, mid - v * big]
                )
                cut = cut.difference(polys[j].intersection(halfplane))
            clipped[i] = _keep_table(cut, polys[i], tables[i].polygon)
        polys = clipped
    return polys


def shaped_regions(
    tables: list[TrackedTable],
    clusters: list[ChairCluster],
    params: ReasoningParams,
    association: Association,
    walls: BaseGeometry | None = None,
    builder: RegionBuilder | None = None,
) -> tuple[np.ndarray, np.ndarray, list[Region]]:
    """:func:`regions_and_initial` (or ``builder.regions``, its cached equal:
    :class:`~hcviz.reasoning.incremental.RegionBuilder`), then (when ``params`` asks for more than the paper:
    shape 'reach', ``clip_walls``, ``clip_overlaps``) each region's polygon from
    :func:`tight_regions`. With the paper's values it is :func:`regions_and_initial` itself."""
    make = regions_and_initial if builder is None else builder.regions
    t_init, c_init, regions = make(tables, clusters, params, association)
    if params.shape == "hull" and not params.clip_walls and not params.clip_overlaps:
        return t_init, c_init, regions
    near = associate(t_init, c_init, params.tau_p, association)
    base = np.array([r.polygon for r in regions], dtype=object)
    polys = tight_regions(tables, clusters, near, params, walls=walls, base=base)
    regions = [dataclasses.replace(r, polygon=p, area=float(p.area)) for r, p in zip(regions, polys)]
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
