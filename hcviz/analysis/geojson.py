"""Reading and writing region GeoJSON (FeatureCollections of Polygons in map metres)."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import shapely
from shapely.geometry import Polygon
from shapely.geometry.polygon import orient

from hcviz.errors import GeoJSONError
from hcviz.io_util import atomic_write_text, dumps_json

MIN_AREA = 1e-6
"""A region polygon with less area (m²) is degenerate and rejected."""


def _ring(path: str, i: int, ring: Any, which: str) -> list[tuple[float, float]]:
    if not isinstance(ring, list) or len(ring) < 3:
        raise GeoJSONError(f"{path}: feature {i}: {which} ring needs at least 3 positions")
    out = []
    for pos in ring:
        if (not isinstance(pos, (list, tuple)) or len(pos) < 2
                or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in pos[:2])):
            raise GeoJSONError(f"{path}: feature {i}: {which} ring has a position that is not [x, y]: {pos!r}"[:200])
        x, y = float(pos[0]), float(pos[1])
        if not (math.isfinite(x) and math.isfinite(y)):
            raise GeoJSONError(f"{path}: feature {i}: {which} ring has a non-finite coordinate")
        out.append((x, y))
    return out


def parse_regions(data: Any, path: str = "<geojson>") -> list[tuple[str, Polygon]]:
    """The (id, polygon) pairs of a parsed GeoJSON FeatureCollection of Polygons."""
    if not isinstance(data, dict) or data.get("type") != "FeatureCollection":
        got = data.get("type") if isinstance(data, dict) else type(data).__name__
        raise GeoJSONError(f"{path}: not a GeoJSON FeatureCollection (type is {got!r})")
    features = data.get("features")
    if not isinstance(features, list):
        raise GeoJSONError(f"{path}: FeatureCollection has no 'features' list")
    out: list[tuple[str, Polygon]] = []
    seen: set[str] = set()
    for i, feat in enumerate(features):
        if not isinstance(feat, dict) or feat.get("type") != "Feature":
            raise GeoJSONError(f"{path}: feature {i}: not a GeoJSON Feature")
        geom = feat.get("geometry")
        if not isinstance(geom, dict):
            raise GeoJSONError(f"{path}: feature {i}: has no geometry")
        gtype = geom.get("type")
        if gtype != "Polygon":
            raise GeoJSONError(f"{path}: feature {i}: geometry is {gtype}, expected Polygon")
        coords = geom.get("coordinates")
        if not isinstance(coords, list) or not coords:
            raise GeoJSONError(f"{path}: feature {i}: Polygon has no coordinates")
        shell = _ring(path, i, coords[0], "exterior")
        holes = [_ring(path, i, h, "interior") for h in coords[1:]]
        poly = Polygon(shell, holes)
        if poly.convex_hull.area < MIN_AREA:
            raise GeoJSONError(f"{path}: feature {i}: polygon is degenerate (area {poly.area:.3g} m²)")
        if not poly.is_valid:
            reason = shapely.is_valid_reason(poly)
            raise GeoJSONError(f"{path}: feature {i}: polygon is not valid ({reason})")
        if poly.area < MIN_AREA:
            raise GeoJSONError(f"{path}: feature {i}: polygon is degenerate (area {poly.area:.3g} m²)")
        props = feat.get("properties") if isinstance(feat.get("properties"), dict) else {}
        ident = feat.get("id", props.get("id", props.get("label", props.get("name", i))))
        ident = str(ident)
        if ident in seen:
            ident = f"{ident}#{i}"
        seen.add(ident)
        out.append((ident, poly))
    return out


def read_regions_geojson(path: str | Path) -> list[tuple[str, Polygon]]:
    """Read a FeatureCollection of Polygons → [(id or label, polygon)].

    The id is the feature's ``id``, else its ``properties.id``/``label``/``name``, else its index.
    Anything else (other geometry types, invalid JSON, degenerate or self-intersecting polygons)
    raises :class:`~hcviz.errors.GeoJSONError` with a one-line message naming the file.
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise GeoJSONError(f"{p}: cannot read ({exc.strerror or exc})") from exc
    except UnicodeDecodeError as exc:
        raise GeoJSONError(f"{p}: not UTF-8 text") from exc
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise GeoJSONError(f"{p}: invalid JSON ({exc.msg} at line {exc.lineno} column {exc.colno})") from exc
    return parse_regions(data, str(p))


def polygon_coordinates(poly: Polygon) -> list[list[list[float]]]:
    """GeoJSON coordinates: closed rings, exterior counter-clockwise, holes clockwise (RFC 7946)."""
    poly = orient(poly, 1.0)
    return [[[float(x), float(y)] for x, y in ring.coords] for ring in (poly.exterior, *poly.interiors)]


def regions_geojson_from_polygons(items: list[tuple[str, Polygon, dict]]) -> dict[str, Any]:
    """A FeatureCollection from (id, polygon, properties); ``id`` and ``area`` are added to the properties."""
    features = []
    for ident, poly, props in items:
        if not isinstance(poly, Polygon) or poly.is_empty:
            raise GeoJSONError(f"region {ident!r}: not a Polygon ({getattr(poly, 'geom_type', type(poly).__name__)})")
        properties = {"id": ident, "area": round(float(poly.area), 6), **(props or {})}
        features.append({"type": "Feature", "id": ident, "properties": properties,
                         "geometry": {"type": "Polygon", "coordinates": polygon_coordinates(poly)}})
    return {"type": "FeatureCollection", "features": features}


def write_geojson(path: str | Path, fc: dict[str, Any]) -> None:
    """Write a FeatureCollection atomically (temp file + rename)."""
    atomic_write_text(Path(path), dumps_json(fc, indent=1) + "\n")
