"""The memory store's codec: observations packed into ``rec`` / ``poly`` blobs and back, the
R*Tree index groups, and coverage bitmaps (the SQL layout is :mod:`hcviz.memory.schema`).

* ``rec``: the record (id, kind, sweep, waypoint, t, x, y, z, score, area, angle, inliers, number
  of polygon points) as 13 little-endian float64 (:data:`REC_FIELDS`); ``poly``: the polygon as
  float64 (N, 2). A query returns all matching ``rec`` and ``poly`` concatenated by SQLite
  (:data:`COLUMNS`, ``group_concat``), which :class:`Columns` splits with ``frombuffer`` — no
  Python work per row.
* Index groups (:func:`prepare_rows`): a sweep's rows sorted by (kind, tile, t); a group is a run of
  up to :data:`GROUP_MAX` rows of one kind and one tile, one R*Tree entry (time in hours since
  ``meta.t_ref`` × :data:`T_SCALE`, the kind as ``kind_id`` × :data:`K_SCALE`).
* Coverage: a sweep's floor cells as a bitmap over their bbox (:func:`encode_cells`,
  :func:`union_cells`).
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from operator import attrgetter
from pathlib import Path

import numpy as np
import shapely
from shapely.geometry.base import BaseGeometry

from hcviz.errors import StoreError
from hcviz.memory.store import PolygonLike, SpatialMode, SweepRecord
from hcviz.observations import Observation, ObservationBatch

GROUP_MAX = 64
T_SCALE = 1.0 / 3600.0
"""R*Tree time unit: hours since meta.t_ref (keeps float32 precision and balances space and time)."""
K_SCALE = 1000.0
"""R*Tree kind coordinate: kind_id * this, so that the tree separates kinds first."""

REC_FIELDS = (
    "id",
    "kind_id",
    "sweep_id",
    "waypoint_id",
    "t",
    "x",
    "y",
    "z",
    "score",
    "area",
    "angle_deg",
    "n_points",
    "npts",
)
"""The float64 fields of ``observations.rec`` (ints are exact in float64)."""
REC_WIDTH = len(REC_FIELDS)
# One aggregate row per query: every record and polygon concatenated in C (group_concat keeps a
# blob's bytes; both aggregates see the rows in the same order), split with numpy.
COLUMNS = (
    "count(*), sum(length(o.poly)), CAST(group_concat(o.rec, '') AS BLOB), "
    "CAST(group_concat(o.poly, '') AS BLOB)"
)
COLUMNS_ROWS = "o.rec, o.poly"


def json_default(value: object) -> object:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f"not JSON-serialisable: {type(value).__name__}")


# ---------------------------------------------------------------------- coverage blobs
# A sweep's cells as a bitmap over their bounding box: int32 header (ix0, iy0, w, h), then
# np.packbits of the (w, h) boolean array (ix major). ~50x smaller than the cell list.

MAX_BITMAP = 1 << 28


def encode_cells(path: str | os.PathLike[str], sweep_id: int, cells: np.ndarray) -> tuple[int, bytes]:
    cells = np.asarray(cells).reshape(-1, 2)
    if len(cells) == 0:
        return 0, np.zeros(4, "<i4").tobytes()
    cx, cy = cells[:, 0].astype(np.int64), cells[:, 1].astype(np.int64)
    x0, y0 = int(cx.min()), int(cy.min())
    w, h = int(cx.max()) - x0 + 1, int(cy.max()) - y0 + 1
    if w * h > MAX_BITMAP or max(abs(x0), abs(y0), abs(x0 + w), abs(y0 + h)) >= 2**31:
        raise ValueError(
            f"{path}: coverage cells of sweep {sweep_id} span {w} x {h} cells; not a floor patch"
        )
    bm = np.zeros(w * h, bool)
    bm[(cx - x0) * h + (cy - y0)] = True
    head = np.array([x0, y0, w, h], "<i4").tobytes()
    return int(np.count_nonzero(bm)), head + np.packbits(bm).tobytes()


def coverage_blob(
    path: str | os.PathLike[str], sweep_id: int, coverage_cells: np.ndarray | None
) -> tuple[int, bytes] | None:
    """A sweep's coverage cells validated ((K, 2) integers) and encoded: (count, bitmap), or None."""
    if coverage_cells is None:
        return None
    cells = np.asarray(coverage_cells)
    if cells.size and (cells.ndim != 2 or cells.shape[1] != 2 or not np.issubdtype(cells.dtype, np.integer)):
        raise ValueError(
            f"{path}: coverage cells of sweep {sweep_id} must be (K, 2) integers, got {cells.dtype} {cells.shape}"
        )
    return encode_cells(path, sweep_id, cells)


