"""PostGIS memory against SQLite: insert rate and query latency on the same N observations, and
perception sweeps per second on a local Dask cluster of 1 and 2 workers.

    .venv/bin/python bench/bench_memory_postgis.py                  # 1 M observations
    .venv/bin/python bench/bench_memory_postgis.py --n 200000       # quicker
    .venv/bin/python bench/bench_memory_postgis.py --cluster-sweeps 8   # + sweeps/s, 1 and 2 workers

The PostgreSQL server is the tests' own (tests/support/postgres.py: a temporary data folder,
fsync off — insert rates are an upper bound for a durable server; queries are unaffected), or
``--url`` for an existing one. Queries (the same calls on both stores, results compared): "chairs
in a room-sized box (6 m x 6 m) over 3 days of a 30-day month" (as bench_memory.py), "one sweep's
rows" (``sweep_ids``, what the analysis reads) and "every tabletop" (a kind over the month).
"""

from __future__ import annotations

import argparse
import json
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from hcviz.memory import SQLiteStore, Store
from hcviz.memory.postgis import PostGISStore
from hcviz_testkit.memory_data import DAY, FLOOR, T0, synthetic_sweep


def _fill(stores: list[Store], n: int, per_sweep: int, chunk: int = 200) -> list[float]:
    """The same sweeps into every store; the write time (s) of each."""
    n_sweeps = max(1, n // per_sweep)
    spent = [0.0] * len(stores)
    for c0 in range(0, n_sweeps, chunk):
        batch = [
            synthetic_sweep(i, per_sweep, n_sweeps=n_sweeps, days=30.0, seed=1)
            for i in range(c0, min(n_sweeps, c0 + chunk))
        ]
        for j, s in enumerate(stores):
            t = time.perf_counter()
            for rec, obs, cells in batch:
                s.write_sweep(rec, obs, cells)
            spent[j] += time.perf_counter() - t
    return spent


def _time(fn, reps) -> tuple[float, float, list[int]]:
    times, sizes = [], []
    for args in reps:
        t = time.perf_counter()
        sizes.append(fn(*args))
        times.append(time.perf_counter() - t)
    times.sort()
    return statistics.median(times) * 1e3, times[int(0.95 * (len(times) - 1))] * 1e3, sizes


def _cluster_rates(url: str, n_sweeps: int, workers: list[int], tmp: Path) -> dict[str, float]:
    """Sweeps per second of ``process_on_cluster`` on a small replica recording (a fresh
    recording name per run, so every sweep is perceived), and of the single process."""
    from hcviz.params import Params
    from hcviz.workflows.cluster import process_on_cluster
    from hcviz.workflows.process import process_recording
    from hcviz_testkit.replica import simulate_small_replica

    rec = simulate_small_replica(tmp / "bench.mcap", sweeps=n_sweeps, workers=1)
    out: dict[str, float] = {}
    t = time.perf_counter()
    process_recording(rec, Params(), progress=False)  # SQLite beside it, one process
    out["single_process_sweeps_per_s"] = n_sweeps / (time.perf_counter() - t)
    for n in workers:
        link = tmp / f"bench_{n}w.mcap"
        shutil.copyfile(rec, link)  # another recording in the memory: nothing cached
        t = time.perf_counter()
        r = process_on_cluster(link, Params(), url, f"local:{n}", progress=False)
        out[f"cluster_{n}_workers_sweeps_per_s"] = r.processed / (time.perf_counter() - t)
        out[f"cluster_{n}_workers_seconds_incl_start"] = time.perf_counter() - t
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=1_000_000, help="observations in each store")
    ap.add_argument("--per-sweep", type=int, default=80)
    ap.add_argument("--queries", type=int, default=100)
    ap.add_argument("--url", default=None, help="an existing PostGIS database (default: start one)")
    ap.add_argument("--cluster-sweeps", type=int, default=0, help="sweeps of the cluster run (0: skip)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    server = None
    url = args.url
    if url is None:
        from hcviz_testkit.postgres import PostgresServer, pg_bin_dir, skip_reason

        reason = skip_reason()
        if reason:
            print(f"cannot run: {reason}", file=sys.stderr)
            return 1
        server = PostgresServer(pg_bin_dir())  # type: ignore[arg-type]
        server.start()
        url = server.new_database()
    res: dict[str, float | int] = {"n": args.n}
    try:
        with tempfile.TemporaryDirectory() as d:
            sq = SQLiteStore(Path(d) / "m.hcdb")
            pg = PostGISStore(url, recording="bench", robot="r1", floor="f1")
            t_sq, t_pg = _fill([sq, pg], args.n, args.per_sweep)
            res["insert_sqlite_obs_per_s"] = args.n / t_sq
            res["insert_postgis_obs_per_s"] = args.n / t_pg
            rng = np.random.default_rng(7)
            boxes = []
            for _ in range(args.queries):
                x0, y0 = rng.uniform(FLOOR[0], FLOOR[2] - 6.0), rng.uniform(FLOOR[1], FLOOR[3] - 6.0)
                t0 = T0 + rng.uniform(0, 27) * DAY
                boxes.append(((x0, y0, x0 + 6.0, y0 + 6.0), t0, t0 + 3 * DAY))
            n_sweeps = args.n // args.per_sweep
            sweeps = [([int(s)],) for s in rng.integers(0, n_sweeps, args.queries)]
            for name, store in (("sqlite", sq), ("postgis", pg)):
                store.query("chair", bbox=boxes[0][0], t0=boxes[0][1], t1=boxes[0][2])  # warm
                med, p95, sizes = _time(
                    lambda b, t0, t1, s=store: len(s.query("chair", bbox=b, t0=t0, t1=t1)), boxes
                )
                res[f"{name}_box_3days_median_ms"], res[f"{name}_box_3days_p95_ms"] = med, p95
                res[f"{name}_box_3days_mean_rows"] = float(np.mean(sizes))
                res[f"_{name}_box_sizes"] = sum(sizes)
                med, p95, _ = _time(lambda ids, s=store: len(s.query(None, sweep_ids=ids)), sweeps)
                res[f"{name}_one_sweep_median_ms"], res[f"{name}_one_sweep_p95_ms"] = med, p95
                med, _, sizes = _time(lambda s=store: len(s.query("tabletop")), [()] * 3)
                res[f"{name}_all_tabletops_median_ms"], res["tabletops"] = med, sizes[0]
            assert res["_sqlite_box_sizes"] == res["_postgis_box_sizes"], "the backends disagree"
            sq.close()
            pg.close()
            if args.cluster_sweeps:
                res.update(
                    _cluster_rates(
                        server.new_database() if server else url, args.cluster_sweeps, [1, 2], Path(d)
                    )
                )
    finally:
        if server is not None:
            server.stop()
    res = {k: v for k, v in res.items() if not k.startswith("_")}
    if args.json:
        print(json.dumps(res))
    else:
        for k, v in res.items():
            print(f"{k}: {v:,.2f}" if isinstance(v, float) else f"{k}: {v}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
