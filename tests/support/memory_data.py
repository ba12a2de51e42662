"""Synthetic observations for the memory tests and benchmark (deterministic from a seed).

``python -m hcviz_testkit.memory_data write STORE --sweeps N --per-sweep M`` writes sweeps one by one
and prints ``committed <sweep_id>`` after each commit (the crash test kills it with SIGKILL); run it from the repository root.
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

import numpy as np

from hcviz.memory.store import SweepRecord, lattice_cells
from hcviz.observations import KINDS, Observation

T0 = 1_700_006_400.0
"""A midnight (UTC), 2023-11-15: the synthetic month starts here."""
DAY = 86400.0
FLOOR = (0.0, 0.0, 60.0, 40.0)
"""Synthetic office floor (xmin, ymin, xmax, ymax), metres."""
N_WAYPOINTS = 24


def waypoint_xy(i: int) -> tuple[float, float]:
    """Waypoints on a 6 x 4 grid over the floor."""
    return 5.0 + 10.0 * (i % 6), 5.0 + 10.0 * (i // 6 % 4)


def sweep_time(sweep_id: int, n_sweeps: int = 720, days: float = 30.0) -> float:
    """Sweeps evenly over ``days`` (the paper's month: 720 sweeps)."""
    return T0 + (sweep_id % n_sweeps) * days * DAY / n_sweeps


def random_polygons(
    rng: np.random.Generator, centers: np.ndarray, radius: np.ndarray, npts: np.ndarray
) -> list[np.ndarray]:
    """Convex CCW polygons: ``npts[i]`` points on a circle of ``radius[i]`` about ``centers[i]``."""
    out = []
    for c, r, k in zip(centers, radius, npts):
        ang = np.sort(rng.uniform(0.0, 2 * np.pi, int(k)))
        out.append(c + r * np.stack([np.cos(ang), np.sin(ang)], axis=1))
    return out


def synthetic_sweep(
    sweep_id: int,
    n_obs: int,
    *,
    seed: int = 0,
    params_hash: str = "p0",
    n_sweeps: int = 720,
    days: float = 30.0,
    spread: float = 5.0,
    with_meta: bool = True,
) -> tuple[SweepRecord, list[Observation], np.ndarray]:
    """One sweep of ``n_obs`` random observations near its waypoint, with its floor coverage."""
    rng = np.random.default_rng([seed, sweep_id])
    wp = sweep_id % N_WAYPOINTS
    cx, cy = waypoint_xy(wp)
    start = sweep_time(sweep_id, n_sweeps, days)
    rec = SweepRecord(sweep_id, f"WayPoint{wp}", start, start + 60.0, params_hash, "done")
    kinds = rng.choice(len(KINDS), size=n_obs, p=[0.1, 0.4, 0.5])
    centers = np.stack(
        [cx + rng.uniform(-spread, spread, n_obs), cy + rng.uniform(-spread, spread, n_obs)], axis=1
    )
    radius = np.where(kinds == 0, rng.uniform(0.4, 1.2, n_obs), rng.uniform(0.15, 0.4, n_obs))
    npts = rng.integers(4, 9, n_obs)
    polys = random_polygons(rng, centers, radius, npts)
    ts = start + rng.uniform(0.0, 60.0, n_obs)
    obs = [
        Observation(
            kind=KINDS[k],
            sweep_id=sweep_id,
            waypoint=rec.waypoint,
            t=float(t),
            x=float(c[0]),
            y=float(c[1]),
            z=0.75 if k == 0 else 0.5,
            score=float(s),
            polygon=p,
            area=float(np.pi * r * r),
            angle_deg=float(a),
            n_points=int(m),
            meta={"frame": int(f)} if with_meta else {},
        )
        for k, t, c, s, p, r, a, m, f in zip(
            kinds,
            ts,
            centers,
            rng.uniform(0.3, 1.0, n_obs),
            polys,
            radius,
            rng.uniform(0, 20, n_obs),
            rng.integers(100, 5000, n_obs),
            rng.integers(0, 51, n_obs),
        )
    ]
    gx, gy = np.meshgrid(np.arange(cx - spread, cx + spread, 0.2), np.arange(cy - spread, cy + spread, 0.2))
    cells = lattice_cells(np.stack([gx.ravel(), gy.ravel()], axis=1) + 0.1, 0.2)
    return rec, obs, cells


def expected_count(sweep_id: int, per_sweep: int) -> int:
    """Rows the crash-test writer writes for a sweep (varies per sweep)."""
    return per_sweep + sweep_id % 7


def write_synthetic_sweeps(store: Any, sweep_ids: range, per_sweep: int) -> None:
    """Write the synthetic sweeps ``sweep_ids`` into ``store``, one transaction each (the
    concurrency tests' writers, SQLite and PostGIS)."""
    for sid in sweep_ids:
        rec, obs, cells = synthetic_sweep(sid, expected_count(sid, per_sweep), with_meta=sid % 2 == 0)
        store.write_sweep(rec, obs, cells)


def write_worker(path: str, first: int, n_sweeps: int, per_sweep: int, errors: Any) -> None:
    """Process target: write sweeps one per transaction (the concurrency test's writer)."""
    from hcviz.memory import SQLiteStore

    try:
        with SQLiteStore(path) as store:
            write_synthetic_sweeps(store, range(first, first + n_sweeps), per_sweep)
    except BaseException as exc:  # reported to the parent test
        errors.put(f"writer: {type(exc).__name__}: {exc}")


def read_worker(path: str, per_sweep: int, stop: Any, errors: Any, stats: Any) -> None:
    """Process target: query while the writer appends; every sweep seen must be complete."""
    from hcviz.memory import SQLiteStore

    n_queries, last = 0, -1
    try:
        with SQLiteStore(path, readonly=True) as store:
            while True:
                done = stop.is_set()
                b = store.query(None, t0=T0, t1=T0 + 40 * DAY)
                if len(b) < last:
                    raise AssertionError(f"rows went from {last} to {len(b)}")
                last = len(b)
                sids, counts = np.unique(b.sweep_id, return_counts=True)
                for sid, n in zip(sids.tolist(), counts.tolist()):
                    if n != expected_count(sid, per_sweep):
                        raise AssertionError(f"sweep {sid} seen with {n} rows (half-written?)")
                store.query("chair", bbox=(0.0, 0.0, 20.0, 20.0), t0=T0, t1=T0 + 5 * DAY)
                store.coverage()
                store.sweeps()
                n_queries += 1
                if done:
                    break
    except BaseException as exc:
        errors.put(f"reader: {type(exc).__name__}: {exc}")
    stats.put((n_queries, last))


class _SlowConnection:
    """Wraps a connection so that each bulk insert first sleeps: a writer then spends nearly all
    its time inside transactions, where a SIGKILL has the most to break."""

    def __init__(self, conn: Any, delay_s: float) -> None:
        self._conn, self._delay = conn, delay_s

    def executemany(self, sql: str, rows: Any) -> Any:
        import time

        time.sleep(self._delay)
        return self._conn.executemany(sql, rows)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._conn, name)


def _main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m hcviz_testkit.memory_data")
    sub = ap.add_subparsers(dest="cmd", required=True)
    w = sub.add_parser("write", help="write synthetic sweeps, printing each commit")
    w.add_argument("store")
    w.add_argument("--sweeps", type=int, default=100)
    w.add_argument("--per-sweep", type=int, default=50)
    w.add_argument("--first", type=int, default=0)
    w.add_argument("--slow", type=float, default=0.0, help="sleep this long (s) before each bulk insert")
    args = ap.parse_args(argv)
    from hcviz.memory import SQLiteStore

    store = SQLiteStore(args.store)
    if args.slow > 0:
        store._conn = _SlowConnection(store._conn, args.slow)  # type: ignore[assignment]
    for sid in range(args.first, args.first + args.sweeps):
        rec, obs, cells = synthetic_sweep(sid, expected_count(sid, args.per_sweep), with_meta=False)
        store.write_sweep(rec, obs, cells)
        sys.stdout.write(f"committed {sid}\n")
        sys.stdout.flush()
    store.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(_main())
