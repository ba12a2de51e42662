"""`hcviz process` end to end per sweep (issue 26): the overlapped path against the sequential one.

Simulates a small replica recording of complete 51-frame 640×480 sweeps into a temporary folder
(or takes ``--recording``), then runs ``hcviz process REC --out DIR`` from scratch (a fresh copy of
the recording, so a fresh store) in a new Python process for each mode, as a user runs it:
``sequential`` (today's path, ``overlap=False``: decode, perception and the store one after the
other, the viewpoints decoding the waypoints' sweeps again) and ``overlap`` (the default: the next
sweep decoded in a background thread while the current one is perceived). Prints the wall time
per sweep split into detector load, decode on the critical path (the sequential decode, or the
overlapped run's wait for a decoded sweep), perception, store and the rest (interpreter start,
imports, the recording's index, analysis, viewpoints, outputs), checks that both modes wrote the
same regions and the same stored rows, and prints the ``TARGET`` row.

    .venv/bin/python bench/bench_process.py                       # 4 sweeps, ≈ 2–4 min idle
    .venv/bin/python bench/bench_process.py --recording R.mcap --repeats 2 --profile
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from targetrow import load_average, target_row

from hcviz_testkit.comparisons import stored_rows

ROOT = Path(__file__).resolve().parent.parent
FIGURE = "`hcviz process` end to end per sweep (decode, perception, store)"
TARGET_S = 1.3


def child(mode: str, recording: str, out: str, result: str, profile: bool) -> None:
    """Run ``hcviz process`` here with the given mode; write its report's timings to ``result``."""
    started = time.perf_counter()
    import hcviz.workflows.process as process

    original = process.run_selection
    reports: list[Any] = []

    def run_selection(*args: Any, **kwargs: Any) -> Any:
        kwargs["overlap"] = mode == "overlap"
        run = original(*args, **kwargs)
        reports.append(run.report)
        return run

    process.run_selection = run_selection  # the CLI imports it at call time
    from hcviz.cli import main

    argv = ["process", recording, "--out", out]
    if profile:
        import cProfile
        import pstats

        prof = cProfile.Profile()
        rc = prof.runcall(main, argv)
        prof.dump_stats(result + ".prof")
        pstats.Stats(prof, stream=sys.stderr).sort_stats("cumulative").print_stats(25)
    else:
        rc = main(argv)
    (report,) = reports
    Path(result).write_text(
        json.dumps(
            {
                "rc": rc,
                "processed": report.processed,
                "timings": report.timings,
                "process_s": report.seconds,
                "in_process_s": time.perf_counter() - started,
            }
        )
    )


def simulate(folder: Path, sweeps: int) -> Path:
    """A replica recording of ``sweeps`` complete 51-frame 640×480 sweeps."""
    out = folder / "replica.mcap"
    cmd = [str(ROOT / ".venv/bin/hcviz"), "simulate", "--world", "replica", "--days", "1"]
    cmd += ["--max-sweeps", str(sweeps), "--out", str(out)]
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, cwd=ROOT)
    print(f"simulated {sweeps} sweeps in {time.perf_counter() - t0:.1f} s → {out}", flush=True)
    return out


