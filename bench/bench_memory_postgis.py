"""PostGIS memory against SQLite: insert rate and query latency on the same N observations, and
perception sweeps per second on a local Dask cluster of 1 and 2 workers.

    .venv/bin/python bench/bench_memory_postgis.py                  # 1 M observations
    .venv/bin/python bench/bench_memory_postgis.py --n 200000       # quicker
    .venv/bin/python bench/bench_memory_postgis.py --cluster-sweeps 8   # + sweeps/s, 1 and 2 workers

The PostgreSQL server is the tests' own (hcviz_testkit.postgres: a temporary data folder,
fsync off, 64 MB shared buffers — insert rates are an upper bound for a durable server; queries
are unaffected), or ``--url`` for an existing one. Inserts (issue 26): ``write_sweep`` (one
round trip per sweep: the rows from ``unnest`` of binary arrays in one pipeline with ``BEGIN``,
the lock, the sweep's rows and ``COMMIT``; ids reserved in blocks) fills the store; two earlier
paths write the first ``--baseline-n`` of the same observations into databases of their own (a
smaller store: the ratios favour them): ``write_sweep_copy`` (one binary COPY, four round trips
per sweep, schema 3's one GiST) and the baseline of the TARGET row, the path before both
(``write_sweep_text_copy``: text COPY row by row, a round trip per statement, schema 2's four
GiSTs restored by ``LEGACY_INDEXES``). ``empty_round_trip_median_ms``: a ``SELECT 1``.
Queries (the same calls on both stores, results compared): "chairs in a room-sized box (6 m x 6 m) over 3 days of a
30-day month" (as bench_memory.py; its ``EXPLAIN ANALYZE`` printed), "one sweep's rows"
(``sweep_ids``, what the analysis reads) and "every tabletop" (a kind over the month).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
from targetrow import load_average, target_row

from hcviz.memory import SQLiteStore
from hcviz.memory.postgis import FETCH_BY_ID, LEGACY_INDEXES, PostGISStore
from hcviz_testkit.memory_data import DAY, FLOOR, T0, synthetic_sweep


def _server_cpu(pid: int | None) -> float:
    """CPU seconds used so far by a local server process (0 when it cannot be read)."""
    if pid is None:
        return 0.0
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return 0.0


def _fill(
    writers: list[tuple[Callable[..., None], int, int | None]],
    n: int,
    per_sweep: int,
    head: int,
    chunk: int = 200,
) -> tuple[list[float], list[float], list[float]]:
    """The same sweeps through every writer (``write_sweep`` of a store, up to its own number of
    observations, its server process id or None); the write time (s) of each, in all and over the
    first ``head`` observations, and the CPU time (s) of this process and its server process."""
    n_sweeps = max(1, n // per_sweep)
    spent = [0.0] * len(writers)
    spent_head = [0.0] * len(writers)
    cpu = [0.0] * len(writers)
    for c0 in range(0, n_sweeps, chunk):
        batch = [
            synthetic_sweep(i, per_sweep, n_sweeps=n_sweeps, days=30.0, seed=1)
            for i in range(c0, min(n_sweeps, c0 + chunk))
        ]
        for j, (write, upto, pid) in enumerate(writers):
            c = time.process_time() + _server_cpu(pid)
            for k, (rec, obs, cells) in enumerate(batch[: max(0, upto // per_sweep - c0)]):
                t = time.perf_counter()
                write(rec, obs, cells)
                dt = time.perf_counter() - t
                spent[j] += dt
                if c0 + k < head // per_sweep:
                    spent_head[j] += dt
            cpu[j] += time.process_time() + _server_cpu(pid) - c
    return spent, spent_head, cpu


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
    ap.add_argument(
        "--baseline-n", type=int, default=40_000, help="observations written by the baseline insert path"
    )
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
    explain: list[str] = []
    explain_write: list[str] = []
    try:
        with tempfile.TemporaryDirectory() as d:
            sq = SQLiteStore(Path(d) / "m.hcdb")
            pg = PostGISStore(url, recording="bench", robot="r1", floor="f1")
            base_n = min(args.baseline_n, args.n)
            base = None
            writers = [(sq.write_sweep, args.n, None), (pg.write_sweep, args.n, pg._c().info.backend_pid)]
            copy = None
            if base_n:
                # the binary COPY path before one round trip per sweep (schema 3, 4 round trips)
                copy = PostGISStore(
                    server.new_database() if server else url, recording="bench-copy", robot="r1", floor="f1"
                )
                writers.append((copy.write_sweep_copy, base_n, copy._c().info.backend_pid))
                base = PostGISStore(
                    server.new_database() if server else url,
                    recording="bench-baseline",
                    robot="r1",
                    floor="f1",
                )
                for stmt in LEGACY_INDEXES:  # schema 2's indexes, as the memory had them
                    base._c().execute(stmt)
                writers.append((base.write_sweep_text_copy, base_n, base._c().info.backend_pid))
            rt = []
            for _ in range(200):
                t = time.perf_counter()
                pg._c().execute("SELECT 1").fetchone()
                rt.append(time.perf_counter() - t)
            res["empty_round_trip_median_ms"] = statistics.median(rt) * 1e3
            spent, head, cpu = _fill(writers, args.n, args.per_sweep, base_n)
            res["insert_sqlite_obs_per_s"] = args.n / spent[0]
            res["insert_postgis_obs_per_s"] = args.n / spent[1]
            # per CPU second of client and server together: what a machine not shared would
            # approach (the wall rate above also waits for the four round trips per sweep)
            res["insert_sqlite_obs_per_cpu_s"] = args.n / cpu[0]
            res["insert_postgis_obs_per_cpu_s"] = args.n / cpu[1]
            if base is not None:
                # the same first sweeps into both PostGIS stores: the like-for-like ratio
                res["insert_postgis_first_obs_per_s"] = base_n / head[1]
                res["insert_postgis_copy_obs_per_s"] = base_n / spent[2]
                res["insert_postgis_copy_obs_per_cpu_s"] = base_n / cpu[2]
                res["insert_postgis_baseline_obs_per_s"] = base_n / spent[3]
                res["insert_postgis_baseline_obs_per_cpu_s"] = base_n / cpu[3]
                base.close()
                assert copy is not None
                copy.close()
            rng = np.random.default_rng(7)
            boxes = []
            for _ in range(args.queries):
                x0, y0 = rng.uniform(FLOOR[0], FLOOR[2] - 6.0), rng.uniform(FLOOR[1], FLOOR[3] - 6.0)
                t0 = T0 + rng.uniform(0, 27) * DAY
                boxes.append(((x0, y0, x0 + 6.0, y0 + 6.0), t0, t0 + 3 * DAY))
            n_sweeps = args.n // args.per_sweep
            sweeps = [([int(s)],) for s in rng.integers(0, n_sweeps, args.queries)]
            explain_write = pg.explain_write_sweep(
                *synthetic_sweep(n_sweeps + 1, args.per_sweep, n_sweeps=n_sweeps, days=30.0, seed=1)
            )
            pg._c().execute("VACUUM ANALYZE observations")  # what autovacuum does on a server
            by_id = PostGISStore(url, recording="bench")  # the fetch before: blobs sorted by id
            by_id.fetch_sql = FETCH_BY_ID
            for name, store in (("sqlite", sq), ("postgis", pg), ("postgis_by_id", by_id)):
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
            explain = pg.explain_query("chair", bbox=boxes[0][0], t0=boxes[0][1], t1=boxes[0][2])
            assert res["_sqlite_box_sizes"] == res["_postgis_box_sizes"], "the backends disagree"
            assert res["_postgis_by_id_box_sizes"] == res["_postgis_box_sizes"]
            by_id.close()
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
        return 0
    for k, v in res.items():
        print(f"{k}: {v:,.2f}" if isinstance(v, float) else f"{k}: {v}")
    print("EXPLAIN ANALYZE of the box query (chairs, 6 x 6 m, 3 days):")
    for line in explain:
        print("    " + line)
    print(f"EXPLAIN ANALYZE of write_sweep's statement (one new sweep of {args.per_sweep}, rolled back):")
    for line in explain_write:
        print("    " + line)
    print(f"load average: {load_average()}")
    if "insert_postgis_baseline_obs_per_s" in res:
        target_row(
            f"PostGIS insert, per-sweep transactions ({args.per_sweep} obs, {args.n:,} obs)",
            res["insert_postgis_obs_per_s"],
            50_000,
            "obs/s",
            baseline=res["insert_postgis_baseline_obs_per_s"],
            baseline_name=f"today's path: text COPY row by row, schema 2 indexes, first {base_n:,} obs",
            higher_is_better=True,
        )
    target_row(
        f"PostGIS query, {args.n:,} observations (chairs, 6 x 6 m, 3 days), median",
        res["postgis_box_3days_median_ms"],
        5.0,
        "ms",
        baseline=res["sqlite_box_3days_median_ms"],
        baseline_name="SQLite in the same run",
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
