"""``hcviz export REC --format nav2 --out DIR``: the regions for a ROS 2 navigation stack.

* ``DIR/mask.pgm`` + ``DIR/mask.yaml``: a Nav2 costmap-filter mask on the recording's ``/map``
  grid (same resolution, origin and size), in map_server's conventions: 8-bit binary PGM whose
  first row is the map's top (largest y), YAML with ``image``, ``resolution``, ``origin``
  ``[x, y, yaw]``, ``negate``, ``occupied_thresh``, ``free_thresh`` and ``mode: raw`` — so a
  cell's value is the pixel's: 0 outside every region, :data:`KIND_VALUES` inside one (a cell in
  two regions takes the later region's kind in the GeoJSON order).
* ``DIR/regions.yaml``: every region with its id, label, confidence, polygon (map metres) and its
  best viewpoints ``[x, y, yaw, visible_fraction]``.

YAML is written in flow style for lists (JSON-compatible, which every YAML 1.2 reader takes).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from hcviz.errors import HcvizError
from hcviz.io_util import atomic_write_bytes, atomic_write_text

KIND_VALUES = {"workstation": 10, "meeting": 20, "kitchen": 30, "lounge": 40, "other": 50}
"""The mask's cell value of each region kind (``mode: raw``: the value as it is)."""
MASK_NAME = "mask.pgm"
OCCUPIED_THRESH = 0.65
FREE_THRESH = 0.25


def region_mask(occupancy: Any, features: list[dict[str, Any]]) -> np.ndarray:
    """(rows, cols) uint8 of the map grid (row 0 at the origin's y): each cell whose centre lies in
    a region's polygon carries its kind's value, 0 elsewhere."""
    import shapely
    from shapely.geometry import shape

    rows, cols = np.asarray(occupancy.data).shape
    res = float(occupancy.resolution)
    ox, oy = (float(v) for v in occupancy.origin_xy)
    mask = np.zeros((rows, cols), np.uint8)
    for f in features:
        poly = shape(f["geometry"])
        value = KIND_VALUES.get(str(f["properties"].get("label", "other")), KIND_VALUES["other"])
        x0, y0, x1, y1 = poly.bounds
        c0, c1 = max(int(np.floor((x0 - ox) / res)), 0), min(int(np.ceil((x1 - ox) / res)), cols)
        r0, r1 = max(int(np.floor((y0 - oy) / res)), 0), min(int(np.ceil((y1 - oy) / res)), rows)
        if c1 <= c0 or r1 <= r0:
            continue
        cc, rr = np.meshgrid(np.arange(c0, c1), np.arange(r0, r1))
        inside = shapely.contains_xy(poly, ox + (cc + 0.5) * res, oy + (rr + 0.5) * res)
        mask[rr[inside], cc[inside]] = value
    return mask


def pgm_bytes(mask: np.ndarray) -> bytes:
    """A binary (P5) 8-bit PGM of ``mask`` with the map's top row first (map_server's image)."""
    img = np.flipud(np.asarray(mask, np.uint8))
    h, w = img.shape
    return f"P5\n{w} {h}\n255\n".encode() + np.ascontiguousarray(img).tobytes()


def write_nav2(geojson: dict[str, Any], occupancy: Any, out: Path) -> dict[str, Any]:
    """Write ``mask.pgm``, ``mask.yaml`` and ``regions.yaml`` into the folder ``out`` from a regions
    GeoJSON (as ``hcviz process`` writes it) on ``occupancy`` (the recording's ``/map``)."""
    if occupancy is None:
        raise HcvizError("--format nav2: the recording has no occupancy map (/map) to put the mask on")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    features = [f for f in geojson["features"] if not f["properties"].get("unused")]
    mask = region_mask(occupancy, features)
    atomic_write_bytes(out / MASK_NAME, pgm_bytes(mask))
    ox, oy = (float(v) for v in occupancy.origin_xy)
    atomic_write_text(
        out / "mask.yaml",
        "\n".join(
            [
                "# hcviz region mask (Nav2 costmap filter mask; mode raw: a cell's value is its kind's)",
                f"image: {MASK_NAME}",
                "mode: raw",
                f"resolution: {float(occupancy.resolution):.6f}",
                f"origin: [{ox:.6f}, {oy:.6f}, 0.0]",
                "negate: 0",
                f"occupied_thresh: {OCCUPIED_THRESH}",
                f"free_thresh: {FREE_THRESH}",
                f"kind_values: {json.dumps(KIND_VALUES)}",
                "",
            ]
        ),
    )
    lines = ["# hcviz regions: label, polygon (map metres) and best viewpoints [x, y, yaw, visible_fraction]"]
    lines.append("regions:")
    for f in features:
        p = f["properties"]
        ring = f["geometry"]["coordinates"][0]
        lines += [
            f"  - id: {json.dumps(str(p.get('id')))}",
            f"    label: {json.dumps(str(p.get('label', 'other')))}",
            f"    label_confidence: {float(p.get('label_confidence', 0.0))}",
            f"    kind_value: {KIND_VALUES.get(str(p.get('label', 'other')), KIND_VALUES['other'])}",
            f"    area: {float(p.get('area', 0.0))}",
            f"    polygon: {json.dumps([[round(float(x), 4), round(float(y), 4)] for x, y in ring])}",
            f"    viewpoints: {json.dumps(p.get('viewpoints', []))}",
        ]
    atomic_write_text(out / "regions.yaml", "\n".join(lines) + "\n")
    return {"path": str(out), "regions": len(features), "cells": int((mask > 0).sum())}
