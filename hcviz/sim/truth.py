"""Ground truth written beside a simulated recording (``*.truth.json``, docs/world-format.md).

Never read by perception: evaluation compares what the method found with this.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import shapely
from shapely.geometry import Polygon

from hcviz.errors import HcvizError
from hcviz.inputs import read_json
from hcviz.io_util import atomic_write_text, dumps_json
from hcviz.params import TableRules
from hcviz.sim.dynamics import SceneState
from hcviz.sim.patrol import PlannedSweep, sweep_duration
from hcviz.sim.world import World, chair_footprint
from hcviz.sim.worldformat import world_to_dict

TRUTH_FORMAT = "hcviz-truth"
TRUTH_VERSION = 1
MAX_TRUTH_BYTES = 256 << 20
"""The largest truth file read back (as ``hcviz.analysis.truth_references`` reads them)."""
REFERENCE_BUFFER = 0.1
"""Metres added around each reference region (the annotator's margin)."""


def _r(v: float) -> float:
    return round(float(v), 4)


def _poly(p: Polygon | list[tuple[float, float]]) -> list[list[float]]:
    coords = list(p.exterior.coords)[:-1] if isinstance(p, Polygon) else p
    return [[_r(x), _r(y)] for x, y in coords]


REGION_KIND_OF_TABLE = {
    "desk": "workstation",
    "meeting": "meeting",
    "counter": "kitchen",
    "kitchen_table": "kitchen",
}
"""The kind of place a reference region around a used table of each kind is (``kind`` in the truth;
``other`` for any table kind not listed)."""


def reference_regions(world: World, buffer: float = REFERENCE_BUFFER) -> list[dict[str, Any]]:
    """What the paper's annotator drew: for every USED table, the convex hull of the table and the
    0.5 m footprints of its chairs at their nominal (home) poses, buffered by ``buffer`` metres,
    with the kind of place it is (``kind``: :data:`REGION_KIND_OF_TABLE`). Unused (storage) tables
    and non-table surfaces get none."""
    out: list[dict[str, Any]] = []
    for t in world.used_tables():
        parts = [Polygon(t.polygon)] + [
            Polygon(chair_footprint(c.x, c.y, c.yaw)) for c in world.chairs_of(t.id)
        ]
        hull = shapely.union_all(parts).convex_hull.buffer(buffer, join_style="mitre")
        hull = shapely.simplify(hull, 0.005)
        out.append(
            {
                "id": f"ref_{t.id}",
                "label": f"{t.room} {t.kind.replace('_', ' ')} ({t.id})",
                "table": t.id,
                "kind": REGION_KIND_OF_TABLE.get(str(t.kind), "other"),
                "room": t.room,
                "chairs": [c.id for c in world.chairs_of(t.id)],
                "polygon": _poly(
                    shapely.orient_polygons(hull)
                    if hasattr(shapely, "orient_polygons")
                    else shapely.geometry.polygon.orient(hull)
                ),
                "area": _r(hull.area),
            }
        )
    return out


def is_table_height(height: float, rules: TableRules | None = None) -> bool:
    """Whether a flat top at ``height`` passes the paper's height rule (0.6–1.1 m)."""
    rules = rules or TableRules()
    return rules.min_height <= height <= rules.max_height


def build_truth(
    world: World,
    sweeps: list[PlannedSweep],
    states: list[SceneState],
    robot_true_poses: list[list[float]],
    visibility: list[dict[str, Any]] | None = None,
    **extra: Any,
) -> dict[str, Any]:
    """The ground truth of a simulated recording as a JSON-able dict.

    ``states[i]`` and ``robot_true_poses[i]`` (``[x, y, yaw]``) belong to ``sweeps[i]``;
    ``visibility[i]`` (optional) is ``{"chairs": {id: pixels}, "people": {...}, "tables": {...}}``.
    ``extra`` keys are stored at the top level (e.g. ``recording``, ``seed``, ``days``).
    """
    if len(states) != len(sweeps) or len(robot_true_poses) != len(sweeps):
        raise ValueError(
            f"build_truth: {len(sweeps)} sweeps but {len(states)} states and "
            f"{len(robot_true_poses)} robot poses"
        )
    if visibility is not None and len(visibility) != len(sweeps):
        raise ValueError(f"build_truth: {len(sweeps)} sweeps but {len(visibility)} visibility entries")
    rules = TableRules()
    wd = world_to_dict(world)
    truth: dict[str, Any] = {
        "format": TRUTH_FORMAT,
        "version": TRUTH_VERSION,
        "world": {"name": world.name, "seed": world.seed},
        "rooms": wd["rooms"],
        "doors": wd["doors"],
        "walls": wd["walls"],
        "waypoints": wd["waypoints"],
        "tables": [
            {
                "id": t.id,
                "room": t.room,
                "kind": t.kind,
                "polygon": _poly(t.polygon),
                "height": t.height,
                "used": t.used,
                "area": _r(Polygon(t.polygon).area),
            }
            for t in world.tables
        ],
        "surfaces": [
            {
                "id": s.id,
                "room": s.room,
                "kind": s.kind,
                "polygon": _poly(s.polygon),
                "height": s.height,
                "area": _r(Polygon(s.polygon).area),
                "is_table_height": is_table_height(s.height, rules),
                "passes_table_rules": is_table_height(s.height, rules)
                and Polygon(s.polygon).area >= rules.min_area,
            }
            for s in world.surfaces
        ],
        "chairs": wd["chairs"],
        "people": wd["people"],
        "meetings": wd["meetings"],
        "reference_regions": reference_regions(world),
        "sweeps": [],
        "chairs_per_sweep": {},
        "people_per_sweep": {},
        "visibility": {},
    }
    for i, (sw, st, pose) in enumerate(zip(sweeps, states, robot_true_poses)):
        if len(pose) != 3 or not all(math.isfinite(float(v)) for v in pose):
            raise ValueError(
                f"build_truth: robot pose of sweep {sw.sweep_id} must be [x, y, yaw], got {pose!r}"
            )
        key = str(sw.sweep_id)
        truth["sweeps"].append(
            {
                "sweep_id": sw.sweep_id,
                "waypoint": sw.waypoint.id,
                "room": sw.waypoint.room,
                "start_t": sw.start_t,
                "end_t": round(sw.start_t + sweep_duration(sw.pattern), 3),
                "pattern": sw.pattern,
                "scene_t": st.t,
                "robot_true_pose": [_r(v) for v in pose],
            }
        )
        truth["chairs_per_sweep"][key] = [
            {
                "id": c.id,
                "x": _r(c.x),
                "y": _r(c.y),
                "yaw": _r(c.yaw),
                "table": c.table,
                "occupied_by": c.occupied_by,
            }
            for c in st.chairs
        ]
        truth["people_per_sweep"][key] = [
            {
                "id": p.id,
                "x": _r(p.x),
                "y": _r(p.y),
                "yaw": _r(p.yaw),
                "posture": p.posture,
                "chair": p.chair,
                "activity": p.activity,
            }
            for p in st.people
        ]
        if visibility is not None:
            truth["visibility"][key] = visibility[i]
    for k, v in extra.items():
        truth[k] = v
    return truth


def preliminary_truth(world: World, recording: str, seed: int = 0) -> dict[str, Any]:
    """What a simulation's truth file holds while the simulation runs: the world's reference
    regions only (they depend on the world, not on the sweeps), marked ``"complete": false``; the
    full truth replaces it when the simulation ends. Lets a live demo score against the truth's
    references from its first sweep; ``hcviz evaluate`` refuses it (it needs the sweeps' truth)."""
    return {
        "complete": False,
        "recording": recording,
        "world": world.name,
        "seed": seed,
        "reference_regions": reference_regions(world),
    }


def write_truth(path: str | Path, truth: dict[str, Any]) -> None:
    """Write the truth JSON atomically."""
    atomic_write_text(Path(path), dumps_json(truth, separators=(",", ":")) + "\n")


def read_truth(path: str | Path) -> dict[str, Any]:
    """Read a truth file written by :func:`write_truth` (HcvizError with the file named otherwise)."""
    data = read_json(path, what="a truth file", max_bytes=MAX_TRUTH_BYTES)
    if not isinstance(data, dict) or data.get("format") != TRUTH_FORMAT:
        raise HcvizError(f'{path}: not a truth file (no "format": "{TRUTH_FORMAT}")')
    return data