def union_cells(blobs: list[bytes]) -> np.ndarray:
    """Unique cells (K, 2) int32, sorted by (ix, iy), of the union of encoded bitmaps."""
    heads = np.array([np.frombuffer(b, "<i4", 4) for b in blobs], np.int64).reshape(-1, 4)
    heads = heads[(heads[:, 2] > 0) & (heads[:, 3] > 0)] if len(heads) else heads
    if len(heads) == 0:
        return np.zeros((0, 2), np.int32)
    lo = heads[:, :2].min(axis=0)
    hi = (heads[:, :2] + heads[:, 2:]).max(axis=0)
    out = np.zeros((hi - lo).tolist(), bool)
    for b in blobs:  # one loop per sweep, not per cell
        ix0, iy0, w, h = np.frombuffer(b, "<i4", 4).tolist()
        if w and h:
            bm = np.unpackbits(np.frombuffer(b, np.uint8, offset=16), count=w * h).reshape(w, h).astype(bool)
            out[ix0 - lo[0] : ix0 - lo[0] + w, iy0 - lo[1] : iy0 - lo[1] + h] |= bm
    ix, iy = np.nonzero(out)
    return np.stack([ix + lo[0], iy + lo[1]], axis=1).astype(np.int32)


# ---------------------------------------------------------------------- row preparation


def name_lookup(pairs: list[tuple[int, str]]) -> np.ndarray:
    out = np.full(max((i for i, _ in pairs), default=0) + 1, None, dtype=object)
    for i, name in pairs:
        out[i] = name
    return out


class IndexGroups:
    """Index groups of a sweep: rows start[i]..end[i]-1 (in write order) and their bounds."""

    def __init__(self, start: np.ndarray, n: int, lo: np.ndarray, hi: np.ndarray, t: np.ndarray) -> None:
        self.start = start
        self.end = np.append(start[1:], n)
        mins = np.minimum.reduceat(np.column_stack([lo, t]), start, axis=0)
        maxs = np.maximum.reduceat(np.column_stack([hi, t]), start, axis=0)
        self.minx, self.miny, self.mint = mins.T
        self.maxx, self.maxy, self.maxt = maxs.T


class SweepRows:
    """One sweep's observations as the columns written (validated, in write order)."""

    def __init__(self, n: int) -> None:
        self.n = n
        self.kinds: list[str] = []
        self.kind_idx = np.zeros(0, np.int64)
        self.rec = np.zeros((0, REC_WIDTH))
        self.t = np.zeros(0)
        self.blobs: list[bytes] = []
        self.poly = b""
        """Every row's polygon bytes concatenated (``blobs`` joined); row i is
        ``poly[poly_offsets[i]:poly_offsets[i + 1]]``."""
        self.poly_offsets = np.zeros(1, np.int64)
        self.meta_json: str | None = None
        self.bbox: tuple[np.ndarray, ...] = ()
        self.groups: IndexGroups


_FIELDS = attrgetter("t", "x", "y", "z", "score", "area", "angle_deg", "n_points", "sweep_id")


def polygons_of(obs: list[Observation]) -> tuple[np.ndarray, np.ndarray]:
    """All polygons concatenated (M, 2) float64 and their lengths — one numpy call when they
    are already (N, 2) float arrays (perception's output), else one conversion per polygon."""
    raw = [o.polygon for o in obs]
    try:
        lengths = np.fromiter(map(len, raw), np.int64, len(raw))
        coords = np.concatenate(raw, axis=0, dtype=np.float64) if lengths.sum() else np.zeros((0, 2))
        if coords.ndim == 2 and coords.shape == (int(lengths.sum()), 2):
            return coords, lengths
    except (TypeError, ValueError):
        pass
    polys = [np.asarray(p, dtype=np.float64).reshape(-1, 2) for p in raw]
    lengths = np.fromiter(map(len, polys), np.int64, len(polys))
    return (np.concatenate(polys) if lengths.sum() else np.zeros((0, 2))), lengths


