"""Reading and writing region GeoJSON (FeatureCollections of Polygons in map metres).

One parser, one set of rules, for every reader of region GeoJSON: the CLI's ``--reference``
(:func:`read_regions_geojson`), the app's reference file and uploads
(``hcviz.app.references`` wraps :func:`parse_region_features`). The writers sit beside it:
:func:`reasoning_to_geojson` (the final regions of a reasoning result: ``regions.geojson`` of
``hcviz process``, the app's and ``hcviz export``'s), :func:`references_to_geojson` (reference
regions: the app's reference file) and :func:`regions_geojson_from_polygons` (named polygons).

Rules (every message is one line that names the source and the feature index):

* the document is a FeatureCollection of at most :data:`MAX_FEATURES` Features, each with a
  ``Polygon`` geometry (other geometry types are refused);
* every position is ``[x, y, ...]`` of finite numbers (``bool`` is not a number) with
  ``|x|, |y| <=`` :data:`MAX_COORD` metres; at most :data:`MAX_VERTICES` positions per polygon
  (all rings together); every ring has at least 3 distinct positions (closing position optional);
* holes (interior rings) are kept, everywhere: in the CLI's scoring, in the app's regions and in
  what the app saves;
* a polygon that is not valid (a self-intersecting "bow-tie", a hole crossing the shell…) is
  repaired with :func:`shapely.make_valid`, keeping the largest polygon part, and a note says so;
  one with no area left after that is refused, as is a degenerate (zero-area) one;
* ``properties`` is an object or null; the feature's ``id`` (else ``properties.id``) and
  ``properties.label`` (else ``name``) are strings or finite numbers; longer than
  :data:`MAX_TEXT` characters they are truncated, control characters become spaces (with a note).

A refused feature raises :class:`~hcviz.errors.GeoJSONError`, or with ``drop_invalid=True`` is
left out with a note (the app does that when it reads its own file, so that one bad region does
not cost the others). Problems with the document itself (not JSON, not a FeatureCollection, too
many features) always raise.
"""

from __future__ import annotations

import math
import unicodedata
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import shapely
from shapely.geometry import Polygon
from shapely.geometry.base import BaseGeometry
from shapely.geometry.polygon import orient

from hcviz.errors import GeoJSONError
from hcviz.inputs import loads_json, read_json
from hcviz.io_util import atomic_write_text, dumps_json

if TYPE_CHECKING:
    from hcviz.analysis.objects import OfficeObject
    from hcviz.analysis.occupancy import OccupancyEvidence
    from hcviz.reasoning.algorithm1 import ReasoningResult

MIN_AREA = 1e-6
"""A region polygon with less area (m²) is degenerate and rejected."""
MAX_COORD = 1e5
"""Largest accepted |x| or |y| (m): a sane map extent (100 km)."""
MAX_FEATURES = 2000
"""Most features in one FeatureCollection."""
MAX_VERTICES = 10_000
"""Most positions in one polygon (all its rings together)."""
MAX_TEXT = 200
"""Longest id or label (characters); longer ones are truncated with a note."""
MAX_GEOJSON_BYTES = 64 << 20
"""A GeoJSON file larger than this (64 MiB) is refused unread (the app's uploads: 5 MB)."""
_WHAT = "a GeoJSON file"

Ring = list[tuple[float, float]]


def one_line(text: str, limit: int = 300) -> str:
    """``text`` without control characters (newlines become spaces), at most ``limit`` characters."""
    out = "".join(" " if unicodedata.category(c) in ("Cc", "Zl", "Zp") else c for c in str(text))
    return out if len(out) <= limit else out[: limit - 1] + "…"


@dataclass(frozen=True)
class RegionFeature:
    """One parsed region: its valid polygon, its rings as floats, and its names as given."""

    index: int
    """Position of the feature in the FeatureCollection."""
    polygon: Polygon
    shell: Ring
    """Exterior ring, not closed (the given order, or the repaired polygon's)."""
    holes: list[Ring]
    """Interior rings, not closed."""
    id: str | None
    """The feature's ``id``, else ``properties.id``; None when neither is given."""
    label: str | None
    """``properties.label``, else ``properties.name``; None when neither is given."""
    kind: str | None = None
    """``properties.kind`` when it is a region kind (:data:`hcviz.analysis.labels.LABELS`: the true
    kind a reference region's label is scored against); None when absent or ``"reference"`` (what
    the app writes for a reference region without a kind)."""


