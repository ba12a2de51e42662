"""Benchmark and figure: where to watch each region from, on a replica recording.

Run: .venv/bin/python bench/bench_viewpoints.py [REC] [--repeats 5] [--figure docs/results/replica_viewpoints.png]

REC (default ``recordings/replica-1d.mcap``; make it with ``hcviz simulate --world replica --days 1
--out recordings/replica-1d.mcap``) is processed as ``hcviz process`` does (cached in REC's store),
then :func:`hcviz.analysis.viewpoints.compute_viewpoints` is timed (median of ``--repeats``, after
one warm-up that pays Open3D's import) on

* the final regions of the whole recording (the replica's day gives 16 regions, as many as the
  paper's month), seeing over the tracked tables, and
* the truth file's reference regions (the 14 an annotator drew), seeing over the true tables,

with the waypoints read from the recording (one sweep per waypoint, timed apart). ``--figure``
draws the map, the reachable free space, the regions, each region's best viewpoints, the greedy
cover, and for one region the score of every candidate pose (how much of it one view sees from
there), to a PNG.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

from hcviz.analysis.viewpoints import ViewpointResult, compute_viewpoints, viewpoints_for_reasoning
from hcviz.params import Params
from hcviz.recording.open import open_recording
from hcviz.workflows.process import run_selection
from hcviz.workflows.viewpoints import waypoint_positions

DEFAULT_REC = Path("recordings/replica-1d.mcap")


def timed(fn, repeats: int) -> tuple[object, float, float]:
    """(result, median wall s, median cpu s) of ``repeats`` calls after one warm-up."""
    fn()
    wall, cpu = [], []
    out = None
    for _ in range(repeats):
        t, c = time.perf_counter(), time.process_time()
        out = fn()
        wall.append(time.perf_counter() - t)
        cpu.append(time.process_time() - c)
    return out, float(np.median(wall)), float(np.median(cpu))


def describe(name: str, res: ViewpointResult, wall: float, cpu: float) -> None:
    best = [r.best[0].visible_fraction for r in res.regions if r.best]
    print(
        f"{name}: {len(res.regions)} regions, {len(res.candidates)} candidate positions, {res.rays} rays; "
        f"{wall:.2f} s wall, {cpu:.2f} s cpu (median); best single view sees "
        f"{100 * np.median(best):.0f}% of a region (median; min {100 * min(best):.0f}%); "
        f"greedy cover {len(res.cover)} poses, least covered region "
        f"{100 * min(res.covered_fraction.values()):.0f}%"
    )
    for n in res.notes:
        print(f"  note: {n}")


def figure(path: Path, occ, res: ViewpointResult, regions, robot: np.ndarray, focus: int) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Polygon as MplPolygon
    from matplotlib.patches import Wedge

    data = np.asarray(occ.data)
    rows, cols = data.shape
    x0, y0 = occ.origin_xy
    extent = (x0, x0 + cols * occ.resolution, y0, y0 + rows * occ.resolution)
    base = np.full(data.shape + (3,), 0.82)
    base[data == 0] = 0.97
    base[data >= 50] = 0.2
    hfov = float(res.params.hfov_deg)
    fig, axes = plt.subplots(1, 2, figsize=(16, 5.6), constrained_layout=True)
    for ax in axes:
        ax.imshow(base, origin="lower", extent=extent, interpolation="nearest")
        ax.set_aspect("equal")
        ax.set_xlim(extent[0], extent[1])
        ax.set_ylim(extent[2], extent[3])
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
    ax = axes[0]
    reach = np.zeros(data.shape + (4,))
    reach[res.reachable] = (0.3, 0.75, 0.3, 0.18)
    ax.imshow(reach, origin="lower", extent=extent, interpolation="nearest")
    for rid, poly in regions:
        ax.add_patch(
            MplPolygon(np.asarray(poly.exterior.coords), closed=True, fc=(0, 0.78, 0.86, 0.35), ec="c")
        )
        c = poly.representative_point()
        ax.text(c.x, c.y, str(rid), fontsize=7, ha="center", va="center")
    for r in res.regions:
        for v in r.best:
            ax.arrow(
                v.x, v.y, 0.45 * math.cos(v.yaw), 0.45 * math.sin(v.yaw), width=0.03, color="green", alpha=0.8
            )
    for i, c in enumerate(res.cover, 1):
        deg = math.degrees(c.yaw)
        ax.add_patch(
            Wedge((c.x, c.y), 1.6, deg - hfov / 2, deg + hfov / 2, fc=(1, 0.2, 0.6, 0.18), ec=(1, 0.2, 0.6))
        )
        ax.plot(c.x, c.y, "o", color=(1, 0.2, 0.6), ms=5)
        ax.text(c.x, c.y - 0.35, str(i), color=(0.7, 0, 0.35), fontsize=8, ha="center", weight="bold")
    ax.plot(robot[:, 0], robot[:, 1], "s", color=(0.2, 0.2, 0.9), ms=5, label="waypoints")
    ax.set_title(
        f"{len(res.regions)} regions: best viewpoints (green arrows), greedy cover of {len(res.cover)} poses "
        f"(magenta, {hfov:g}° views, numbered)",
        fontsize=9,
    )
    ax.legend(loc="lower right", fontsize=7)
    ax = axes[1]
    r = res.regions[focus]
    score = np.full(len(res.candidates), np.nan)
    score[:] = r.candidate_scores
    sc = ax.scatter(
        res.candidates[:, 0], res.candidates[:, 1], c=score, s=7, cmap="viridis", vmin=0, vmax=1, marker="s"
    )
    fig.colorbar(sc, ax=ax, shrink=0.8, label="fraction of the region one view sees")
    rid, poly = regions[focus]
    ax.add_patch(MplPolygon(np.asarray(poly.exterior.coords), closed=True, fc="none", ec="r", lw=1.5))
    for v in r.best:
        ax.arrow(v.x, v.y, 0.45 * math.cos(v.yaw), 0.45 * math.sin(v.yaw), width=0.04, color="red")
    ax.set_title(f"region {rid}: score of every candidate pose (walls block, tables do not)", fontsize=9)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    print(f"figure → {path}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("recording", nargs="?", type=Path, default=DEFAULT_REC)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--figure", type=Path, default=None)
    ap.add_argument(
        "--focus", type=int, default=None, help="region index of the score panel (default: most blocked)"
    )
    args = ap.parse_args()
    if not args.recording.exists():
        print(
            f"skipped: no {args.recording}; make it with `hcviz simulate --world replica --days 1 "
            f"--out {args.recording}`"
        )
        return
    print(f"machine: {os.cpu_count()} cores, load average {os.getloadavg()[0]:.1f}")
    params = Params()
    run = run_selection(args.recording, params, progress=False)
    reader = open_recording(args.recording)
    occ = reader.read_map()
    if occ is None:
        sys.exit(f"{args.recording}: no /map")
    t = time.perf_counter()
    wps = waypoint_positions(reader, reader.sweep_index())
    print(f"waypoints: {len(wps)} read in {time.perf_counter() - t:.2f} s (one sweep each)")
    robot = np.array(list(wps.values()))
    reasoning = run.analysis.reasoning
    res, wall, cpu = timed(
        lambda: viewpoints_for_reasoning(occ, reasoning, params.viewpoints, robot_xy=robot), args.repeats
    )
    describe(f"final regions of {len(run.sweep_ids)} sweeps", res, wall, cpu)  # type: ignore[arg-type]
    truth_path = args.recording.with_suffix(".truth.json")
    if truth_path.exists():
        from shapely.geometry import Polygon

        from hcviz.workflows.evaluate import load_truth

        truth = load_truth(truth_path)
        refs = [(str(r["id"]), Polygon(r["polygon"])) for r in truth["reference_regions"]]
        tables = [Polygon(t["polygon"]) for t in truth["tables"]]
        ref_res, w2, c2 = timed(
            lambda: compute_viewpoints(occ, refs, params.viewpoints, robot_xy=robot, see_through=tables),
            args.repeats,
        )
        describe("truth reference regions", ref_res, w2, c2)  # type: ignore[arg-type]
    if args.figure is not None:
        regions = [(str(r.id), r.polygon) for r in reasoning.regions]
        vp: ViewpointResult = res  # type: ignore[assignment]
        focus = args.focus
        if focus is None:  # the region with the most candidates in range that see nothing of it
            blocked = [
                int(
                    (
                        (vr.candidate_scores == 0) & (np.hypot(*(vp.candidates - vr.samples.mean(0)).T) < 4)
                    ).sum()
                )
                for vr in vp.regions
            ]
            focus = int(np.argmax(blocked))
        figure(args.figure, occ, vp, regions, robot, focus)


if __name__ == "__main__":
    main()