def prepare_rows(
    path: Path, sweep: SweepRecord, observations: Sequence[Observation], tile: float
) -> SweepRows:
    """Validate a sweep's observations and lay them out: sorted by (kind, tile, t), grouped."""
    obs = observations if isinstance(observations, list) else list(observations)
    n = len(obs)
    rows = SweepRows(n)
    if not n:
        return rows
    sid = int(sweep.sweep_id)
    allnum = np.array(list(map(_FIELDS, obs)), dtype=np.float64)
    wps = {o.waypoint for o in obs} - {"", sweep.waypoint}
    if wps or (allnum[:, 8] != sid).any():
        i = int(np.flatnonzero((allnum[:, 8] != sid) | np.array([o.waypoint in wps for o in obs]))[0])
        raise ValueError(
            f"{path}: observation {i} of sweep {sid} says sweep {obs[i].sweep_id} at "
            f"waypoint {obs[i].waypoint!r} (sweep is at {sweep.waypoint!r})"
        )
    coords0, npts0 = polygons_of(obs)
    num = allnum[:, :7]
    if not np.isfinite(num).all() or not np.isfinite(coords0).all():
        ok = np.isfinite(num).all(axis=1)
        if len(coords0):
            bad_pt = ~np.isfinite(coords0).all(axis=1)
            ok &= np.add.reduceat(np.append(bad_pt, False), np.cumsum(npts0) - npts0)[:n] * (npts0 > 0) == 0
        raise ValueError(
            f"{path}: observation {int(np.flatnonzero(~ok)[0])} of sweep {sid} has a "
            "non-finite value (NaN or inf)"
        )
    kind_list = [o.kind for o in obs]
    rows.kinds = sorted(set(kind_list))
    kmap = {k: i for i, k in enumerate(rows.kinds)}
    kind_idx = np.array([kmap[k] for k in kind_list], np.int64)
    tx, ty = np.floor(num[:, 1] / tile), np.floor(num[:, 2] / tile)
    order = np.lexsort((num[:, 0], ty, tx, kind_idx))
    num, tx, ty = num[order], tx[order], ty[order]
    rows.t, rows.kind_idx = num[:, 0], kind_idx[order]
    rows.rec = np.empty((n, REC_WIDTH), np.float64)
    rows.rec[:, 4:11] = num
    rows.rec[:, 11] = allnum[order, 7]
    off0 = np.zeros(n + 1, np.int64)
    np.cumsum(npts0, out=off0[1:])
    gather, off = ragged_take(off0, order)
    coords = coords0[gather]
    npts = npts0[order]
    rows.rec[:, 12] = npts
    buf = coords.astype("<f8", copy=False).tobytes()
    b16 = (off * 16).tolist()
    rows.blobs = [buf[a:b] for a, b in zip(b16[:-1], b16[1:])]
    rows.poly, rows.poly_offsets = buf, off * 16
    if any(o.meta for o in obs):
        ol = order.tolist()
        rows.meta_json = json.dumps([obs[i].meta or None for i in ol], default=json_default)
    xy = num[:, 1:3]
    lo, hi = xy.copy(), xy.copy()
    has = npts > 0
    if has.all():
        np.minimum(lo, np.minimum.reduceat(coords, off[:-1], axis=0), out=lo)
        np.maximum(hi, np.maximum.reduceat(coords, off[:-1], axis=0), out=hi)
    elif has.any():
        starts = off[:-1][has]
        lo[has] = np.minimum(lo[has], np.minimum.reduceat(coords, starts, axis=0))
        hi[has] = np.maximum(hi[has], np.maximum.reduceat(coords, starts, axis=0))
    rows.bbox = (lo[:, 0], lo[:, 1], hi[:, 0], hi[:, 1])
    # groups: a new one where kind or tile changes, and at most GROUP_MAX rows each
    new = np.empty(n, bool)
    new[0] = True
    new[1:] = (rows.kind_idx[1:] != rows.kind_idx[:-1]) | (tx[1:] != tx[:-1]) | (ty[1:] != ty[:-1])
    if n > GROUP_MAX:
        heads = np.flatnonzero(new)
        pos = np.arange(n) - heads[np.cumsum(new) - 1]
        new |= pos % GROUP_MAX == 0
    start = np.flatnonzero(new)
    rows.groups = IndexGroups(start, n, lo, hi, rows.t)
    return rows


# ---------------------------------------------------------------------- query results


