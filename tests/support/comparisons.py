"""Bit-for-bit comparisons that a benchmark and a test of the same fast path share."""

from __future__ import annotations

import sqlite3
from pathlib import Path
from typing import Any

from hcviz.observations import Observation


def observation_key(o: Observation) -> tuple[Any, ...]:
    """Every field of an observation, the polygon as its bytes: equal keys are equal bit for bit."""
    return (
        o.kind,
        o.t,
        o.x,
        o.y,
        o.z,
        o.score,
        o.polygon.tobytes(),
        o.area,
        o.angle_deg,
        o.n_points,
        repr(o.meta),
    )


def same_observations(a: list[Observation], b: list[Observation]) -> bool:
    """Every field of every observation equal, in order (bit for bit)."""
    return [observation_key(o) for o in a] == [observation_key(o) for o in b]


def stored_rows(store: Path) -> list[tuple[Any, ...]]:
    """Every stored sweep (its write time left out), observation (ids included) and coverage row of
    the SQLite store ``store``, read-only."""
    c = sqlite3.connect(f"file:{store}?mode=ro", uri=True)
    try:
        rows = c.execute(
            "SELECT sweep_id, waypoint_id, start_t, end_t, params_hash, status, n_obs, first_id, "
            "last_id FROM sweeps ORDER BY sweep_id"
        ).fetchall()
        rows += c.execute("SELECT * FROM observations ORDER BY id").fetchall()
        rows += c.execute("SELECT * FROM coverage ORDER BY 1").fetchall()
        return rows
    finally:
        c.close()
