"""Benchmark of the office simulator: per-frame render split, sweeps per second, month projection.

    .venv/bin/python bench/bench_sim.py [--sweeps 4] [--workers 2] [--demo-days 2 --demo-pattern complete]

Prints: per-frame time of raycast / shading / noise / encoding (one core, 640x480, a complete
sweep at each of a few replica waypoints), the cost of set_state (rebuilding the scene) against
keeping two scenes, simulate() throughput with the worker pool, bytes per sweep, the projected
time and size of the 720-sweep month, and the time to make the demo recording.

Issue 26's row (simulated replica month, 2 cores) is printed for today's code path and for the
code before issue 26 (``simulate(baseline=True)``: ``hcviz.sim.render_baseline``, the C
allocator's defaults) in the same run, with a check that both wrote the same bytes. Each
``simulate()`` runs in a fresh interpreter; the per-frame split runs the baseline first (the new
path's allocator settings, ``keep_freed_memory``, last for the process).
"""

from __future__ import annotations

import argparse
import os
import resource
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
import open3d as o3d
from targetrow import load_average, target_row

from hcviz.geometry import CameraIntrinsics
from hcviz.recording.writer import depth_to_mm
from hcviz.sim.dynamics import scene_at
from hcviz.sim.patrol import patrol_schedule
from hcviz.sim.render import OfficeRenderer
from hcviz.sim.render_baseline import BaselineRenderer
from hcviz.sim.simulate import RobotModel, keep_freed_memory, robot_poses, simulate
from hcviz.sim.worldfile import load_world

MONTH_SWEEPS = 720


def render_split(width: int, height: int, n_sweeps: int, baseline: bool = False) -> dict[str, float]:
    from threadpoolctl import threadpool_limits

    cv2.setNumThreads(1)
    threadpool_limits(1)
    world = load_world("replica")
    intr = CameraIntrinsics.xtion(width, height)
    t0 = time.perf_counter()
    r = (BaselineRenderer if baseline else OfficeRenderer)(world, intr, seed=0)
    t_init = time.perf_counter() - t0
    robot = RobotModel()
    sweeps = patrol_schedule(world, 1, 0, pattern="complete")[:n_sweeps]
    acc = {"raycast": 0.0, "shading": 0.0, "noise": 0.0, "jpeg": 0.0, "png": 0.0, "frame_total": 0.0}
    set_state = []
    n = 0
    edge_rays = 0.0
    cpu0 = time.process_time()
    faults0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    for sw in sweeps:
        st = scene_at(world, sw.start_t, 0)
        t0 = time.perf_counter()
        r.set_state(st)
        set_state.append(time.perf_counter() - t0)
        true, _, _ = robot_poses(robot, 0, sw.sweep_id, sw.waypoint.x, sw.waypoint.y, 0)
        from hcviz.geometry import make_pose, rot_z

        T_mb = make_pose(rot_z(true[2]), [true[0], true[1], 0.0])
        for i, (pan, tilt) in enumerate(sw.frames):
            t0 = time.perf_counter()
            res = r.render(T_mb @ robot.T_base_camera(pan, tilt), rng=np.random.default_rng(i))
            t1 = time.perf_counter()
            cv2.imencode(".jpg", cv2.cvtColor(res.color, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 90])
            t2 = time.perf_counter()
            cv2.imencode(".png", depth_to_mm(res.depth), [cv2.IMWRITE_PNG_COMPRESSION, 1])
            t3 = time.perf_counter()
            for k in ("raycast", "shading", "noise"):
                acc[k] += res.timings[k]
            edge_rays += res.timings["edge_rays"]
            acc["jpeg"] += t2 - t1
            acc["png"] += t3 - t2
            acc["frame_total"] += t3 - t0
            n += 1
    cpu = time.process_time() - cpu0
    faults = resource.getrusage(resource.RUSAGE_SELF).ru_minflt - faults0
    out = {k: v / n * 1000 for k, v in acc.items()}
    out["faults_per_frame"] = faults / n
    out["cpu_per_frame"] = cpu / n * 1000
    out["set_state"] = float(np.mean(set_state)) * 1000
    out["init"] = t_init * 1000
    out["edge_ray_fraction"] = edge_rays / n / (width * height)
    # two scenes (static once + dynamic) would cast every frame twice: measure the second cast
    sc = o3d.t.geometry.RaycastingScene(nthreads=1)
    if len(r._dynamic):
        sc.add_triangles(o3d.core.Tensor(r._dynamic.vertices), o3d.core.Tensor(r._dynamic.triangles))
    rays = o3d.core.Tensor(r._rays(np.eye(4), r._rays_lo))
    sc.cast_rays(rays, nthreads=1)
    t0 = time.perf_counter()
    for _ in range(5):
        sc.cast_rays(rays, nthreads=1)
    out["second_scene_cast"] = (time.perf_counter() - t0) / 5 * 1000
    out["frames"] = n
    return out