def as_geometry(polygon: PolygonLike) -> BaseGeometry:
    if isinstance(polygon, shapely.Geometry):
        geom = polygon
    else:
        arr = np.asarray(polygon, dtype=np.float64)
        if arr.ndim != 2 or arr.shape[1] != 2 or len(arr) < 3:
            raise ValueError(
                f"polygon must be a shapely geometry or an (N >= 3, 2) ring, got shape {arr.shape}"
            )
        geom = shapely.Polygon(arr)
    shapely.prepare(geom)
    return geom


class SpatialFilter:
    """A query's bbox / polygon arguments checked: ``region`` pre-selects (the overlap of both boxes
    when both are given and meet, by Helly a footprint box meeting both meets it; else the bbox),
    ``box`` and ``geom`` are the exact tests; ``empty``: an empty polygon, nothing matches."""

    def __init__(
        self, bbox: tuple[float, float, float, float] | None, polygon: PolygonLike | None, where: str
    ) -> None:
        if where not in ("intersects", "centroid"):
            raise ValueError(f"where must be 'intersects' or 'centroid', got {where!r}")
        self.box: tuple[float, float, float, float] | None = None
        self.geom: BaseGeometry | None = None
        self.empty = False
        if bbox is not None:
            xmin, ymin, xmax, ymax = (float(v) for v in bbox)
            if not (xmin <= xmax and ymin <= ymax):
                raise ValueError(f"bbox must be (xmin, ymin, xmax, ymax), got {tuple(bbox)}")
            self.box = (xmin, ymin, xmax, ymax)
        region = self.box
        if polygon is not None:
            self.geom = as_geometry(polygon)
            self.empty = bool(self.geom.is_empty)
            if not self.empty:
                b = self.geom.bounds
                if region is None:
                    region = b
                else:
                    both = (
                        max(region[0], b[0]),
                        max(region[1], b[1]),
                        min(region[2], b[2]),
                        min(region[3], b[3]),
                    )
                    if both[0] <= both[2] and both[1] <= both[3]:
                        region = both
        self.region: tuple[float, float, float, float] | None = region