def _largest_polygon(geom: BaseGeometry) -> tuple[Polygon | None, float]:
    """The largest Polygon inside ``geom`` (any collection) and the total polygonal area."""
    if isinstance(geom, Polygon):
        return (None if geom.is_empty else geom), float(geom.area)
    best: Polygon | None = None
    total = 0.0
    for part in getattr(geom, "geoms", ()):
        p, a = _largest_polygon(part)
        total += a
        if p is not None and (best is None or p.area > best.area):
            best = p
    return best, total


def _open(ring: Ring) -> Ring:
    return ring[:-1] if len(ring) >= 2 and ring[0] == ring[-1] else ring


def region_polygon(
    shell: Ring, holes: list[Ring], where: str, notes: list[str]
) -> tuple[Ring, list[Ring], Polygon]:
    """Check the rings of one region and return ``(shell, holes, polygon)``, valid and of area.

    Rings are lists of float ``(x, y)``; a closing position is dropped. Invalid polygons are
    repaired (largest part of :func:`shapely.make_valid`, a note appended to ``notes``);
    anything else wrong raises :class:`GeoJSONError` starting with ``where``.
    """
    rings = [shell, *holes]
    n = sum(len(r) for r in rings)
    if n > MAX_VERTICES:
        raise GeoJSONError(f"{where}: polygon has {n} positions, more than {MAX_VERTICES}")
    for ring in rings:
        for x, y in ring:
            if not (math.isfinite(x) and math.isfinite(y)):
                raise GeoJSONError(f"{where}: polygon has a non-finite coordinate")
            if abs(x) > MAX_COORD or abs(y) > MAX_COORD:
                raise GeoJSONError(
                    f"{where}: coordinate ({x:.6g}, {y:.6g}) is outside the map extent "
                    f"(|x|, |y| <= {MAX_COORD:g} m)"
                )
    shell = _open([(float(x), float(y)) for x, y in shell])
    holes = [_open([(float(x), float(y)) for x, y in h]) for h in holes]
    for which, ring in (("exterior", shell), *(("interior", h) for h in holes)):
        if len(ring) < 3:
            raise GeoJSONError(f"{where}: {which} ring needs at least 3 positions")
    try:
        poly = Polygon(shell, holes)
    except (ValueError, shapely.errors.ShapelyError) as exc:
        raise GeoJSONError(f"{where}: polygon cannot be built ({one_line(str(exc), 120)})") from exc
    if poly.is_empty or poly.convex_hull.area < MIN_AREA:
        raise GeoJSONError(f"{where}: polygon is degenerate (area {poly.area:.3g} m²)")
    if not poly.is_valid:
        reason = one_line(shapely.is_valid_reason(poly), 120)
        best, total = _largest_polygon(shapely.make_valid(poly))
        if best is None or best.area < MIN_AREA or not best.is_valid:
            raise GeoJSONError(f"{where}: polygon is not valid ({reason}) and has no area left once repaired")
        best = orient(best, 1.0)
        notes.append(
            f"{where}: polygon was not valid ({reason}); repaired, kept the largest part "
            f"({best.area:.3g} of {total:.3g} m²)"
        )
        poly = best
        shell = [(float(x), float(y)) for x, y in poly.exterior.coords][:-1]
        holes = [[(float(x), float(y)) for x, y in r.coords][:-1] for r in poly.interiors]
    if poly.area < MIN_AREA:
        raise GeoJSONError(f"{where}: polygon is degenerate (area {poly.area:.3g} m²)")
    return shell, holes, poly


def clean_text(value: object, where: str, what: str, notes: list[str]) -> str | None:
    """An id or label: a string or finite number → at most :data:`MAX_TEXT` printable characters."""
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, (str, int, float)):
        raise GeoJSONError(f"{where}: {what} must be a string or a number (got {type(value).__name__})")
    if isinstance(value, float) and not math.isfinite(value):
        raise GeoJSONError(f"{where}: {what} is not a finite number")
    if isinstance(value, int) and abs(value) >= 10**MAX_TEXT:
        raise GeoJSONError(f"{where}: {what} is a number of more than {MAX_TEXT} digits")
    text = value if isinstance(value, str) else str(value)
    cleaned = "".join(" " if unicodedata.category(c) in ("Cc", "Cs", "Zl", "Zp") else c for c in text)
    if cleaned != text:
        notes.append(f"{where}: {what} had control characters, replaced by spaces")
    if len(cleaned) > MAX_TEXT:
        notes.append(f"{where}: {what} is {len(cleaned)} characters long; truncated to {MAX_TEXT}")
        cleaned = cleaned[:MAX_TEXT]
    return cleaned


