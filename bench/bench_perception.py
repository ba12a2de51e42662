"""Perception benchmark: detector ms/frame, one 51-frame 640x480 sweep through the whole perception,
and the plain Open3D multi-plane RANSAC on the full-resolution fused cloud (same run, same sweep),
with the tables each finds compared.

    .venv/bin/python bench/bench_perception.py [--world replica] [--baseline-stride 1] [--repeats 3]

The sweep is rendered by the office simulator from a waypoint of the world at a working hour
(complete pattern, 51 frames, robot head as in ``hcviz.sim.simulate``). Prints its figures.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import torch


def build_sweep(world_spec: str, waypoint_index: int, seed: int):
    from hcviz.geometry import CameraIntrinsics
    from hcviz.recording.types import Frame, Sweep
    from hcviz.sim.dynamics import scene_at
    from hcviz.sim.patrol import PAN_TILT_PATTERNS, start_epoch
    from hcviz.sim.render import OfficeRenderer
    from hcviz.sim.simulate import RobotModel, planar_pose
    from hcviz.sim.worldfile import load_world

    world = load_world(world_spec)
    wp = world.waypoints[waypoint_index % len(world.waypoints)]
    t0 = start_epoch("2026-03-03") + 10.5 * 3600
    intr = CameraIntrinsics.xtion()
    r = OfficeRenderer(world, intr, seed=seed)
    r.set_state(scene_at(world, t0, seed))
    robot = RobotModel()
    base = planar_pose(wp.x, wp.y, 0.3)
    frames = []
    for i, (pan, tilt) in enumerate(PAN_TILT_PATTERNS["complete"]):
        T = base @ robot.T_base_camera(pan, tilt)
        res = r.render(T, rng=np.random.default_rng([seed, i]))
        frames.append(Frame(int((t0 + 1.2 * i) * 1e9), res.color, res.depth, intr, T, i))
    return world, wp, Sweep(1, wp.id, int(t0 * 1e9), int((t0 + 61.2) * 1e9), frames)


def tables_of(obs, rules):
    from hcviz.perception.tabletops import apply_table_rules

    return apply_table_rules(obs, rules)


def match(a, b):
    """Pairs (i, j): centroid of one inside the other's polygon (the reasoning's merge rule)."""
    from shapely.geometry import Point, Polygon

    pairs = []
    for i, o in enumerate(a):
        pa = Polygon(o.polygon)
        for j, q in enumerate(b):
            pb = Polygon(q.polygon)
            if pa.contains(Point(q.x, q.y)) or pb.contains(Point(o.x, o.y)):
                pairs.append((i, j, pa.intersection(pb).area / max(pa.union(pb).area, 1e-9)))
    return pairs


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--world", default="replica")
    ap.add_argument("--waypoint", type=int, default=2)
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument(
        "--baseline-stride",
        type=int,
        default=1,
        help="pixel stride of the baseline's cloud (1 = full resolution)",
    )
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)

    from hcviz.params import PerceptionParams, TableRules
    from hcviz.perception.detector.infer import CenterNetDetector, DetectorError, load_default_detector
    from hcviz.perception.detector.model import CenterNetSmall, n_parameters
    from hcviz.perception.fusion import fuse_frames
    from hcviz.perception.sweep import SweepPerception
    from hcviz.perception.tabletops import pieces_to_observations, plain_multiplane_ransac

    params = PerceptionParams()
    t = time.perf_counter()
    world, wp, sweep = build_sweep(args.world, args.waypoint, args.seed)
    print(
        f"sweep: {args.world} waypoint {wp.id}, {len(sweep.frames)} frames 640x480 (rendered in {time.perf_counter() - t:.1f} s)"
    )

    try:
        det = load_default_detector(batch_size=params.detector_batch)
        which = "shipped weights"
    except DetectorError as exc:
        det = CenterNetDetector(CenterNetSmall(), batch_size=params.detector_batch)
        which = f"UNTRAINED model ({exc})"
    print(
        f"detector: {which}, {n_parameters(det.model) / 1e6:.2f} M parameters, batch {params.detector_batch}"
    )
    imgs = [f.color for f in sweep.frames]
    det.detect_batch(imgs[: params.detector_batch])  # warm-up
    ms = []
    for _ in range(args.repeats):
        t = time.perf_counter()
        det.detect_batch(imgs)
        ms.append((time.perf_counter() - t) / len(imgs) * 1e3)
    print(
        f"detector: {statistics.median(ms):.1f} ms/frame (median of {args.repeats}, {args.threads} threads; target <= 30)"
    )

    perc = SweepPerception(params, det)
    perc.process(sweep)  # warm-up (caches)
    runs = []
    for _ in range(args.repeats):
        res = perc.process(sweep)
        runs.append(res.timings)
    tot = statistics.median(r["total"] for r in runs)
    keys = ("tabletops_fuse", "tabletops_voxel", "tabletops_planes", "tabletops", "detector", "lifting")
    print(
        f"whole perception, 51-frame sweep: {tot:.2f} s (median of {args.repeats}; target <= 2.5) — "
        + ", ".join(f"{k} {statistics.median(r[k] for r in runs):.3f}" for k in keys)
    )
    kinds = {k: sum(1 for o in res.observations if o.kind == k) for k in ("tabletop", "chair", "person")}
    print(f"  observations: {kinds}; warnings: {len(res.warnings)}")
    rules = TableRules()
    ours = tables_of([o for o in res.observations if o.kind == "tabletop"], rules)
    t_ours = statistics.median(r["tabletops"] for r in runs)

    t = time.perf_counter()
    raw = fuse_frames(sweep.frames, args.baseline_stride, params.max_range)
    t_fuse = time.perf_counter() - t
    t = time.perf_counter()
    base_pieces = plain_multiplane_ransac(raw, params)
    t_base = time.perf_counter() - t
    base = tables_of(pieces_to_observations(base_pieces, 1, wp.id, sweep.t), rules)
    print(
        f"baseline: plain Open3D multi-plane RANSAC (max_planes={params.max_planes}, {params.ransac_iterations} "
        f"iterations) on the full-resolution fused cloud ({len(raw) / 1e6:.2f} M points, stride "
        f"{args.baseline_stride}): {t_base:.2f} s (+ {t_fuse:.2f} s fusing) vs ours {t_ours:.2f} s "
        f"(x{(t_base + t_fuse) / max(t_ours, 1e-9):.0f})"
    )
    pairs = match(ours, base)
    mo = {i for i, _, _ in pairs}
    mb = {j for _, j, _ in pairs}
    iou = f", mean IoU {np.mean([p[2] for p in pairs]):.2f}" if pairs else ""
    print(
        f"tables (rules applied): ours {len(ours)}, baseline {len(base)}, matched {len(mo)} / {len(mb)}{iou}"
    )
    for i, o in enumerate(ours):
        print(f"  ours  {'=' if i in mo else '+'} ({o.x:6.2f}, {o.y:6.2f}) z={o.z:.2f} area={o.area:.2f}")
    for j, o in enumerate(base):
        if j not in mb:
            print(f"  base  + ({o.x:6.2f}, {o.y:6.2f}) z={o.z:.2f} area={o.area:.2f}")
    truth = [tb for tb in world.tables]
    from shapely.geometry import Point, Polygon

    def seen(obs):
        return sum(1 for tb in truth if any(Polygon(tb.polygon).contains(Point(o.x, o.y)) for o in obs))

    print(
        f"true tables hit (a candidate's centroid inside): ours {seen(ours)}, baseline {seen(base)} "
        f"(of {len(truth)} in the world; not all are in view of this waypoint)"
    )


if __name__ == "__main__":
    main()
