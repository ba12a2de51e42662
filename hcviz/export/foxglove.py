"""A Foxglove sidecar MCAP of a run, written with foxglove-sdk (``pip install 'hcviz[foxglove]'``).

Opened in Foxglove together with the recording (same clock, frame ``map``), it shows the regions on
the robot's data. Topics:

* ``/hcviz/regions`` (``foxglove.SceneUpdate``): the run's result (what regions.geojson holds),
  once at the recording's start, so it shows at every playback time: each region extruded from
  the floor to its table's height, its outline, and a label; each tracked table (slab at its
  height, outline, label) and each chair cluster (footprint outline, centroid marker, label) as
  entities of their own (ids ``region/N``, ``table/N``, ``chair_cluster/N``);
* ``/hcviz/regions/by_day``: the same entities as they formed, one update per day at the end of
  that day's last sweep (the sweeps up to then);
* ``/hcviz/density`` (``nav_msgs/msg/OccupancyGrid``, ROS 2 CDR, as the recording's ``/map``): the
  run's people-density map, at the recording's start; cells 0–100 of the run's densest cell, −1
  unobserved; ``/hcviz/density/by_day``: the density as it formed, per day (same scale).

Each SceneUpdate first deletes every entity, so each is complete on its own (seeking shows the
latest one).
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from hcviz.errors import HcvizError
from hcviz.export.scene import Scene, Snapshot, density_occupancy, prism, region_height, ring

REGIONS_TOPIC = "/hcviz/regions"
REGIONS_BY_DAY_TOPIC = "/hcviz/regions/by_day"
DENSITY_TOPIC = "/hcviz/density"
DENSITY_BY_DAY_TOPIC = "/hcviz/density/by_day"
FRAME = "map"

REGION_RGBA = (0.0, 0.75, 0.85, 0.30)
TABLE_RGBA = (0.20, 0.70, 0.25, 0.85)
CHAIR_RGBA = (0.90, 0.30, 0.25, 0.90)
TEXT_RGBA = (1.0, 1.0, 1.0, 1.0)
LINE_THICKNESS = 0.02
TABLE_SLAB = 0.03
"""Thickness (m) of a table's slab under its height."""


def _sdk() -> Any:
    try:
        import foxglove
    except ImportError:
        raise HcvizError("--format foxglove needs foxglove-sdk: pip install 'hcviz[foxglove]'") from None
    return foxglove


def _m(fg: Any) -> Any:
    """foxglove.messages (newer SDKs), else foxglove.schemas."""
    return getattr(fg, "messages", None) or fg.schemas


def _color(M: Any, rgba: tuple[float, float, float, float]) -> Any:
    return M.Color(r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3])


def _points(M: Any, xyz: np.ndarray) -> list[Any]:
    return [M.Point3(x=float(x), y=float(y), z=float(z)) for x, y, z in np.asarray(xyz, dtype=np.float64)]


def _pose(M: Any, x: float = 0.0, y: float = 0.0, z: float = 0.0) -> Any:
    return M.Pose(position=M.Vector3(x=x, y=y, z=z), orientation=M.Quaternion(x=0.0, y=0.0, z=0.0, w=1.0))


def _timestamp(M: Any, t_ns: int) -> Any:
    sec, nsec = divmod(int(t_ns), 1_000_000_000)
    return M.Timestamp(sec, nsec)


def _outline(M: Any, xy: np.ndarray, z: float, rgba: tuple[float, float, float, float]) -> Any:
    return M.LinePrimitive(
        type=M.LinePrimitiveLineType.LineLoop,
        pose=_pose(M),
        thickness=LINE_THICKNESS,
        scale_invariant=False,
        points=_points(M, np.column_stack([xy, np.full(len(xy), z)])),
        color=_color(M, rgba),
    )


def _solid(M: Any, polygon: Any, z0: float, z1: float, rgba: tuple[float, float, float, float]) -> Any:
    verts, tris = prism(polygon, z0, z1)
    return M.TriangleListPrimitive(
        pose=_pose(M), points=_points(M, verts[tris.ravel()]), color=_color(M, rgba)
    )


def _label(M: Any, x: float, y: float, z: float, text: str) -> Any:
    return M.TextPrimitive(
        pose=_pose(M, x, y, z),
        billboard=True,
        font_size=14.0,
        scale_invariant=True,
        color=_color(M, TEXT_RGBA),
        text=text,
    )


def _meta(M: Any, **kv: Any) -> list[Any]:
    return [M.KeyValuePair(key=k, value=v if isinstance(v, str) else json.dumps(v)) for k, v in kv.items()]