def _ring(where: str, ring: Any, which: str) -> Ring:
    if not isinstance(ring, list) or len(ring) < 3:
        raise GeoJSONError(f"{where}: {which} ring needs at least 3 positions")
    if len(ring) > MAX_VERTICES + 1:
        raise GeoJSONError(f"{where}: {which} ring has {len(ring)} positions, more than {MAX_VERTICES}")
    out = []
    for pos in ring:
        if (
            not isinstance(pos, (list, tuple))
            or len(pos) < 2
            or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in pos[:2])
        ):
            raise GeoJSONError(
                one_line(f"{where}: {which} ring has a position that is not [x, y]: {pos!r}", 200)
            )
        xy = []
        for v in pos[:2]:
            if isinstance(v, int) and abs(v) > MAX_COORD:
                raise GeoJSONError(
                    f"{where}: {which} ring has a coordinate outside the map extent "
                    f"(|x|, |y| <= {MAX_COORD:g} m)"
                )
            xy.append(float(v))
        if not (math.isfinite(xy[0]) and math.isfinite(xy[1])):
            raise GeoJSONError(f"{where}: {which} ring has a non-finite coordinate")
        out.append((xy[0], xy[1]))
    return out


def _feature(source: str, i: int, feat: Any, notes: list[str]) -> RegionFeature:
    where = f"{source}: feature {i}"
    if not isinstance(feat, dict) or feat.get("type") != "Feature":
        raise GeoJSONError(f"{where}: not a GeoJSON Feature")
    geom = feat.get("geometry")
    if not isinstance(geom, dict):
        raise GeoJSONError(f"{where}: has no geometry")
    gtype = geom.get("type")
    if gtype != "Polygon":
        shown = one_line(gtype, 40) if isinstance(gtype, str) else type(gtype).__name__
        raise GeoJSONError(f"{where}: geometry is {shown}, expected Polygon")
    coords = geom.get("coordinates")
    if not isinstance(coords, list) or not coords:
        raise GeoJSONError(f"{where}: Polygon has no coordinates")
    props = feat.get("properties")
    if props is not None and not isinstance(props, dict):
        raise GeoJSONError(f"{where}: properties must be an object or null (got {type(props).__name__})")
    props = props or {}
    shell = _ring(where, coords[0], "exterior")
    holes = [_ring(where, h, "interior") for h in coords[1:]]
    local: list[str] = []
    shell, holes, poly = region_polygon(shell, holes, where, local)
    ident = feat.get("id")
    ident = clean_text(ident if ident is not None else props.get("id"), where, "id", local)
    label = props.get("label")
    label = clean_text(label if label is not None else props.get("name"), where, "label", local)
    notes.extend(local)
    return RegionFeature(i, poly, shell, holes, ident or None, label, region_kind(props.get("kind"), where))


def region_kind(value: object, where: str) -> str | None:
    """A feature's ``properties.kind``: a region kind (:data:`hcviz.analysis.labels.LABELS`), or None
    for none / ``"reference"``; anything else is a one-line :class:`GeoJSONError` naming ``where``."""
    from hcviz.analysis.labels import LABELS

    if value is None or value == "reference":
        return None
    if isinstance(value, str) and value in LABELS:
        return value
    shown = one_line(repr(value), 60)
    raise GeoJSONError(f"{where}: kind must be one of {', '.join(LABELS)} or reference (got {shown})")


def parse_region_features(
    data: object, source: str = "<geojson>", *, notes: list[str] | None = None, drop_invalid: bool = False
) -> list[RegionFeature]:
    """The regions of a parsed GeoJSON FeatureCollection, by the rules in this module's docstring.

    ``notes`` (when given) receives one line per repair, truncation or (``drop_invalid``) dropped
    feature; the caller shows them (the app as warnings, the CLI on stderr).
    """
    notes = [] if notes is None else notes
    source = one_line(source, 200)
    if not isinstance(data, dict) or data.get("type") != "FeatureCollection":
        got = data.get("type") if isinstance(data, dict) else type(data).__name__
        got = one_line(got, 40) if isinstance(got, str) else got
        raise GeoJSONError(f"{source}: not a GeoJSON FeatureCollection (type is {got!r})")
    features = data.get("features")
    if not isinstance(features, list):
        raise GeoJSONError(f"{source}: FeatureCollection has no 'features' list")
    if len(features) > MAX_FEATURES:
        raise GeoJSONError(f"{source}: {len(features)} features, more than {MAX_FEATURES}")
    out: list[RegionFeature] = []
    for i, feat in enumerate(features):
        try:
            out.append(_feature(source, i, feat, notes))
        except GeoJSONError as exc:
            if not drop_invalid:
                raise
            notes.append(f"{exc}; left out")
    return out


