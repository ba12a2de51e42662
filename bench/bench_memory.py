"""Memory store benchmark: bulk insert rate and (kind + box + time window) query latency.

    .venv/bin/python bench/bench_memory.py            # 1 M observations, ~1-2 minutes
    .venv/bin/python bench/bench_memory.py --n 200000 # quicker

Prints: insert rate with one transaction per sweep of ~80 observations (4-8-point polygons) and
with big sweeps (5000 observations per transaction); the median / p95 latency of a query
"chairs in a room-sized box (6 m x 6 m) over 3 days of a 30-day month" on N observations, against
two baselines run on the same data in the same process: the same SQL with the R*Tree bypassed
(``observations NOT INDEXED``, a full scan on the plain columns) and a numpy scan over the whole
table already in memory (no I/O at all).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
from targetrow import load_average, target_row

from hcviz.memory import SQLiteStore
from hcviz_testkit.memory_data import DAY, FLOOR, T0, synthetic_sweep


def _insert(
    store: SQLiteStore, n: int, per_sweep: int, first_id: int = 0, chunk: int = 200
) -> dict[str, float]:
    """Write n observations in sweeps of per_sweep; time only the write_sweep calls.

    Returns rates (obs/s): overall wall clock, overall CPU time of this process, and the best
    chunk's wall clock (what an unloaded machine gives when other processes share the CPU).
    """
    n_sweeps = max(1, n // per_sweep)
    wall = cpu = 0.0
    rows = 0
    best = 0.0
    for c0 in range(0, n_sweeps, chunk):  # generate a chunk, then time its writes only
        batch = [
            synthetic_sweep(first_id + i, per_sweep, n_sweeps=n_sweeps, days=30.0, seed=1)
            for i in range(c0, min(n_sweeps, c0 + chunk))
        ]
        k = sum(len(b[1]) for b in batch)
        t, c = time.perf_counter(), time.process_time()
        for rec, obs, cells in batch:
            store.write_sweep(rec, obs, cells)
        dt = time.perf_counter() - t
        wall += dt
        cpu += time.process_time() - c
        rows += k
        best = max(best, k / dt)
    return {"wall": rows / wall, "cpu": rows / cpu, "best_chunk": best}


def _queries(n_q: int, seed: int = 7) -> list[tuple[tuple[float, float, float, float], float, float]]:
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n_q):
        x0 = rng.uniform(FLOOR[0], FLOOR[2] - 6.0)
        y0 = rng.uniform(FLOOR[1], FLOOR[3] - 6.0)
        t0 = T0 + rng.uniform(0, 27) * DAY
        out.append(((x0, y0, x0 + 6.0, y0 + 6.0), t0, t0 + 3 * DAY))
    return out


def _timeit(fn, reps: list) -> tuple[float, float, float, list[int]]:
    """Median and p95 wall clock (ms), median CPU time (ms), result sizes."""
    times, cpus, sizes = [], [], []
    for args in reps:
        t, c = time.perf_counter(), time.process_time()
        r = fn(*args)
        times.append(time.perf_counter() - t)
        cpus.append(time.process_time() - c)
        sizes.append(r)
    times.sort()
    return (
        statistics.median(times) * 1e3,
        times[int(0.95 * (len(times) - 1))] * 1e3,
        statistics.median(cpus) * 1e3,
        sizes,
    )


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=1_000_000, help="observations in the query store")
    ap.add_argument("--per-sweep", type=int, default=80)
    ap.add_argument("--big", type=int, default=5000, help="observations per sweep in the big-batch run")
    ap.add_argument("--big-n", type=int, default=200_000)
    ap.add_argument("--queries", type=int, default=200)
    ap.add_argument("--tile", type=float, default=None, help="index tile (m); default: the store's")
    ap.add_argument("--dir", type=Path, default=None, help="where to put the stores (default: a temp dir)")
    ap.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    args = ap.parse_args(argv)
    tmp = tempfile.TemporaryDirectory() if args.dir is None else None
    d = Path(tmp.name) if tmp else args.dir
    d.mkdir(parents=True, exist_ok=True)
    kw = {} if args.tile is None else {"index_tile": args.tile}
    res: dict[str, float | int] = {"n": args.n}

    # --- big batches
    p_big = d / "big.hcdb"
    for suffix in ("", "-wal", "-shm"):
        Path(f"{p_big}{suffix}").unlink(missing_ok=True)
    with SQLiteStore(p_big, **kw) as s:
        r = _insert(s, args.big_n, args.big, chunk=5)
    res.update({f"insert_big_{k}_obs_per_s": v for k, v in r.items()})
    res["insert_big_per_sweep"] = args.big

    # --- per-sweep batches, building the query store
    p = d / "month.hcdb"
    for suffix in ("", "-wal", "-shm"):
        Path(f"{p}{suffix}").unlink(missing_ok=True)
    with SQLiteStore(p, **kw) as s:
        r = _insert(s, args.n, args.per_sweep)
    res.update({f"insert_sweep_{k}_obs_per_s": v for k, v in r.items()})
    res["insert_per_sweep"] = args.per_sweep
    res["file_mb"] = p.stat().st_size / 1e6

    # --- queries
    qs = _queries(args.queries)
    t = time.perf_counter()
    store = SQLiteStore(p, readonly=True)
    res["open_ms"] = (time.perf_counter() - t) * 1e3
    store.query("chair", bbox=qs[0][0], t0=qs[0][1], t1=qs[0][2])  # warm the page cache

    def q_index(box, t0, t1):
        return len(store.query("chair", bbox=box, t0=t0, t1=t1))

    med, p95, cpu, sizes = _timeit(q_index, qs)
    res.update(
        query_median_ms=med, query_p95_ms=p95, query_median_cpu_ms=cpu, query_mean_rows=float(np.mean(sizes))
    )

    conn = store._c()
    kid = store._kind_ids["chair"]
    # the same query (same output columns, same exact conditions) with the R*Tree bypassed
    sql = (
        "SELECT o.rec, o.poly FROM observations o NOT INDEXED WHERE o.kind_id = ? AND o.maxx >= ? "
        "AND o.minx <= ? AND o.maxy >= ? AND o.miny <= ? AND o.t >= ? AND o.t <= ?"
    )

    def q_scan(box, t0, t1):
        return len(conn.execute(sql, (kid, box[0], box[2], box[1], box[3], t0, t1)).fetchall())

    med_s, _, cpu_s, sizes_s = _timeit(q_scan, qs[: max(5, args.queries // 20)])
    res["baseline_sql_scan_median_ms"] = med_s
    res["baseline_sql_scan_median_cpu_ms"] = cpu_s

    cols = conn.execute("SELECT kind_id, t, minx, miny, maxx, maxy FROM observations").fetchall()
    k, tt, x0, y0, x1, y1 = (np.array(c) for c in zip(*cols))
    del cols

    def q_numpy(box, t0, t1):
        m = (
            (k == kid)
            & (tt >= t0)
            & (tt <= t1)
            & (x1 >= box[0])
            & (x0 <= box[2])
            & (y1 >= box[1])
            & (y0 <= box[3])
        )
        return int(np.count_nonzero(m))

    med_n, _, cpu_n, sizes_n = _timeit(q_numpy, qs)
    res["baseline_numpy_scan_median_ms"] = med_n
    res["baseline_numpy_scan_median_cpu_ms"] = cpu_n
    res["speedup_vs_sql_scan"] = med_s / med
    res["speedup_vs_numpy_scan"] = med_n / med
    # the index candidates hold the bbox matches; the exact footprint test may drop a few
    assert all(a <= b for a, b in zip(sizes, sizes_n)), "indexed query returned rows the scan did not"
    assert sizes_s == sizes_n[: len(sizes_s)], "the two baselines disagree"
    t = time.perf_counter()
    store.count("chair")
    res["count_ms"] = (time.perf_counter() - t) * 1e3
    t = time.perf_counter()
    cells, _ = store.coverage()
    res["coverage_all_ms"] = (time.perf_counter() - t) * 1e3
    store.close()
    if tmp:
        tmp.cleanup()
    if args.json:
        print(json.dumps(res))
    else:
        for key, label in (
            ("sweep", f"{args.per_sweep} obs per sweep-transaction"),
            ("big", f"{args.big} obs per sweep-transaction"),
        ):
            print(
                f"bulk insert, {label}: {res[f'insert_{key}_wall_obs_per_s']:,.0f} obs/s wall "
                f"({res[f'insert_{key}_cpu_obs_per_s']:,.0f} obs/s of CPU time; "
                f"best chunk {res[f'insert_{key}_best_chunk_obs_per_s']:,.0f} obs/s)"
            )
        print(
            f"store: {args.n:,} observations, {res['file_mb']:.0f} MB, opened (quick_check) in {res['open_ms']:.0f} ms"
        )
        print(
            f"query chair + 6x6 m box + 3 days: median {med:.2f} ms (p95 {p95:.2f} ms, CPU median {cpu:.2f} ms), "
            f"{res['query_mean_rows']:.0f} rows on average"
        )
        print(
            f"baseline SQL scan (NOT INDEXED, same output): median {med_s:.1f} ms (CPU {cpu_s:.1f}) -> "
            f"index is {res['speedup_vs_sql_scan']:.0f}x faster"
        )
        print(
            f"baseline numpy scan (columns already in memory, bbox count only, no fetch): median {med_n:.2f} ms "
            f"(CPU {cpu_n:.2f}) -> index is {res['speedup_vs_numpy_scan']:.1f}x faster"
        )
        print(
            f"count(chair) {res['count_ms']:.1f} ms; coverage of all sweeps {res['coverage_all_ms']:.0f} ms "
            f"({len(cells)} cells)"
        )
        print(f"load average during the run: {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs")
        target_row(
            f"SQLite memory insert, per-sweep transactions ({args.per_sweep} obs), wall",
            res["insert_sweep_wall_obs_per_s"],
            100_000,
            "obs/s",
            higher_is_better=True,
        )
        target_row(
            f"SQLite memory query, {args.n:,} observations (chairs, 6 x 6 m, 3 days), median",
            med,
            2.0,
            "ms",
            baseline=med_s,
            baseline_name="the same SQL with the R*Tree bypassed (NOT INDEXED)",
        )
        print(f"load average: {load_average()}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