def ragged_take(offsets: np.ndarray, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Gather index into the flat coords and the new offsets for rows ``idx`` (vectorised)."""
    starts = offsets[idx]
    lengths = offsets[idx + 1] - starts
    new_off = np.zeros(len(idx) + 1, np.int64)
    np.cumsum(lengths, out=new_off[1:])
    gather = np.repeat(starts - new_off[:-1], lengths) + np.arange(new_off[-1], dtype=np.int64)
    return gather, new_off


class Columns:
    """Fetched records as numpy columns, split from the concatenated blobs (no loop over rows)."""

    def __init__(self, rec: bytes, poly: bytes) -> None:
        r = np.frombuffer(rec, dtype="<f8").reshape(-1, REC_WIDTH)
        n = len(r)
        self.id = r[:, 0].astype(np.int64)
        self.kind_id = r[:, 1].astype(np.int64)
        self.sweep_id = r[:, 2].astype(np.int64)
        self.wp_id = r[:, 3].astype(np.int64)
        self.t = r[:, 4].copy()
        self.xyz = r[:, 5:8].copy()
        self.score = r[:, 8].copy()
        self.area = r[:, 9].copy()
        self.angle = r[:, 10].copy()
        self.n_points = r[:, 11].astype(np.int64)
        self.offsets = np.zeros(n + 1, np.int64)
        np.cumsum(r[:, 12].astype(np.int64), out=self.offsets[1:])
        self.coords = np.frombuffer(poly, dtype="<f8").reshape(-1, 2)
        if len(self.coords) != self.offsets[-1]:
            raise StoreError(f"memory store: polygon data of {n} rows is inconsistent")

    def geometries(self, idx: np.ndarray) -> np.ndarray:
        """Shapely geometries of rows ``idx``: the polygon (>= 3 points), else the point (x, y)."""
        out = np.empty(len(idx), dtype=object)
        npts = self.offsets[idx + 1] - self.offsets[idx]
        poly = npts >= 3
        if poly.any():
            pidx = idx[poly]
            gather, off = ragged_take(self.offsets, pidx)
            ring_of = np.repeat(np.arange(len(pidx)), np.diff(off))
            out[poly] = shapely.polygons(shapely.linearrings(self.coords[gather], indices=ring_of))
        if (~poly).any():
            out[~poly] = shapely.points(self.xyz[idx[~poly], :2])
        return out

    def spatial_mask(
        self, box: tuple[float, float, float, float] | None, qgeom: BaseGeometry | None, where: SpatialMode
    ) -> np.ndarray:
        n = len(self.id)
        keep = np.ones(n, bool)
        if box is None and qgeom is None:
            return keep
        x, y = self.xyz[:, 0], self.xyz[:, 1]
        if where == "centroid":
            if box is not None:
                keep &= (x >= box[0]) & (x <= box[2]) & (y >= box[1]) & (y <= box[3])
            if qgeom is not None and keep.any():
                idx = np.flatnonzero(keep)
                keep[idx] = shapely.intersects_xy(qgeom, x[idx], y[idx])
            return keep
        if box is not None:
            npts = np.diff(self.offsets)
            has = npts >= 3
            minx, maxx, miny, maxy = x.copy(), x.copy(), y.copy(), y.copy()
            # a polygon with a vertex in the (closed) box meets it: only the others need shapely
            vertex_in = np.zeros(n, bool)
            if has.any():
                # rows with < 3 points are tested as their point; drop their coords from the reduce
                gather, _ = ragged_take(self.offsets, np.flatnonzero(has))
                cx, cy = self.coords[gather, 0], self.coords[gather, 1]
                st = np.zeros(int(has.sum()), np.int64)
                np.cumsum(npts[has][:-1], out=st[1:])
                minx[has] = np.minimum.reduceat(cx, st)
                maxx[has] = np.maximum.reduceat(cx, st)
                miny[has] = np.minimum.reduceat(cy, st)
                maxy[has] = np.maximum.reduceat(cy, st)
                pin = (cx >= box[0]) & (cx <= box[2]) & (cy >= box[1]) & (cy <= box[3])
                vertex_in[has] = np.logical_or.reduceat(pin, st)
            inside = (minx >= box[0]) & (maxx <= box[2]) & (miny >= box[1]) & (maxy <= box[3])
            overlap = (maxx >= box[0]) & (minx <= box[2]) & (maxy >= box[1]) & (miny <= box[3])
            keep &= inside | (overlap & vertex_in)
            partial = np.flatnonzero(overlap & ~keep)
            if len(partial):
                boxg = shapely.box(*box)
                shapely.prepare(boxg)
                keep[partial] = shapely.intersects(boxg, self.geometries(partial))
        if qgeom is not None and keep.any():
            idx = np.flatnonzero(keep)
            keep[idx] = shapely.intersects(qgeom, self.geometries(idx))
        return keep

    def observations(
        self,
        kind_names: np.ndarray,
        sweep_id: int,
        waypoint: str,
        metas: Sequence[dict[str, object] | None] | None,
    ) -> list[Observation]:
        """All rows as :class:`Observation` objects of one sweep (a shelf's rows going back)."""
        metas = metas if metas is not None else [None] * len(self.id)
        return [
            Observation(
                kind=kind_names[int(self.kind_id[i])],
                sweep_id=int(sweep_id),
                waypoint=waypoint,
                t=float(self.t[i]),
                x=float(self.xyz[i, 0]),
                y=float(self.xyz[i, 1]),
                z=float(self.xyz[i, 2]),
                score=float(self.score[i]),
                polygon=self.coords[self.offsets[i] : self.offsets[i + 1]].copy(),
                area=float(self.area[i]),
                angle_deg=float(self.angle[i]),
                n_points=int(self.n_points[i]),
                meta=metas[i] or {},
            )
            for i in range(len(self.id))
        ]

    def batch(self, keep: np.ndarray, kind_names: np.ndarray, wp_names: np.ndarray) -> ObservationBatch:
        idx = np.flatnonzero(keep)
        idx = idx[np.lexsort((self.id[idx], self.t[idx]))]
        gather, off = ragged_take(self.offsets, idx)
        return ObservationBatch(
            id=self.id[idx],
            kind=kind_names[self.kind_id[idx]],
            sweep_id=self.sweep_id[idx],
            t=self.t[idx],
            xyz=self.xyz[idx],
            score=self.score[idx],
            area=self.area[idx],
            angle_deg=self.angle[idx],
            n_points=self.n_points[idx],
            poly_coords=self.coords[gather].reshape(-1, 2),
            poly_offsets=off,
            waypoint=wp_names[self.wp_id[idx]],
        )
