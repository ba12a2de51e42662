"""A rerun ``.rrd`` of a run, written with rerun-sdk (``pip install 'hcviz[rerun]'``); no viewer is
spawned (``rerun REC.hcviz.rrd`` opens it).

Entities (all in the map frame, metres, z up):

* ``result/…``: the run's result, static (shown at every time): ``regions/N`` (a mesh extruded to the
  table's height and its outline, labelled), ``tables/N`` (outline at the table's height),
  ``chair_clusters`` (points at the centroids, labelled; ``chair_clusters/footprints`` the
  outlines), ``density`` (the density map as an image, floor-aligned by ``density/values``, a
  tensor of the values in detections/m², NaN unobserved);
* ``by_day/…``: the same entities on the ``time`` timeline (the recording's clock), one state per
  day at the end of its last sweep, as the regions formed.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from hcviz.errors import HcvizError
from hcviz.export.scene import Scene, Snapshot, prism, region_height, ring

TIMELINE = "time"
REGION_RGBA = (0, 190, 215, 90)
REGION_LINE = (0, 190, 215, 255)
TABLE_RGBA = (50, 180, 65, 255)
CHAIR_RGBA = (230, 75, 65, 255)


def _sdk() -> Any:
    try:
        import rerun as rr
    except ImportError:
        raise HcvizError("--format rerun needs rerun-sdk: pip install 'hcviz[rerun]'") from None
    return rr


def _closed(xy: np.ndarray, z: float) -> np.ndarray:
    pts = np.column_stack([xy, np.full(len(xy), z)])
    return np.vstack([pts, pts[:1]])


def density_image(density: Any, vmax: float) -> np.ndarray:
    """The density as an RGBA image (inferno, transparent where unobserved), row 0 at the grid's
    origin (y up in the map)."""
    from matplotlib import colormaps

    vals = np.asarray(density.values, dtype=np.float64)
    obs = np.asarray(density.observed, bool) & np.isfinite(vals)
    norm = np.where(obs, vals, 0.0) / vmax if vmax > 0 else np.zeros(vals.shape)
    rgba: np.ndarray = (colormaps["inferno"](np.clip(norm, 0, 1)) * 255).astype(np.uint8)
    rgba[~obs] = (128, 128, 128, 0)
    return rgba


def log_snapshot(rr: Any, rec: Any, root: str, snap: Snapshot, vmax: float, *, static: bool) -> set[str]:
    """Log one state under ``root``; returns the entity paths logged."""
    r = snap.reasoning
    logged: set[str] = set()

    def log(path: str, *archetypes: Any) -> None:
        for a in archetypes:
            rec.log(path, a, static=static)
        logged.add(path)

    for reg in r.regions:
        h = region_height(r, reg)
        verts, tris = prism(reg.polygon, 0.0, h)
        xy = ring(reg.polygon)
        log(
            f"{root}/regions/{reg.id}",
            rr.Mesh3D(vertex_positions=verts, triangle_indices=tris, albedo_factor=REGION_RGBA),
        )
        log(
            f"{root}/regions/{reg.id}/outline",
            rr.LineStrips3D(
                [_closed(xy, h), _closed(xy, 0.0)],
                colors=REGION_LINE,
                radii=0.01,
                labels=[f"region {reg.id} · {reg.area:.1f} m²", ""],
            ),
        )
    for t in r.tables:
        log(
            f"{root}/tables/{t.id}",
            rr.LineStrips3D(
                [_closed(ring(t.polygon), float(t.height))],
                colors=TABLE_RGBA,
                radii=0.015,
                labels=[f"table {t.id} · {t.height:.2f} m"],
            ),
        )
    if r.clusters:
        cen = np.array([[*cl.centroid, 0.45] for cl in r.clusters], dtype=np.float64)
        log(
            f"{root}/chair_clusters",
            rr.Points3D(
                cen,
                colors=CHAIR_RGBA,
                radii=0.12,
                labels=[f"chairs {cl.id} · {int(cl.n)} det." for cl in r.clusters],
            ),
        )
        strips = [
            _closed(ring(cl.footprint), 0.02)
            for cl in r.clusters
            if getattr(cl.footprint, "geom_type", "") == "Polygon"
        ]
        if strips:
            log(f"{root}/chair_clusters/footprints", rr.LineStrips3D(strips, colors=CHAIR_RGBA, radii=0.01))
    g = snap.density.grid
    values = np.where(snap.density.observed, snap.density.values, np.nan).astype(np.float32)
    log(
        f"{root}/density",
        rr.Image(density_image(snap.density, vmax)),
        rr.AnyValues(
            origin_x=float(g.origin[0]), origin_y=float(g.origin[1]), resolution=float(g.resolution)
        ),
    )
    log(f"{root}/density/values", rr.Tensor(values, dim_names=("y", "x")))
    return logged


def write_rerun(scene: Scene, out: Path) -> dict[str, Any]:
    """Write the ``.rrd`` at ``out`` (temp file + rename)."""
    rr = _sdk()
    out = Path(out)
    tmp = out.with_name(f".{out.name}.tmp{os.getpid()}.rrd")
    rec = rr.RecordingStream("hcviz", recording_id=f"hcviz-export-{Path(scene.recording).name}")
    try:
        rec.save(str(tmp))
        rec.log("/", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        log_snapshot(rr, rec, "result", scene.final, scene.density_max, static=True)
        shown: set[str] = set()
        for snap in scene.steps:
            rec.set_time(TIMELINE, timestamp=np.datetime64(int(snap.t_ns), "ns"))
            now = log_snapshot(rr, rec, "by_day", snap, scene.density_max, static=False)
            for path in sorted(shown - now):  # a region or table of the day before that is gone
                rec.log(path, rr.Clear(recursive=False))
            shown = now
        rec.flush()
        rec.disconnect()
        os.replace(tmp, out)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return {"path": str(out), "steps": len(scene.steps), "regions": len(scene.final.reasoning.regions)}
