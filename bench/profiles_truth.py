"""Occupancy profiles against the simulator's truth, with a figure of three replica regions.

    PYTHONPATH=. .venv/bin/python bench/profiles_truth.py RECORDING.mcap [--figure docs/results/profiles.png]

Runs what ``hcviz evaluate`` runs (cached perception; the profiles of the final regions matched
one-to-one to the truth's reference regions) and prints the mean absolute error of

* the observed presence per (weekday, hour) against the truth at every sweep of the recording
  (``people_per_sweep``: someone truly inside the reference region at the sweep's time, seen or not),
  over the bins the robot observed;
* the periodic model, over the same bins and over every bin of the truth;
* the periodic model against the schedules themselves (``hcviz.sim.dynamics.scene_at`` every
  10 minutes of the recording's days, the replica only): the occupancy a robot never sees.

The figure shows, for three matched regions (a desk, the meeting table and a kitchen region when
matched), presence by hour of day over all days: observed (bars, with the unobserved hours marked),
the model, and the truth at the sweeps and from the schedules.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
from shapely.geometry import Polygon

from hcviz.analysis.profiles import occupancy_grid, presence_of, profile_error
from hcviz.params import Params
from hcviz.workflows.evaluate import evaluate_recording, load_truth, true_occupancy

PREFERRED = ("ref_o1_desk", "ref_meeting", "ref_kitchen")
"""The figure's regions: the first matched reference whose id starts with each prefix."""


def schedule_truth(
    truth: dict, polygons: list[Polygon], step_s: float = 600.0
) -> tuple[np.ndarray, np.ndarray]:
    """(times, present (T, R)) from the replica's schedules every ``step_s`` over the recording's days."""
    from hcviz.analysis.profiles import true_presence
    from hcviz.sim.dynamics import scene_at
    from hcviz.sim.replica import replica_world

    world = replica_world()
    seed = int(truth.get("seed", truth.get("world", {}).get("seed", 0)) or 0)
    starts = [float(s["start_t"]) for s in truth["sweeps"]]
    t0 = np.floor(min(starts) / 86400.0) * 86400.0
    t1 = np.ceil(max(starts) / 86400.0) * 86400.0
    times = np.arange(t0, t1, step_s) + step_s / 2
    xy = [
        np.array([[p.x, p.y] for p in scene_at(world, float(t), seed).people]).reshape(-1, 2) for t in times
    ]
    return times, true_presence(polygons, xy)


def components_error(run, matches, st: np.ndarray, sp: np.ndarray, k: int) -> dict:
    """The model refitted with ``k`` components for every matched region, against the schedules:
    pooled MAE over all bins and the mean number of components used."""
    from hcviz.analysis.profiles import fit_periodic

    errs, used = [], []
    for g, r, _ in matches:
        prof = run.profiles.regions[g]
        model = fit_periodic(prof.times, prof.present, k, prof.model.utc_offset_h)
        used.append(len(model.periods_h))
        refit = type(prof)(**{**prof.__dict__, "model": model})
        errs.append(profile_error(refit, st, sp[:, r]))
    n = sum(e["truth_bins"] for e in errs)
    mae = sum((e["mae_model_all"] or 0.0) * e["truth_bins"] for e in errs) / n if n else None
    return {"mae": None if mae is None else round(mae, 4), "mean_components": round(float(np.mean(used)), 2)}


