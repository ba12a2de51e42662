"""A synthetic office built to need a τp in a narrow range (tests of `hcviz tune`).

Each desk (1.6 × 0.8 m, 0.73 m high) has two *own* chairs whose footprints lie ``NEAR_GAP`` from
its long edge and, behind it on the other side, two *visitor* chairs ``FAR_GAP`` away that belong
to no desk's region. With τe = 0.1 (scale) the initial regions' gaps are a little smaller (the
desk's grows 4 cm across its depth, a chair's 2.5 cm): a τp between the near and the far gap
associates exactly the own chairs; the paper's τp = 1 m also pulls in the visitors.

The observations are written into the real SQLite store beside a real MCAP recording
(:func:`hcviz_testkit.app_fixtures.write_month_recording`), as if perception had run; the
reference regions are the regions hcviz computes with :data:`GOOD` (the known-good parameters).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
from shapely.geometry import Polygon

from hcviz.memory.store import SweepRecord
from hcviz.observations import Observation
from hcviz.params import Params, perception_hash
from hcviz.recording.types import SweepInfo

DESK = (1.6, 0.8, 0.73)
CHAIR = 0.5
NEAR_GAP = 0.45
"""Own chairs: footprint edge to desk edge (m)."""
FAR_GAP = 0.95
"""Visitor chairs: footprint edge to desk edge (m)."""
GOOD_TAU_P = 0.65
GOOD = dataclasses.replace(Params(), reasoning=dataclasses.replace(Params().reasoning, tau_p=GOOD_TAU_P))
"""The parameters the reference regions are drawn with."""
T0 = 1.7e9


def _rect(cx: float, cy: float, w: float, d: float) -> np.ndarray:
    return np.array(
        [
            [cx - w / 2, cy - d / 2],
            [cx + w / 2, cy - d / 2],
            [cx + w / 2, cy + d / 2],
            [cx - w / 2, cy + d / 2],
        ]
    )


def desks(n_desks: int, seed: int) -> list[tuple[float, float]]:
    """Desk centres on a row, 6 m apart, jittered by the seed."""
    rng = np.random.default_rng(seed)
    return [(3.0 + 6.0 * i + rng.uniform(-0.3, 0.3), 4.0 + rng.uniform(-0.3, 0.3)) for i in range(n_desks)]


def chairs(desk: tuple[float, float]) -> tuple[list[tuple[float, float]], list[tuple[float, float]]]:
    """(own, visitor) chair centres of a desk: own ones below its long edge, visitors above."""
    cx, cy = desk
    w, d, _ = DESK
    own_y = cy - d / 2 - NEAR_GAP - CHAIR / 2
    far_y = cy + d / 2 + FAR_GAP + CHAIR / 2
    return [(cx - 0.45, own_y), (cx + 0.45, own_y)], [(cx - 0.45, far_y), (cx + 0.45, far_y)]


def sweep_observations(sweep_id: int, n_desks: int, seed: int) -> list[Observation]:
    """One sweep's tabletops and chairs (a little noise, each object seen once)."""
    rng = np.random.default_rng([seed, sweep_id])
    t = T0 + sweep_id * 3600.0
    wp = f"WayPoint{sweep_id % 10 + 1}"
    out: list[Observation] = []
    for desk in desks(n_desks, seed):
        w, d, h = DESK
        poly = _rect(*desk, w, d) + rng.normal(0, 0.01, (4, 2))
        out.append(Observation("tabletop", sweep_id, wp, t, desk[0], desk[1], h, 1.0, poly, w * d, 1.0, 800))
        own, far = chairs(desk)
        for x, y in own + far:
            x, y = x + rng.normal(0, 0.02), y + rng.normal(0, 0.02)
            out.append(
                Observation(
                    "chair", sweep_id, wp, t + 1.0, x, y, 0.45, 0.9, _rect(x, y, CHAIR, CHAIR), CHAIR**2
                )
            )
    return out


def write_office(store_path: Path, *, sweeps: int = 8, n_desks: int = 3, seed: int = 0) -> list[int]:
    """Write the office's sweeps into the store at ``store_path`` (done with the default
    perception parameters); returns the sweep ids."""
    from hcviz.memory import SQLiteStore

    phash = perception_hash(Params().perception)
    store = SQLiteStore(store_path)
    try:
        for s in range(sweeps):
            wp = f"WayPoint{s % 10 + 1}"
            rec = SweepRecord(s, wp, T0 + s * 3600.0, T0 + s * 3600.0 + 60.0, phash, "done")
            cells = np.array([[i, j] for i in range(0, 200, 4) for j in range(0, 100, 4)], np.int32)
            store.write_sweep(rec, sweep_observations(s, n_desks, seed), cells)
    finally:
        store.close()
    return list(range(sweeps))


def write_office_recording(path: Path, *, sweeps: int = 8, n_desks: int = 3, seed: int = 0) -> Path:
    """A real MCAP recording at ``path`` with the office's sweeps and its store pre-filled."""
    from hcviz_testkit.app_fixtures import write_month_recording

    index = [
        SweepInfo(
            s,
            f"WayPoint{s % 10 + 1}",
            int((T0 + s * 3600.0) * 1e9),
            int((T0 + s * 3600.0 + 60) * 1e9),
            "custom",
        )
        for s in range(sweeps)
    ]
    write_month_recording(path, index, frames_per_sweep=2, image_size=(32, 24), seed=seed)
    write_office(path.with_suffix(".hcdb"), sweeps=sweeps, n_desks=n_desks, seed=seed)
    return path


def good_reference(store_path: Path, sweep_ids: list[int], params: Params = GOOD) -> list[Polygon]:
    """The reference regions: hcviz's regions of the office with ``params`` (default :data:`GOOD`)."""
    from hcviz.memory import SQLiteStore
    from hcviz.workflows.process import analyse

    store = SQLiteStore(store_path)
    try:
        return [r.polygon for r in analyse(store, params, sweep_ids=sweep_ids).reasoning.regions]
    finally:
        store.close()


def tau_p_window(tau_e: float = 0.1, mode: str = "scale") -> tuple[float, float]:
    """The τp range that associates the own chairs and not the visitors, for a τe and its
    reading (the initial regions' gaps, from the noise-free geometry)."""
    from hcviz.reasoning.regions import initial_region

    desk = (10.0, 10.0)
    table = initial_region(Polygon(_rect(*desk, DESK[0], DESK[1])), tau_e, mode)  # type: ignore[arg-type]
    own, far = chairs(desk)
    # the two chairs of a side are one cluster or two: the gap to the desk is the same
    near = min(
        table.distance(initial_region(Polygon(_rect(x, y, CHAIR, CHAIR)), tau_e, mode)) for x, y in own
    )  # type: ignore[arg-type]
    away = min(
        table.distance(initial_region(Polygon(_rect(x, y, CHAIR, CHAIR)), tau_e, mode)) for x, y in far
    )  # type: ignore[arg-type]
    return near, away