def _print_split(s: dict[str, float], name: str, width: int, height: int) -> None:
    print(f"== render split ({name}), {width}x{height}, one core, {s['frames']} frames (complete pattern)")
    print(
        f"  raycast   {s['raycast']:6.1f} ms   (edge rays: {100 * s['edge_ray_fraction']:.1f} % of the pixels)"
    )
    print(f"  shading   {s['shading']:6.1f} ms")
    print(f"  noise     {s['noise']:6.1f} ms")
    print(f"  render    {s['raycast'] + s['shading'] + s['noise']:6.1f} ms  (colour + depth)")
    print(f"  jpeg      {s['jpeg']:6.1f} ms")
    print(f"  png       {s['png']:6.1f} ms")
    print(
        f"  total     {s['frame_total']:6.1f} ms wall, {s['cpu_per_frame']:.1f} ms CPU per frame, "
        f"{s['faults_per_frame']:.0f} minor page faults per frame"
    )
    print(
        f"  set_state {s['set_state']:6.1f} ms per sweep (rebuild); a second scene would add "
        f"{s['second_scene_cast']:.1f} ms per frame; renderer init {s['init']:.0f} ms"
    )


def _simulate(args: argparse.Namespace, baseline: bool, tmp: Path) -> tuple[dict, float, float, Path]:
    """simulate() of ``args.sweeps`` complete sweeps: (summary, CPU s per sweep, projected month
    minutes from CPU time on ``args.workers`` free cores, the recording)."""
    out = tmp / ("baseline" if baseline else "new") / "bench.mcap"
    summ = simulate(
        "replica",
        1,
        out,
        seed=0,
        pattern="complete",
        width=args.width,
        height=args.height,
        workers=args.workers,
        progress=False,
        max_sweeps=args.sweeps,
        baseline=baseline,
    )
    cpu_sweep = (summ["cpu_s"]["render"] + summ["cpu_s"]["main"]) / summ["sweeps"]
    month_min = MONTH_SWEEPS * cpu_sweep / args.workers / 60
    sps = summ["sweeps"] / summ["seconds"]
    bps = summ["bytes"] / summ["sweeps"]
    name = "before issue 26 (baseline)" if baseline else "today's path"
    print(
        f"== simulate(), {name}: {summ['sweeps']} complete sweeps, {args.workers} workers: "
        f"{summ['seconds']:.1f} s ({sps:.3f} sweeps/s, {summ['seconds'] / summ['frames'] * 1000:.0f} ms per frame), "
        f"{bps / 1e6:.2f} MB per sweep; CPU per sweep {cpu_sweep:.2f} s (rendering "
        f"{summ['cpu_s']['render'] / summ['sweeps']:.2f} s, writer {summ['cpu_s']['main'] / summ['sweeps']:.2f} s); "
        f"{summ['render_minor_faults'] / summ['frames']:.0f} minor page faults per frame in the renderers; "
        f"timings {summ['timings_s']}"
    )
    print(
        f"  projected month ({MONTH_SWEEPS} sweeps): {MONTH_SWEEPS / sps / 60:.1f} min at the measured rate "
        f"(pool start included), {month_min:.1f} min from CPU time on {args.workers} free cores; "
        f"{MONTH_SWEEPS * bps / 1e9:.2f} GB (load average {load_average()})"
    )
    return summ, cpu_sweep, month_min, out