def hourly(times: np.ndarray, present: np.ndarray) -> np.ndarray:
    o, p = occupancy_grid(times, present)
    return presence_of(o.sum(axis=0), p.sum(axis=0))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("recording", type=Path)
    ap.add_argument("--figure", type=Path, default=None)
    ap.add_argument("--json", action="store_true")
    ap.add_argument(
        "--components",
        default="",
        help="comma-separated numbers of components (-1: cross-validated) to score against the schedules",
    )
    args = ap.parse_args(argv)
    truth = load_truth(args.recording.with_suffix(".truth.json"))
    ev = evaluate_recording(args.recording, Params(), progress=False)
    numbers, run = ev.numbers["profiles"], ev.run
    refs = truth["reference_regions"]
    polygons = [Polygon(r["polygon"]) for r in refs]
    matches = run.analysis.score.matches
    sched = None
    if truth.get("world", {}).get("name") == "replica":
        st, sp = schedule_truth(truth, polygons)
        errs = [profile_error(run.profiles.regions[g], st, sp[:, r]) for g, r, _ in matches]
        n = sum(e["truth_bins"] for e in errs)
        numbers["mae_model_schedules"] = (
            round(sum((e["mae_model_all"] or 0.0) * e["truth_bins"] for e in errs) / n, 4) if n else None
        )
        sched = (st, sp)
        for k in [int(c) for c in args.components.split(",") if c.strip()]:
            numbers[f"mae_model_schedules_k{k}"] = components_error(run, matches, st, sp, k)
    from hcviz.analysis.profiles import region_profiles
    from hcviz.workflows.process import store_for

    store = store_for(args.recording, readonly=True)
    try:
        t = time.perf_counter()
        region_profiles(store, run.analysis, run.params.profiles)
        numbers["profiles_seconds"] = round(time.perf_counter() - t, 3)
    finally:
        store.close()
    out = {k: v for k, v in numbers.items() if k != "per_region"}
    if args.json:
        print(json.dumps(numbers, indent=2))
    else:
        print(f"{args.recording}: {len(run.sweep_ids)} sweeps, {out['regions_compared']} regions compared")
        for k, v in out.items():
            print(f"  {k}: {v}")
        for r in numbers["per_region"]:
            print(
                f"  region {r['region_id']} ~ {r['reference']} (IoU {r['iou']:.2f}): "
                f"{r['observed_bins']} observed bins, MAE observed {r['mae_observed']}, model {r['mae_model_all']}"
            )
    if args.figure is not None:
        figure(args.figure, run, truth, refs, matches, sched)
        print(f"figure: {args.figure}")
    return 0


def figure(path: Path, run, truth: dict, refs: list[dict], matches, sched) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    by_ref = {refs[r]["id"]: (g, r) for g, r, _ in matches}
    chosen = []
    for prefix in PREFERRED:
        hit = next((k for k in sorted(by_ref) if k.startswith(prefix)), None)
        if hit is not None:
            chosen.append(hit)
    chosen += [k for k in sorted(by_ref) if k not in chosen][: max(0, 3 - len(chosen))]
    times, present = true_occupancy(truth, [Polygon(r["polygon"]) for r in refs])
    fig, axes = plt.subplots(1, len(chosen), figsize=(4.2 * len(chosen), 3.4), sharey=True, squeeze=False)
    hours = np.arange(24)
    for ax, ref_id in zip(axes[0], chosen):
        g, r = by_ref[ref_id]
        prof = run.profiles.regions[g]
        o, p, pres = prof.by_hour
        known = o > 0
        ax.bar(hours[known], pres[known], color="#9ecae1", label="observed presence")
        ax.plot(hours[known], pres[known], "s", ms=4, color="#3182bd", zorder=5)
        ax.plot(hours[~known], np.full((~known).sum(), -0.04), "x", color="#888888", label="not observed")
        ax.plot(hours, prof.model_by_hour(), color="#d62728", lw=2, label="model")
        ax.plot(hours, hourly(times, present[:, r]), "o--", ms=3, color="#222222", label="truth at sweeps")
        if sched is not None:
            st, sp = sched
            ax.plot(hours, hourly(st, sp[:, r]), color="#2ca02c", lw=1.2, label="truth (schedules)")
        ax.set_title(f"{ref_id} (region {prof.region_id}, {int(o.sum())} sweeps)", fontsize=9)
        ax.set_xlabel("hour of day (UTC)")
        ax.set_xticks(range(0, 24, 3))
        ax.set_ylim(-0.08, 1.05)
    axes[0][0].set_ylabel("presence")
    axes[0][-1].legend(fontsize=7, loc="upper right")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    raise SystemExit(main())