def run_once(mode: str, source: Path, folder: Path, profile: bool) -> dict[str, Any]:
    """``hcviz process`` on a fresh copy of ``source`` in a new process; wall time and timings."""
    work = folder / f"{mode}-{time.monotonic_ns()}"
    work.mkdir()
    rec = work / source.name
    shutil.copy(source, rec)
    result = work / "result.json"
    cmd = [sys.executable, __file__, "--child", mode, str(rec), str(work / "out"), str(result)]
    if profile:
        cmd.append("--profile")
    t0 = time.perf_counter()
    done = subprocess.run(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    wall = time.perf_counter() - t0
    if done.returncode != 0:
        raise SystemExit(f"{mode}: exit {done.returncode}\n{done.stderr[-3000:]}")
    if profile:
        print(f"--- cProfile of the {mode} run (top lines, cumulative) ---")
        print("\n".join(line for line in done.stderr.splitlines() if "(" in line or "ncalls" in line)[-4000:])
    info = json.loads(result.read_text())
    info.update(wall=wall, mode=mode, regions=(work / "out" / "regions.geojson").read_bytes())
    info["rows"] = stored_rows(rec.with_suffix(".hcdb"))
    return info


def split(info: dict[str, Any]) -> dict[str, float]:
    """Per-sweep seconds of one run, by stage (decode: on the critical path)."""
    t, n = info["timings"], max(1, info["processed"])
    decode = t["decode_wait"] if info["mode"] == "overlap" else t["decode"]
    parts = {"detector": t["detector"], "decode": decode, "perception": t["perception"], "store": t["store"]}
    parts["rest"] = info["wall"] - sum(parts.values())
    out = {k: v / n for k, v in parts.items()}
    out["total"] = info["wall"] / n
    out["decode_all"] = t["decode"] / n
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--recording", type=Path, help="a recording to copy (default: simulate one)")
    ap.add_argument("--sweeps", type=int, default=4, help="sweeps to simulate (default 4)")
    ap.add_argument("--repeats", type=int, default=1, help="runs of each mode, alternating (default 1)")
    ap.add_argument("--profile", action="store_true", help="cProfile each run (slower; top lines printed)")
    ap.add_argument("--child", nargs=4, metavar=("MODE", "REC", "OUT", "RESULT"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        child(*args.child, profile=args.profile)
        return
    print(f"load average at the start: {load_average()}", flush=True)
    with tempfile.TemporaryDirectory(prefix="bench-process-") as tmp:
        folder = Path(tmp)
        source = args.recording if args.recording else simulate(folder, args.sweeps)
        runs: dict[str, list[dict[str, Any]]] = {"sequential": [], "overlap": []}
        for i in range(args.repeats):
            for mode in ("sequential", "overlap") if i % 2 == 0 else ("overlap", "sequential"):
                info = run_once(mode, source, folder, args.profile)
                runs[mode].append(info)
                s = split(info)
                print(
                    f"{mode:>10}: {info['processed']} sweeps, {info['wall']:.1f} s wall, {s['total']:.2f} s/sweep "
                    f"(load {load_average()})",
                    flush=True,
                )
    seq, ovl = runs["sequential"], runs["overlap"]
    same = all(r["regions"] == seq[0]["regions"] and r["rows"] == seq[0]["rows"] for r in seq + ovl)
    print(f"same regions.geojson bytes and stored observation rows in every run: {same}")
    print()
    print(
        "| mode | s/sweep | detector load | decode (critical path) | decode (all) | perception | store | rest |"
    )
    print("|---|---|---|---|---|---|---|---|")
    best: dict[str, dict[str, float]] = {}
    for mode, infos in runs.items():
        best[mode] = min((split(r) for r in infos), key=lambda s: s["total"])
        s = best[mode]
        print(
            f"| {mode} | {s['total']:.2f} | {s['detector']:.2f} | {s['decode']:.2f} | {s['decode_all']:.2f} | "
            f"{s['perception']:.2f} | {s['store']:.3f} | {s['rest']:.2f} |"
        )
    print("(seconds per sweep, best run of each mode; 'rest': interpreter start, imports, index, analysis,")
    print(
        " viewpoints, outputs; the overlapped decode runs in a thread, only its wait is on the critical path)"
    )
    for mode in runs:
        s, n = best[mode], max(1, min(r["processed"] for r in runs[mode]))
        fixed = (s["detector"] + s["rest"]) * n
        per_sweep = s["decode"] + s["perception"] + s["store"]
        print(
            f"{mode}: once per run {fixed:.1f} s (detector load and 'rest'), then {per_sweep:.2f} s per sweep; "
            f"a month of 720 sweeps projected: {(fixed + 720 * per_sweep) / 60:.1f} min"
        )
    print(
        "('rest' also holds the analysis and viewpoints, which grow with the sweeps: the projection is a floor)"
    )
    print(f"load average at the end: {load_average()}")
    target_row(
        FIGURE,
        best["overlap"]["total"],
        TARGET_S,
        "s",
        baseline=best["sequential"]["total"],
        baseline_name="sequential path",
    )
    if not same:
        raise SystemExit("the overlapped runs stored other rows than the sequential path")


if __name__ == "__main__":
    main()
