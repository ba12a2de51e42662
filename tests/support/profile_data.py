"""A desk whose true occupancy is known, as a real recording with its real memory store.

One desk (a table, two tabletop candidates a sweep and its chair) at :data:`DESK`; a person sits at
it on weekdays from 8:30 to 17:00 (UTC) and nobody is there otherwise. The robot sweeps once an
hour at ``hh:20`` for ``days`` days from Monday :data:`T0`; in the hours of :data:`UNOBSERVED_HOURS`
it patrols the far end of the floor (its observed floor misses the desk, and nothing of the desk is
detected), so those hours are never observed. A person detection far from the desk every sweep
must count for no region. The recording (:func:`desk_recording`) is a real MCAP
(:func:`hcviz_testkit.app_fixtures.write_month_recording`) with the store beside it filled with
these observations as done sweeps of the default perception parameters.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hcviz.memory.store import SweepRecord, lattice_cells
from hcviz.observations import Observation
from hcviz.params import Params, perception_hash
from hcviz.recording.types import SweepInfo

T0 = 1_772_409_600.0
"""2026-03-02 00:00 UTC, a Monday."""
DAY = 86400.0
HOUR = 3600.0
DESK = (3.0, 3.0, 1.6, 0.8)
"""Desk centre x, y, width, depth (m)."""
CHAIR = (3.0, 2.3)
ELSEWHERE = (18.0, 12.0)
"""Where the far person detections are, and the far patrol's view centre."""
UNOBSERVED_HOURS = (5, 6)
ARRIVE, LEAVE = 8.5, 17.0


def truly_present(t: float) -> bool:
    """Whether the desk person is at the desk at epoch time ``t``."""
    day = int((t - T0) // DAY)
    hour = (t - T0 - day * DAY) / HOUR
    return day % 7 < 5 and ARRIVE <= hour < LEAVE


def _square(cx: float, cy: float, half: float) -> np.ndarray:
    return np.array(
        [[cx - half, cy - half], [cx + half, cy - half], [cx + half, cy + half], [cx - half, cy + half]]
    )


def _floor(cx: float, cy: float, radius: float, res: float) -> np.ndarray:
    g = np.arange(-radius, radius, res / 2)
    gx, gy = np.meshgrid(cx + g, cy + g)
    pts = np.column_stack([gx.ravel(), gy.ravel()])
    return lattice_cells(pts[np.hypot(pts[:, 0] - cx, pts[:, 1] - cy) < radius], res)


def desk_sweeps(days: int) -> list[tuple[SweepRecord, list[Observation], bool]]:
    """Per sweep: its record, its observations and whether it saw the desk."""
    x, y, w, d = DESK
    table = np.array(
        [[x - w / 2, y - d / 2], [x + w / 2, y - d / 2], [x + w / 2, y + d / 2], [x - w / 2, y + d / 2]]
    )
    out = []
    for i in range(days * 24):
        start = T0 + i * HOUR + 20 * 60
        hour = i % 24
        sees = hour not in UNOBSERVED_HOURS
        wp = "WayPoint1" if sees else "WayPoint2"
        rows: list[tuple[str, float, float, float, np.ndarray, float]] = []  # kind, x, y, z, polygon, area
        if sees:
            rows += [("tabletop", x, y, 0.73, table, w * d)] * 2
            rows.append(("chair", *CHAIR, 0.45, _square(*CHAIR, 0.25), 0.25))
            if truly_present(start):
                px, py = CHAIR[0], CHAIR[1] + 0.1
                rows.append(("person", px, py, 1.0, _square(px, py, 0.2), 0.16))
        rows.append(("person", *ELSEWHERE, 1.0, _square(*ELSEWHERE, 0.2), 0.16))
        obs = [
            Observation(
                kind, i, wp, start + 5.0, ox, oy, oz, 0.9, poly, area=area, angle_deg=1.0, n_points=800
            )  # type: ignore[arg-type]
            for kind, ox, oy, oz, poly, area in rows
        ]
        out.append((SweepRecord(i, wp, start, start + 20.0, "", "done"), obs, sees))
    return out


def desk_recording(path: Path, days: int = 14) -> Path:
    """The real MCAP at ``path`` and its store beside it (see the module docstring); returns ``path``."""
    from hcviz.memory import SQLiteStore
    from hcviz_testkit.app_fixtures import write_month_recording

    path = Path(path)
    sweeps = desk_sweeps(days)
    index = [
        SweepInfo(r.sweep_id, r.waypoint, int(round(r.start_t * 1e9)), int(round(r.end_t * 1e9)), "custom")
        for r, _, _ in sweeps
    ]
    write_month_recording(path, index, frames_per_sweep=2, image_size=(32, 24))
    phash = perception_hash(Params().perception)
    store = SQLiteStore.beside(path)
    try:
        res = store.coverage_res
        near, far = _floor(DESK[0], DESK[1], 3.0, res), _floor(*ELSEWHERE, 3.0, res)
        for rec, obs, sees in sweeps:
            rec = SweepRecord(rec.sweep_id, rec.waypoint, rec.start_t, rec.end_t, phash, "done")
            store.write_sweep(rec, obs, near if sees else far)
    finally:
        store.close()
    return path