def _in_fresh_process(args: argparse.Namespace, baseline: bool, tmp: Path) -> tuple[dict, float, float, Path]:
    """:func:`_simulate` in a new (spawned) interpreter, so that neither path inherits the other's
    heap or allocator settings."""
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    with ProcessPoolExecutor(1, mp_context=mp.get_context("spawn")) as pool:  # not daemonic: it has workers
        return pool.submit(_simulate, args, baseline, tmp).result()


def _same_output(a: Path, b: Path) -> bool:
    """Whether two recordings and their truth files are byte for byte the same."""
    return a.read_bytes() == b.read_bytes() and (
        a.with_suffix(".truth.json").read_text().replace("bench.mcap", "")
        == b.with_suffix(".truth.json").read_text().replace("bench.mcap", "")
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sweeps", type=int, default=4, help="sweeps of the replica for the throughput run")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--width", type=int, default=640)
    ap.add_argument("--height", type=int, default=480)
    ap.add_argument("--split-sweeps", type=int, default=1, help="sweeps for the per-frame split (one core)")
    ap.add_argument("--demo-days", type=int, default=0, help="also time the demo recording (0: skip)")
    ap.add_argument("--demo-pattern", default="complete")
    args = ap.parse_args()
    print(f"machine: {os.cpu_count()} CPUs, load average {load_average()}")

    # the baseline first: keep_freed_memory() (today's path) lasts for the process
    s_old = render_split(args.width, args.height, args.split_sweeps, baseline=True)
    _print_split(s_old, "before issue 26", args.width, args.height)
    with tempfile.TemporaryDirectory() as tmp:
        # each simulate() in a fresh interpreter of its own: run after the other in one process, the
        # second one's main process (the writer) took twice the CPU, whichever path it was
        _, cpu_old, month_old, rec_old = _in_fresh_process(args, True, Path(tmp))
        keep_freed_memory()
        s_new = render_split(args.width, args.height, args.split_sweeps)
        _print_split(s_new, "today's path", args.width, args.height)
        _, cpu_new, month_new, rec_new = _in_fresh_process(args, False, Path(tmp))
        same = _same_output(rec_old, rec_new)
    print(
        f"== per frame, one core: {s_old['cpu_per_frame']:.1f} -> {s_new['cpu_per_frame']:.1f} ms CPU; "
        f"per sweep, all processes: {cpu_old:.2f} -> {cpu_new:.2f} s CPU; "
        f"recording and truth byte-identical to the baseline's: {same}"
    )
    if not same:
        raise SystemExit("today's path wrote other bytes than the baseline: same seed, same pixels broken")
    target_row(
        f"simulated replica month ({MONTH_SWEEPS} complete {args.width}x{args.height} sweeps), {args.workers} cores, "
        f"projected from CPU time over {args.sweeps} sweeps",
        month_new,
        15.0,
        "min",
        baseline=month_old,
        baseline_name="code before issue 26, same run",
    )

    if args.demo_days > 0:
        with tempfile.TemporaryDirectory() as tmp:
            out = Path(tmp) / "demo.mcap"
            t0 = time.perf_counter()
            summ = simulate(
                "replica",
                args.demo_days,
                out,
                seed=0,
                pattern=args.demo_pattern,
                workers=args.workers,
                progress=False,
            )
            dt = time.perf_counter() - t0
            cpu = summ["cpu_s"]["render"] + summ["cpu_s"]["main"]
        print(
            f"== demo: replica, {args.demo_days} days, {args.demo_pattern}: {summ['sweeps']} sweeps, "
            f"{summ['frames']} frames, {dt:.0f} s wall ({cpu / args.workers:.0f} s from CPU time on "
            f"{args.workers} free cores), {summ['bytes'] / 1e6:.0f} MB"
        )


if __name__ == "__main__":
    main()