def scene_entities(M: Any, snap: Snapshot, t_ns: int) -> list[Any]:
    """The SceneEntities of one state: regions, tables, chair clusters."""
    r = snap.reasoning
    ts = _timestamp(M, t_ns)
    out = []
    for reg in r.regions:
        h = region_height(r, reg)
        xy = ring(reg.polygon)
        c = reg.polygon.centroid
        out.append(
            M.SceneEntity(
                timestamp=ts,
                frame_id=FRAME,
                id=f"region/{reg.id}",
                metadata=_meta(
                    M,
                    kind="region",
                    id=reg.id,
                    source_table=reg.source_table,
                    chair_clusters=list(reg.chair_clusters),
                    area=round(float(reg.area), 6),
                    expanded=bool(reg.expanded),
                    height=round(h, 6),
                ),
                triangles=[_solid(M, reg.polygon, 0.0, h, REGION_RGBA)],
                lines=[
                    _outline(M, xy, h, REGION_RGBA[:3] + (1.0,)),
                    _outline(M, xy, 0.0, REGION_RGBA[:3] + (1.0,)),
                ],
                texts=[_label(M, float(c.x), float(c.y), h + 0.25, f"region {reg.id} · {reg.area:.1f} m²")],
            )
        )
    for t in r.tables:
        xy = ring(t.polygon)
        c = t.polygon.centroid
        h = float(t.height)
        out.append(
            M.SceneEntity(
                timestamp=ts,
                frame_id=FRAME,
                id=f"table/{t.id}",
                metadata=_meta(M, kind="table", id=t.id, height=round(h, 6), observations=t.n_obs),
                triangles=[_solid(M, t.polygon, h - TABLE_SLAB, h, TABLE_RGBA)],
                lines=[_outline(M, xy, h, TABLE_RGBA)],
                texts=[_label(M, float(c.x), float(c.y), h + 0.1, f"table {t.id} · {h:.2f} m")],
            )
        )
    for cl in r.clusters:
        fp = cl.footprint
        x, y = (float(v) for v in cl.centroid)
        lines = [_outline(M, ring(fp), 0.02, CHAIR_RGBA)] if getattr(fp, "geom_type", "") == "Polygon" else []
        out.append(
            M.SceneEntity(
                timestamp=ts,
                frame_id=FRAME,
                id=f"chair_cluster/{cl.id}",
                metadata=_meta(M, kind="chair_cluster", id=cl.id, detections=int(cl.n)),
                lines=lines,
                cylinders=[
                    M.CylinderPrimitive(
                        pose=_pose(M, x, y, 0.225),
                        size=M.Vector3(x=0.35, y=0.35, z=0.45),
                        bottom_scale=1.0,
                        top_scale=1.0,
                        color=_color(M, CHAIR_RGBA),
                    )
                ],
                texts=[_label(M, x, y, 0.7, f"chairs {cl.id} · {int(cl.n)} det.")],
            )
        )
    return out


def scene_update(M: Any, snap: Snapshot, t_ns: int) -> Any:
    deletion = M.SceneEntityDeletion(timestamp=_timestamp(M, t_ns), type=M.SceneEntityDeletionType.All)
    return M.SceneUpdate(deletions=[deletion], entities=scene_entities(M, snap, t_ns))


def density_cdr(snap: Snapshot, t_ns: int, vmax: float) -> bytes:
    """The density of a state as a CDR nav_msgs/msg/OccupancyGrid (the recording writer's message)."""
    from hcviz.recording import msgdefs
    from hcviz.recording.writer import encode_message, occupancy_grid_msg

    g = snap.density.grid
    msg = occupancy_grid_msg(density_occupancy(snap.density, vmax), g.resolution, g.origin, t_ns, FRAME)
    return encode_message(msgdefs.OCCUPANCY_GRID, msg)


def write_foxglove(scene: Scene, out: Path) -> dict[str, Any]:
    """Write the sidecar MCAP at ``out`` (atomically: a temp file, then a rename). Returns what it
    wrote (topics → message counts)."""
    fg = _sdk()
    M = _m(fg)
    from hcviz.recording import msgdefs

    out = Path(out)
    tmp = out.with_name(f".{out.name}.tmp{os.getpid()}")
    ctx = fg.Context()
    counts = {REGIONS_TOPIC: 0, REGIONS_BY_DAY_TOPIC: 0, DENSITY_TOPIC: 0, DENSITY_BY_DAY_TOPIC: 0}
    try:
        with fg.open_mcap(str(tmp), allow_overwrite=True, context=ctx) as w:
            regions = fg.channels.SceneUpdateChannel(REGIONS_TOPIC, context=ctx)
            by_day = fg.channels.SceneUpdateChannel(REGIONS_BY_DAY_TOPIC, context=ctx)
            schema = fg.Schema(
                name=msgdefs.OCCUPANCY_GRID,
                encoding="ros2msg",
                data=msgdefs.MSGDEFS[msgdefs.OCCUPANCY_GRID].encode(),
            )
            density = fg.Channel(DENSITY_TOPIC, schema=schema, message_encoding="cdr", context=ctx)
            density_by_day = fg.Channel(
                DENSITY_BY_DAY_TOPIC, schema=schema, message_encoding="cdr", context=ctx
            )
            w.write_metadata(
                "hcviz",
                {
                    "kind": "hcviz-sidecar",
                    "recording": Path(scene.recording).name,
                    "density_max": repr(scene.density_max),
                    "regions": str(len(scene.final.reasoning.regions)),
                },
            )
            regions.log(scene_update(M, scene.final, scene.start_ns), log_time=scene.start_ns)
            density.log(density_cdr(scene.final, scene.start_ns, scene.density_max), log_time=scene.start_ns)
            counts[REGIONS_TOPIC] += 1
            counts[DENSITY_TOPIC] += 1
            for snap in scene.steps:
                by_day.log(scene_update(M, snap, snap.t_ns), log_time=snap.t_ns)
                density_by_day.log(density_cdr(snap, snap.t_ns, scene.density_max), log_time=snap.t_ns)
                counts[REGIONS_BY_DAY_TOPIC] += 1
                counts[DENSITY_BY_DAY_TOPIC] += 1
        os.replace(tmp, out)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return {"path": str(out), "topics": counts}