def parse_regions(
    data: object, path: str = "<geojson>", *, notes: list[str] | None = None
) -> list[tuple[str, Polygon]]:
    """The (id, polygon) pairs of a parsed GeoJSON FeatureCollection of Polygons.

    The id is the feature's ``id``, else its ``properties.id``/``label``/``name``, else its index;
    repeated ids get ``#index``. Rules and notes as :func:`parse_region_features` (strict).
    """
    out: list[tuple[str, Polygon]] = []
    seen: set[str] = set()
    for f in parse_region_features(data, path, notes=notes):
        ident = f.id if f.id is not None else f.label if f.label else str(f.index)
        if ident in seen:
            ident = f"{ident}#{f.index}"
        seen.add(ident)
        out.append((ident, f.polygon))
    return out


def loads_geojson(text: str | bytes, source: str) -> object:
    """The parsed JSON of a GeoJSON document (:func:`hcviz.inputs.loads_json`: at most
    :data:`MAX_GEOJSON_BYTES`, bounded nesting), or a one-line :class:`GeoJSONError` naming ``source``."""
    data: object = loads_json(
        text, one_line(source, 200), what=_WHAT, max_bytes=MAX_GEOJSON_BYTES, error=GeoJSONError
    )
    return data


def read_regions_geojson(path: str | Path, *, notes: list[str] | None = None) -> list[tuple[str, Polygon]]:
    """Read a FeatureCollection of Polygons → [(id or label, polygon)].

    The id is the feature's ``id``, else its ``properties.id``/``label``/``name``, else its index.
    Anything else (not a regular file, invalid JSON, other geometry types, degenerate polygons…)
    raises :class:`~hcviz.errors.GeoJSONError` with a one-line message naming the file; invalid
    polygons are repaired with a line in ``notes`` (see the module docstring).
    """
    p = Path(path)
    data = read_json(p, what=_WHAT, max_bytes=MAX_GEOJSON_BYTES, error=GeoJSONError)
    return parse_regions(data, str(p), notes=notes)


def read_region_features(path: str | Path, *, notes: list[str] | None = None) -> list[RegionFeature]:
    """The features of a GeoJSON file (:func:`parse_region_features`, strict), kinds included; the
    same checks and one-line errors as :func:`read_regions_geojson`."""
    p = Path(path)
    data = read_json(p, what=_WHAT, max_bytes=MAX_GEOJSON_BYTES, error=GeoJSONError)
    return parse_region_features(data, str(p), notes=notes)


def polygon_coordinates(poly: Polygon) -> list[list[list[float]]]:
    """GeoJSON coordinates: closed rings, exterior counter-clockwise, holes clockwise (RFC 7946)."""
    poly = orient(poly, 1.0)
    return [[[float(x), float(y)] for x, y in ring.coords] for ring in (poly.exterior, *poly.interiors)]


