"""Perception benchmark (issue 26's perception rows): one 51-frame 640x480 sweep through the whole
perception, the fast path against today's path (``reference=True``) in the same run; the tabletop
stage against plain Open3D multi-plane RANSAC on the same fused, down-sampled cloud; the detector's
ms per frame (DESIGN §6).

    .venv/bin/python bench/bench_perception.py [--world replica] [--repeats 3] [--profile]
        [--full-resolution-baseline STRIDE]

The sweep is rendered by the office simulator from a waypoint of the world at a working hour
(complete pattern, 51 frames, robot head as in ``hcviz.sim.simulate``). Prints its figures, one
``TARGET |`` row per row of the issue's table (bench/targetrow.py) and the load average.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import torch

from hcviz_testkit.comparisons import same_observations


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
        "--full-resolution-baseline",
        type=int,
        default=0,
        metavar="STRIDE",
        help="also run plain Open3D multi-plane RANSAC on the fused cloud at this pixel stride, not "
        "down-sampled (1 = full resolution: ~2 min idle); 0: not run",
    )
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--profile", action="store_true", help="print cProfile's top lines of one fast sweep")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    from targetrow import load_average, target_row

    from hcviz.params import PerceptionParams, TableRules
    from hcviz.perception.detector.infer import CenterNetDetector, DetectorError, load_default_detector
    from hcviz.perception.detector.model import CenterNetSmall, n_parameters
    from hcviz.perception.fusion import fuse_frames, voxel_downsample
    from hcviz.perception.sweep import SweepPerception
    from hcviz.perception.tabletops import (
        extract_tabletop_candidates,
        pieces_to_observations,
        plain_multiplane_ransac,
    )

    print(f"load average at the start: {load_average()}")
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
    det_ms = statistics.median(ms)
    print(f"detector: {det_ms:.1f} ms/frame (median of {args.repeats}, {args.threads} threads; target <= 30)")

    fast, ref = SweepPerception(params, det), SweepPerception(params, det, reference=True)
    fast.process(sweep)  # warm-up (caches)
    runs: dict[bool, list] = {True: [], False: []}
    results = {}
    for _ in range(args.repeats):  # interleaved, so that a change of load hits both
        for is_ref, perc in ((True, ref), (False, fast)):
            res = perc.process(sweep)
            runs[is_ref].append(res.timings)
            results[is_ref] = res
    keys = ("tabletops_fuse", "tabletops_voxel", "tabletops_planes", "tabletops", "detector", "lifting")
    tot = {}
    for is_ref in (True, False):
        rs = runs[is_ref]
        tot[is_ref] = statistics.median(r["total"] for r in rs)
        print(
            f"whole perception, 51-frame sweep, {'reference (today) ' if is_ref else 'fast'}: {tot[is_ref]:.2f} s "
            f"(median of {args.repeats}) — "
            + ", ".join(f"{k} {statistics.median(r[k] for r in rs):.3f}" for k in keys)
        )
    same = same_observations(results[True].observations, results[False].observations)
    print(
        f"  same observations from both paths: {same}; the fast path overlaps the detector with the tabletops"
    )
    res = results[False]
    kinds = {k: sum(1 for o in res.observations if o.kind == k) for k in ("tabletop", "chair", "person")}
    print(f"  observations: {kinds}; warnings: {len(res.warnings)}")

    # the tabletop stage on its own (no detector beside it), fast and today's
    t_tab = {True: [], False: []}
    for _ in range(args.repeats):
        for is_ref in (True, False):
            t = time.perf_counter()
            extract_tabletop_candidates(sweep, params, reference=is_ref)
            t_tab[is_ref].append(time.perf_counter() - t)
    t_ours, t_today = statistics.median(t_tab[False]), statistics.median(t_tab[True])
    # baseline: plain Open3D multi-plane RANSAC (segment_plane repeatedly, inliers removed) on the
    # same fused, down-sampled cloud
    t_base_runs = []
    for _ in range(args.repeats):
        t = time.perf_counter()
        cloud = voxel_downsample(
            fuse_frames(sweep.frames, params.depth_stride, params.max_range), params.voxel_size
        )
        base_pieces = plain_multiplane_ransac(cloud, params)
        t_base_runs.append(time.perf_counter() - t)
    t_base = statistics.median(t_base_runs)
    print(
        f"tabletop stage alone: fast {t_ours:.3f} s, today's {t_today:.3f} s; baseline plain Open3D multi-plane "
        f"RANSAC (max_planes={params.max_planes}, {params.ransac_iterations} iterations) on the fused, "
        f"down-sampled cloud ({len(cloud) / 1e3:.0f} k points, fusing and down-sampling included): {t_base:.3f} s"
    )
    rules = TableRules()
    ours = tables_of([o for o in res.observations if o.kind == "tabletop"], rules)
    base = tables_of(pieces_to_observations(base_pieces, 1, wp.id, sweep.t), rules)
    compare_tables(world, ours, base, "baseline")
    if args.full_resolution_baseline:
        t = time.perf_counter()
        raw = fuse_frames(sweep.frames, args.full_resolution_baseline, params.max_range)
        t_fuse = time.perf_counter() - t
        t = time.perf_counter()
        full = tables_of(
            pieces_to_observations(plain_multiplane_ransac(raw, params), 1, wp.id, sweep.t), rules
        )
        print(
            f"plain Open3D multi-plane RANSAC on the fused cloud, not down-sampled ({len(raw) / 1e6:.2f} M points, "
            f"stride {args.full_resolution_baseline}): {time.perf_counter() - t:.2f} s (+ {t_fuse:.2f} s fusing)"
        )
        compare_tables(world, ours, full, "full-resolution baseline")

    target_row(
        "perception, 51-frame 640×480 sweep, verification on",
        tot[False],
        1.0,
        "s",
        baseline=tot[True],
        baseline_name="today's code path, reference=True",
    )
    target_row(
        "tabletop stage per sweep",
        t_ours,
        0.4,
        "s",
        baseline=t_base,
        baseline_name="plain Open3D multi-plane RANSAC, fused down-sampled cloud",
    )
    target_row("detector, built-in model, per 640×480 frame (DESIGN §6)", det_ms, 30.0, "ms")
    if args.profile:
        import cProfile
        import pstats

        prof = cProfile.Profile()
        prof.enable()
        fast.process(sweep)
        prof.disable()
        pstats.Stats(prof).sort_stats("cumulative").print_stats(30)
    print(f"load average at the end: {load_average()}")


def compare_tables(world, ours, base, name: str) -> None:
    """How the tables (rules applied) of ours and of a baseline match, and the true tables each hits."""
    from shapely.geometry import Point, Polygon

    pairs = match(ours, base)
    mo = {i for i, _, _ in pairs}
    mb = {j for _, j, _ in pairs}
    iou = f", mean IoU {np.mean([p[2] for p in pairs]):.2f}" if pairs else ""
    print(f"tables (rules applied): ours {len(ours)}, {name} {len(base)}, matched {len(mo)} / {len(mb)}{iou}")
    for i, o in enumerate(ours):
        print(f"  ours  {'=' if i in mo else '+'} ({o.x:6.2f}, {o.y:6.2f}) z={o.z:.2f} area={o.area:.2f}")
    for j, o in enumerate(base):
        if j not in mb:
            print(f"  base  + ({o.x:6.2f}, {o.y:6.2f}) z={o.z:.2f} area={o.area:.2f}")

    def seen(obs):
        return sum(
            1 for tb in world.tables if any(Polygon(tb.polygon).contains(Point(o.x, o.y)) for o in obs)
        )

    print(
        f"true tables hit (a candidate's centroid inside): ours {seen(ours)}, {name} {seen(base)} "
        f"(of {len(world.tables)} in the world; not all are in view of this waypoint)"
    )


if __name__ == "__main__":
    main()
