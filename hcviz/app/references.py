"""Reference regions: what the user draws in the app, persisted beside the recording (no viser)."""

from __future__ import annotations

import copy
import json
import logging
import math
import threading
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path
from typing import Any

from shapely.geometry import Polygon

from hcviz.errors import GeoJSONError, HcvizError
from hcviz.io_util import atomic_write_text

log = logging.getLogger("hcviz.app")




@dataclass
class RefRegion:
    """A manual reference region."""

    id: str
    label: str
    coords: list[tuple[float, float]]

    def polygon(self) -> Polygon:
        return Polygon(self.coords)

    @property
    def area(self) -> float:
        return float(self.polygon().area) if len(self.coords) >= 3 else 0.0


def reference_path(recording: Path) -> Path:
    """PATH.mcap → PATH.reference.geojson (beside the recording)."""
    recording = Path(recording)
    return recording.with_name(recording.stem + ".reference.geojson")


def regions_from_geojson(data: Any, source: str = "GeoJSON") -> list[RefRegion]:
    """Parse a FeatureCollection of Polygons into reference regions; GeoJSONError when it is not one."""
    if not isinstance(data, dict) or data.get("type") != "FeatureCollection":
        raise GeoJSONError(f"{source}: not a GeoJSON FeatureCollection")
    feats = data.get("features")
    if not isinstance(feats, list):
        raise GeoJSONError(f"{source}: 'features' is not a list")
    out: list[RefRegion] = []
    seen: set[str] = set()
    for i, feat in enumerate(feats):
        geom = (feat or {}).get("geometry") if isinstance(feat, dict) else None
        if not isinstance(geom, dict) or geom.get("type") != "Polygon":
            kind = geom.get("type") if isinstance(geom, dict) else type(geom).__name__
            raise GeoJSONError(f"{source}: feature {i} is not a Polygon (got {kind})")
        rings = geom.get("coordinates")
        try:
            ring = [(float(p[0]), float(p[1])) for p in rings[0]]
        except (TypeError, IndexError, ValueError) as exc:
            raise GeoJSONError(f"{source}: feature {i} has malformed coordinates") from exc
        if len(ring) >= 2 and ring[0] == ring[-1]:
            ring = ring[:-1]
        if len(ring) < 3 or not all(math.isfinite(c) for p in ring for c in p):
            raise GeoJSONError(f"{source}: feature {i} needs at least 3 finite vertices")
        props = feat.get("properties") or {}
        rid = str(props.get("id", "")) or f"ref-{i + 1}"
        while rid in seen:
            rid = f"{rid}-{i + 1}"
        seen.add(rid)
        label = str(props.get("label", props.get("name", rid)))
        out.append(RefRegion(rid, label, ring))
    return out


def regions_to_geojson(regions: Iterable[RefRegion]) -> dict[str, Any]:
    """The FeatureCollection (map frame, metres) of reference regions."""
    feats = []
    for r in regions:
        ring = [[float(x), float(y)] for x, y in r.coords]
        if ring:
            ring.append(ring[0])
        feats.append({
            "type": "Feature",
            "properties": {"id": r.id, "label": r.label, "area": round(r.area, 4), "kind": "reference"},
            "geometry": {"type": "Polygon", "coordinates": [ring]},
        })
    return {"type": "FeatureCollection", "features": feats}


class ReferenceBook:
    """The reference regions of one recording; every edit is written at once, atomically.

    A file that does not parse is never overwritten: it is renamed to ``*.broken-<time>`` and
    reported through :attr:`problems` (the app shows a notification and logs it).
    """

    def __init__(self, path: Path | None) -> None:
        self.path = None if path is None else Path(path)
        self.regions: list[RefRegion] = []
        self.problems: list[str] = []
        self._lock = threading.RLock()
        if self.path is not None and self.path.exists():
            self._load()

    def _load(self) -> None:
        assert self.path is not None
        try:
            data = json.loads(self.path.read_text())
            self.regions = regions_from_geojson(data, str(self.path))
        except (OSError, UnicodeDecodeError, json.JSONDecodeError, GeoJSONError) as exc:
            stamp = datetime.now().strftime("%Y%m%dT%H%M%S")
            aside = self.path.with_name(f"{self.path.name}.broken-{stamp}")
            n = 1
            while aside.exists():
                aside = self.path.with_name(f"{self.path.name}.broken-{stamp}-{n}")
                n += 1
            self.path.rename(aside)
            reason = str(exc) if isinstance(exc, GeoJSONError) else f"{self.path}: does not parse ({exc})"
            msg = f"{reason}; kept aside as {aside.name}, starting with no reference regions"
            log.warning(msg)
            self.problems.append(msg)
            self.regions = []

    def save(self) -> None:
        if self.path is None:
            return
        with self._lock:
            atomic_write_text(self.path, json.dumps(regions_to_geojson(self.regions), indent=1))

    def get(self, rid: str) -> RefRegion:
        for r in self.regions:
            if r.id == rid:
                return r
        raise KeyError(rid)

    def _new_id(self) -> str:
        used = {r.id for r in self.regions}
        n = len(self.regions) + 1
        while f"ref-{n}" in used:
            n += 1
        return f"ref-{n}"

    def add(self, coords: Sequence[tuple[float, float]], label: str = "") -> RefRegion:
        if len(coords) < 3:
            raise HcvizError("a reference region needs at least 3 points")
        with self._lock:
            rid = self._new_id()
            region = RefRegion(rid, label.strip() or rid, [(float(x), float(y)) for x, y in coords])
            self.regions.append(region)
            self.save()
            return region

    def rename(self, rid: str, label: str) -> None:
        with self._lock:
            self.get(rid).label = label.strip() or rid
            self.save()

    def delete(self, rid: str) -> None:
        with self._lock:
            self.regions = [r for r in self.regions if r.id != rid]
            self.save()

    def move_vertex(self, rid: str, index: int, xy: tuple[float, float]) -> None:
        with self._lock:
            r = self.get(rid)
            r.coords[index] = (float(xy[0]), float(xy[1]))
            self.save()

    def replace(self, regions: list[RefRegion]) -> None:
        with self._lock:
            self.regions = list(regions)
            self.save()

    def polygons(self) -> list[Polygon]:
        with self._lock:
            return [r.polygon() for r in self.regions if len(r.coords) >= 3]

    def snapshot(self) -> list[RefRegion]:
        with self._lock:
            return copy.deepcopy(self.regions)