def reasoning_to_geojson(
    result: ReasoningResult,
    viewpoints: Mapping[str, Sequence[Sequence[float]]] | None = None,
    objects: Mapping[str, Sequence[OfficeObject]] | None = None,
    occupancy: Mapping[str, OccupancyEvidence] | None = None,
) -> dict[str, object]:
    """The final regions as a GeoJSON FeatureCollection in map coordinates (metres).

    One Polygon per region; properties ``id``, ``source_table``, ``chair_clusters``, ``area``
    (m²), ``expanded`` and ``height`` (the source table's mean height, m). With ``viewpoints``
    (region id → ``[[x, y, yaw, visible_fraction], …]``, from
    :meth:`hcviz.analysis.viewpoints.ViewpointResult.by_region`) every region also gets
    ``viewpoints``, its best robot poses (an empty list for a region no reachable pose sees).
    With ``objects`` (region id → :class:`~hcviz.analysis.objects.OfficeObject` list, from
    :func:`hcviz.analysis.objects.objects_by_region`) every region gets ``objects`` and
    ``object_counts``: the office objects a COCO model saw inside it. When usage evidence was
    weighed (``reasoning.unused_min_sweeps``) every region gets ``unused`` (false),
    ``observed_sweeps`` and ``people_seen``, and the unused regions follow with ``unused`` true
    (they are not among the final regions). Every region gets ``label`` (``workstation``,
    ``meeting``, ``kitchen``, ``lounge``, ``other``), ``label_confidence`` and ``label_evidence``
    (:func:`hcviz.analysis.labels.label_regions`; ``occupancy``: region id → its use over time,
    :func:`hcviz.analysis.occupancy.occupancy_evidence` of the regions' profiles).
    """
    from hcviz.analysis.labels import label_regions
    from hcviz.analysis.objects import region_object_properties

    heights = {t.id: t.height for t in result.tables}
    usage = getattr(result, "usage", None) or {}
    unused = getattr(result, "unused_regions", None) or []
    unused_ids = {u.id for u in unused}
    features = []
    labels = label_regions(result, objects, [*result.regions, *unused], occupancy)
    for r in [*result.regions, *unused]:
        lab = labels[str(r.id)]
        evidence = (
            {"unused": r.id in unused_ids, "observed_sweeps": usage[r.id][0], "people_seen": usage[r.id][1]}
            if r.id in usage
            else {}
        )
        features.append(
            {
                "type": "Feature",
                "id": r.id,
                "geometry": {"type": "Polygon", "coordinates": polygon_coordinates(r.polygon)},
                "properties": {
                    "id": r.id,
                    "source_table": r.source_table,
                    "chair_clusters": list(r.chair_clusters),
                    "area": round(r.area, 6),
                    "expanded": r.expanded,
                    "height": round(float(heights.get(r.source_table, float("nan"))), 6),
                    **(
                        {"viewpoints": [[float(v) for v in vp] for vp in viewpoints.get(str(r.id), [])]}
                        if viewpoints is not None
                        else {}
                    ),
                    **(region_object_properties(objects.get(str(r.id), [])) if objects is not None else {}),
                    "label": lab.label,
                    "label_confidence": lab.confidence,
                    "label_evidence": lab.evidence,
                    **evidence,
                },
            }
        )
    return {
        "type": "FeatureCollection",
        "features": features,
        "hcviz": {"frame": "map", "units": "m", "kind": "regions"},
    }


class ReferenceRegionLike(Protocol):
    """What :func:`references_to_geojson` reads of a reference region (the app's ``RefRegion``)."""

    @property
    def id(self) -> str: ...
    @property
    def label(self) -> str: ...
    @property
    def coords(self) -> Sequence[Sequence[float]]:
        """The exterior ring, not closed."""
        ...

    @property
    def holes(self) -> Sequence[Sequence[Sequence[float]]]:
        """The interior rings, not closed."""
        ...

    @property
    def area(self) -> float: ...


def references_to_geojson(regions: Iterable[ReferenceRegionLike]) -> dict[str, object]:
    """The FeatureCollection (map frame, metres) of reference regions, holes included: the rings
    closed, in the order they were drawn; properties ``id``, ``label``, ``area`` (m²) and ``kind``:
    the region's kind when it has one (a label correction), else ``"reference"`` (what the app
    saves and :func:`parse_region_features` reads back)."""
    feats = []
    for r in regions:
        rings = []
        for ring in (r.coords, *r.holes):
            closed = [[float(x), float(y)] for x, y in ring]
            if closed:
                closed.append(closed[0])
            rings.append(closed)
        feats.append(
            {
                "type": "Feature",
                "properties": {
                    "id": r.id,
                    "label": r.label,
                    "area": round(r.area, 4),
                    "kind": getattr(r, "kind", None) or "reference",
                },
                "geometry": {"type": "Polygon", "coordinates": rings},
            }
        )
    return {"type": "FeatureCollection", "features": feats}


def regions_geojson_from_polygons(
    items: list[tuple[str, Polygon, dict[str, object]]],
) -> dict[str, object]:
    """A FeatureCollection from (id, polygon, properties); ``id`` and ``area`` are added to the properties."""
    features = []
    for ident, poly, props in items:
        if not isinstance(poly, Polygon) or poly.is_empty:
            raise GeoJSONError(
                f"region {ident!r}: not a Polygon ({getattr(poly, 'geom_type', type(poly).__name__)})"
            )
        properties = {"id": ident, "area": round(float(poly.area), 6), **(props or {})}
        features.append(
            {
                "type": "Feature",
                "id": ident,
                "properties": properties,
                "geometry": {"type": "Polygon", "coordinates": polygon_coordinates(poly)},
            }
        )
    return {"type": "FeatureCollection", "features": features}


def write_geojson(path: str | Path, fc: Mapping[str, object]) -> None:
    """Write a FeatureCollection atomically (temp file + rename)."""
    atomic_write_text(Path(path), dumps_json(fc, indent=1) + "\n")
