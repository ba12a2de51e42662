"""Benchmark: the tuner's cost (`hcviz tune`), trials per second on a month of replica-like observations.

Run: .venv/bin/python bench/bench_tune.py [--trials N] [--sweeps 720]
The month is hcviz_testkit.reasoning_month.synthetic_month() (720 sweeps of a paper-like office:
15 tables + a safebox, 17 chairs) written into a real SQLite store (hcviz_testkit.app_fixtures
.prefill_store); the reference regions are its regions with τp = 0.6 and ε = 0.5 (so the
defaults are not already the answer). Prints the first analysis (query, verification, density:
once per recording), the median and 90th-percentile scoring time of a trial (the cached reasoning
stages re-run), and the whole search's trials per second (optuna's TPE sampling included).
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from hcviz.analysis.tuning import SPACE, Case, fit, params_with, score_params
from hcviz.memory import SQLiteStore
from hcviz.params import Params
from hcviz.workflows.process import analyse
from hcviz_testkit.app_fixtures import month_index, prefill_store
from hcviz_testkit.reasoning_month import synthetic_month


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--trials", type=int, default=200)
    ap.add_argument("--sweeps", type=int, default=720)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        rec = Path(tmp) / "month.mcap"  # only its store is written: the tuner reads nothing else
        batch = synthetic_month(sweeps=args.sweeps)
        index = month_index(batch, args.sweeps)
        t = time.perf_counter()
        prefill_store(rec, batch, index, range(args.sweeps))
        print(
            f"store: {len(batch)} observations of {args.sweeps} sweeps written in {time.perf_counter() - t:.1f} s"
        )
        store = SQLiteStore.beside(rec)
        try:
            p = Params()
            good = dataclasses.replace(
                p, reasoning=dataclasses.replace(p.reasoning, tau_p=0.6, dbscan_eps=0.5)
            )
            ids = list(range(args.sweeps))
            ref = [r.polygon for r in analyse(store, good, sweep_ids=ids).reasoning.regions]
            case = Case("month", store, ids, ref)
            t = time.perf_counter()
            before = score_params([case], p)
            print(
                f"first analysis (query, verification, density, reasoning): {(time.perf_counter() - t) * 1e3:.0f} ms"
            )
            rng = np.random.default_rng(args.seed)
            cpu_ms = []
            for _ in range(50):  # random points of the space: CPU time of a trial's scoring alone
                values = {
                    d.key: rng.choice(d.choices)
                    if d.kind == "choice"
                    else (
                        int(rng.integers(d.low, d.high + 1))
                        if d.kind == "int"
                        else float(rng.uniform(d.low, d.high))
                    )
                    for d in SPACE
                }
                c = time.process_time()
                score_params([case], params_with(p, values))
                cpu_ms.append((time.process_time() - c) * 1e3)
            print(
                f"trial scoring CPU (50 random points): median {np.median(cpu_ms):.1f} ms, max {max(cpu_ms):.1f} ms"
            )
            t, c = time.perf_counter(), time.process_time()
            result = fit([case], trials=args.trials, seed=args.seed)
            wall, cpu = time.perf_counter() - t, time.process_time() - c
        finally:
            store.close()
    ts = np.asarray(result.trial_seconds) * 1e3
    print(
        f"references: {len(ref)}; defaults mean IoU {before.mean_iou:.3f}, fitted {result.score.mean_iou:.3f}"
    )
    print(
        f"trial scoring: median {np.median(ts):.1f} ms, p90 {np.percentile(ts, 90):.1f} ms, max {ts.max():.1f} ms "
        f"(the reasoning stages: tables, chairs, regions, score)"
    )
    print(
        f"search: {result.trials} trials in {wall:.1f} s wall ({cpu:.1f} s CPU): "
        f"{result.trials / wall:.1f} trials/s wall, {result.trials / cpu:.1f} trials/s CPU (TPE sampling included)"
    )
    print(f"machine: {os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
