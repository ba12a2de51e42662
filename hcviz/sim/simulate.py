"""Simulate a robot patrolling an office and write the recording (MCAP) and its ground truth.

Per sweep: the scene (chairs, people) at the sweep's start, the robot at its waypoint (a small
random offset and heading), the pan-tilt pattern's frames 1.2 s apart, then the sweep marker.
The images are rendered from the TRUE camera pose; the TF published is AMCL-like: the map→base
pose it implies differs from the true one by 2–5 cm and 0.5–1° per sweep. The truth keeps the
true pose.

TF tree (frames as on the KTH Scitos G5)::

    map → odom → base_link → ptu_pan_link → ptu_tilt_link → head_xtion_link → head_xtion_rgb_optical_frame
        (/tf: map→odom, odom→base_link, pan, tilt at every frame stamp; /tf_static: the last two)

* base_link → ptu_pan_link: z = 1.65 m, yaw = pan (counter-clockwise, 0 = straight ahead).
* ptu_pan_link → ptu_tilt_link: pitch = −tilt about y. The patterns' tilt is positive UP, so the
  pattern's −30° looks DOWN towards the tables (ROS pitch +30°).
* ptu_tilt_link → head_xtion_link: (0.04, 0, 0.05): the camera is 1.70 m above the floor at tilt 0.
* head_xtion_link → head_xtion_rgb_optical_frame: ``R_LINK_OPTICAL``.

Determinism: every random draw is seeded from (seed, sweep id, frame index), so a seed gives the
same truth and the same pixels for any number of workers.
"""

from __future__ import annotations

import os
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from hcviz.geometry import R_LINK_OPTICAL, CameraIntrinsics, make_pose, rot_y, rot_z
from hcviz.recording.types import (
    BASE_FRAME,
    CAMERA_OPTICAL_FRAME,
    MAP_FRAME,
    ODOM_FRAME,
    StampedTransform,
)
from hcviz.sim.world import World

if TYPE_CHECKING:
    from multiprocessing.pool import AsyncResult

    from hcviz.recording.writer import ColorEncoding, DepthEncoding

PAN_FRAME = "ptu_pan_link"
TILT_FRAME = "ptu_tilt_link"
CAMERA_LINK = "head_xtion_link"


@dataclass(frozen=True)
class RobotModel:
    """The Scitos-G5-like robot: head geometry, placement noise and localisation error."""

    pan_height: float = 1.65
    camera_offset: tuple[float, float, float] = (0.04, 0.0, 0.05)
    placement_sigma: float = 0.05
    """Std of the robot's offset from the waypoint (m)."""
    loc_error_xy: tuple[float, float] = (0.02, 0.05)
    """Range of the published map→base position error (m)."""
    loc_error_yaw_deg: tuple[float, float] = (0.5, 1.0)
    """Range of the published heading error (degrees, random sign)."""
    odom_drift_xy: float = 0.5
    """Scale of the odom frame's offset from the map (odometry drift, m)."""

    def static_transforms(self) -> list[StampedTransform]:
        return [
            StampedTransform(TILT_FRAME, CAMERA_LINK, make_pose(np.eye(3), list(self.camera_offset))),
            StampedTransform(CAMERA_LINK, CAMERA_OPTICAL_FRAME, make_pose(R_LINK_OPTICAL, [0.0, 0.0, 0.0])),
        ]

    def T_base_camera(self, pan_deg: float, tilt_deg: float) -> np.ndarray:
        """base_link → camera optical frame at a pan/tilt (degrees, tilt positive up)."""
        T: np.ndarray = self.T_base_pan(pan_deg) @ self.T_pan_tilt(tilt_deg)
        for st in self.static_transforms():
            T = T @ st.matrix
        return T

    def T_base_pan(self, pan_deg: float) -> np.ndarray:
        return make_pose(rot_z(np.radians(pan_deg)), [0.0, 0.0, self.pan_height])

    @staticmethod
    def T_pan_tilt(tilt_deg: float) -> np.ndarray:
        return make_pose(rot_y(-np.radians(tilt_deg)), [0.0, 0.0, 0.0])


def planar_pose(x: float, y: float, yaw: float) -> np.ndarray:
    """The 4 × 4 pose of a floor pose (x, y, yaw) (z = 0): T_map_base from a 2D pose."""
    return make_pose(rot_z(yaw), [x, y, 0.0])


def robot_poses(
    robot: RobotModel, seed: int, sweep_id: int, wx: float, wy: float, day: int
) -> tuple[list[float], list[float], np.ndarray]:
    """(true [x, y, yaw], published [x, y, yaw], T_map_odom) of a sweep."""
    r = np.random.default_rng([int(seed) & 0xFFFFFFFF, int(sweep_id), 0xB0B])
    off = r.normal(0.0, robot.placement_sigma, 2)
    true = [wx + float(off[0]), wy + float(off[1]), float(r.uniform(-np.pi, np.pi))]
    mag = r.uniform(*robot.loc_error_xy)
    ang = r.uniform(-np.pi, np.pi)
    dyaw = np.radians(r.uniform(*robot.loc_error_yaw_deg)) * (1.0 if r.random() < 0.5 else -1.0)
    pub = [
        true[0] + mag * np.cos(ang),
        true[1] + mag * np.sin(ang),
        float(np.arctan2(np.sin(true[2] + dyaw), np.cos(true[2] + dyaw))),
    ]
    d = np.random.default_rng([int(seed) & 0xFFFFFFFF, int(day), 0x0D0])
    odom_x, odom_y = d.normal(0.0, robot.odom_drift_xy, 2)
    T_map_odom = planar_pose(odom_x, odom_y, float(d.normal(0.0, 0.05)))
    return true, pub, T_map_odom


# ------------------------------------------------------------------------------------ workers

_W: dict[str, Any] = {}

_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3
"""glibc's ``mallopt`` parameter numbers (malloc.h)."""


def keep_freed_memory() -> bool:
    """Make this process's C allocator keep freed image-sized buffers for the next frame.

    glibc serves a block of more than its (adaptive) mmap threshold with a fresh ``mmap`` and hands
    freed memory at the top of the heap back to the kernel, so the renderer's per-frame arrays
    (1-4 MB each) were page-faulted in anew every frame: about 6,000 minor faults and 21 ms of
    system time per 640×480 frame (issue 26's profile). Fixed thresholds (32 MB, glibc's own
    ceiling for the adaptive one; trim at 256 MB) keep them for reuse. Pixels do not depend on it.
    Returns whether the C library took the settings (False off glibc).
    """
    import ctypes

    try:
        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError):  # pragma: no cover - not glibc (macOS, Windows)
        return False
    return bool(mallopt(_M_MMAP_THRESHOLD, 32 << 20)) & bool(mallopt(_M_TRIM_THRESHOLD, 256 << 20))


def _init_worker(
    world_spec: str, world: World | None, width: int, height: int, seed: int, baseline: bool = False
) -> None:
    import cv2

    from hcviz.sim.render import OfficeRenderer
    from hcviz.sim.render_baseline import BaselineRenderer
    from hcviz.sim.worldfile import load_world

    if not baseline:
        keep_freed_memory()
    cv2.setNumThreads(1)
    try:  # one core per worker: no BLAS / OpenMP helper threads spinning beside the raycaster
        from threadpoolctl import threadpool_limits

        _W["limits"] = threadpool_limits(1)
    except ImportError:  # pragma: no cover - threadpoolctl comes with scikit-learn
        pass
    w = world if world is not None else load_world(world_spec)
    _W["world"] = w
    _W["seed"] = seed
    cls = BaselineRenderer if baseline else OfficeRenderer
    _W["renderer"] = cls(w, CameraIntrinsics.xtion(width, height), seed=seed)
    _W["robot"] = RobotModel()


def _minor_faults() -> int:
    """This process's minor page faults so far (0 where ``resource`` is missing)."""
    try:
        import resource
    except ImportError:  # pragma: no cover - Windows
        return 0
    return int(resource.getrusage(resource.RUSAGE_SELF).ru_minflt)


def _render_sweep(sweep) -> dict[str, Any]:
    """Render one PlannedSweep in this worker: frames, transforms, truth parts."""
    from hcviz.sim.dynamics import day_index, scene_at

    world, seed, renderer, robot = _W["world"], _W["seed"], _W["renderer"], _W["robot"]
    t0, cpu0, faults0 = time.perf_counter(), time.process_time(), _minor_faults()
    state = scene_at(world, sweep.start_t, seed)
    renderer.set_state(state)
    wp = sweep.waypoint
    true, pub, T_map_odom = robot_poses(robot, seed, sweep.sweep_id, wp.x, wp.y, day_index(sweep.start_t))
    T_map_base = planar_pose(*true)
    T_map_base_pub = planar_pose(*pub)
    T_odom_base = np.linalg.inv(T_map_odom) @ T_map_base
    T_map_odom_pub = T_map_base_pub @ np.linalg.inv(T_odom_base)
    frames, tfs = [], []
    vis: dict[str, dict[str, int]] = {"chairs": {}, "people": {}, "tables": {}}
    best: dict[str, tuple[int, int, Any]] = {}
    timings = {"raycast": 0.0, "shading": 0.0, "noise": 0.0}
    kind_key = {"chair": "chairs", "person": "people", "table": "tables"}
    for i, ((pan, tilt), t) in enumerate(zip(sweep.frames, sweep.frame_times)):
        stamp = int(round(t * 1e9))
        T_map_cam = T_map_base @ robot.T_base_camera(pan, tilt)
        rng = np.random.default_rng([int(seed) & 0xFFFFFFFF, int(sweep.sweep_id), i, 0xF4A])
        res = renderer.render(T_map_cam, rng=rng)
        for k in timings:
            timings[k] += res.timings[k]
        for (kind, oid), n in renderer.instance_pixels(res).items():
            key = kind_key.get(kind)
            if key is None:
                continue
            vis[key][oid] = vis[key].get(oid, 0) + n
            if kind == "chair" and n > best.get(oid, (0, 0, None))[1]:
                best[oid] = (i, n, T_map_cam)
        frames.append((stamp, res.color, res.depth))
        tfs.append(
            [
                StampedTransform(MAP_FRAME, ODOM_FRAME, T_map_odom_pub, stamp),
                StampedTransform(ODOM_FRAME, BASE_FRAME, T_odom_base, stamp),
                StampedTransform(BASE_FRAME, PAN_FRAME, robot.T_base_pan(pan), stamp),
                StampedTransform(PAN_FRAME, TILT_FRAME, robot.T_pan_tilt(tilt), stamp),
            ]
        )
    # occluded fraction of each chair in the frame where it shows most
    inst_of = {oid: inst for inst, (kind, oid) in renderer.labels.items() if kind == "chair"}
    occl: dict[str, float] = {}
    for oid, (_i, n, T) in best.items():
        alone = renderer.alone_pixels(inst_of[oid], T)
        occl[oid] = round(float(np.clip(1.0 - n / alone, 0.0, 1.0)), 3) if alone > 0 else 0.0
    vis_out: dict[str, Any] = {k: dict(sorted(v.items())) for k, v in vis.items()}
    vis_out["chairs_occluded"] = dict(sorted(occl.items()))
    vis_out["chairs_best_frame"] = {oid: b[0] for oid, b in sorted(best.items())}
    timings["total"] = time.perf_counter() - t0
    timings["cpu"] = time.process_time() - cpu0
    timings["minor_faults"] = float(_minor_faults() - faults0)
    return {
        "sweep_id": sweep.sweep_id,
        "state": state,
        "true_pose": true,
        "published_pose": pub,
        "frames": frames,
        "tfs": tfs,
        "visibility": vis_out,
        "timings": timings,
    }


# --------------------------------------------------------------------------------------- main


def simulate(
    world_spec: str,
    days: int,
    out: Path,
    *,
    seed: int = 0,
    pattern: str = "complete",
    width: int = 640,
    height: int = 480,
    sweeps_per_day: int | None = None,
    workers: int = 2,
    progress: bool = True,
    max_sweeps: int | None = None,
    start_date: str = "2026-03-02",
    color_encoding: ColorEncoding = "jpeg",
    depth_encoding: DepthEncoding = "raw16",
    jpeg_quality: int = 90,
    baseline: bool = False,
) -> dict[str, Any]:
    """Simulate ``days`` days of patrol in a world and write ``out`` (MCAP) and
    ``out.with_suffix('.truth.json')``. Returns a summary (sweeps, frames, bytes, seconds...;
    ``cpu_s``: CPU seconds of the rendering processes and of this one).

    ``baseline``: the code path of before issue 26 (``hcviz.sim.render_baseline``, the C
    allocator's defaults), kept as the benchmark's baseline; the same bytes either way.
    """
    from tqdm import tqdm

    from hcviz.recording.writer import SIMULATOR_SOURCE, RecordingWriter
    from hcviz.sim.patrol import occupancy_map, patrol_schedule
    from hcviz.sim.truth import build_truth, preliminary_truth, write_truth
    from hcviz.sim.worldfile import load_world

    t_start, cpu_start = time.perf_counter(), time.process_time()
    if not baseline:
        keep_freed_memory()
    out = Path(out)
    if width < 16 or height < 12:
        raise ValueError(f"image size {width}x{height} is too small (at least 16x12)")
    world = load_world(world_spec)
    sweeps = patrol_schedule(
        world, days, seed, pattern=pattern, sweeps_per_day=sweeps_per_day, start_date=start_date
    )
    if max_sweeps is not None:
        sweeps = sweeps[: max(0, int(max_sweeps))]
    if not sweeps:
        raise ValueError(f"{out}: nothing to simulate ({days} days, max_sweeps={max_sweeps}): no sweep")
    intr = CameraIntrinsics.xtion(width, height)
    robot = RobotModel()
    workers = max(1, min(int(workers), len(sweeps) or 1, os.cpu_count() or 1))
    truth_path = out.with_suffix(".truth.json")
    # the references first, so that a viewer following the recording can score against them
    write_truth(truth_path, preliminary_truth(world, out.name, seed))
    tmp = out.with_name(f".{out.name}.part")
    states, true_poses, pub_poses, visibility = [], [], [], []
    n_frames = 0
    timings = {"raycast": 0.0, "shading": 0.0, "noise": 0.0, "write": 0.0, "render_total": 0.0}
    cpu_render = 0.0
    faults = 0.0
    bar = tqdm(total=len(sweeps), desc=f"simulate {world.name}", unit="sweep", disable=not progress)
    pool = None
    try:
        with RecordingWriter(
            tmp,
            color_encoding=color_encoding,
            depth_encoding=depth_encoding,
            jpeg_quality=jpeg_quality,
            file_name=out.name,
            source=SIMULATOR_SOURCE,
        ) as writer:
            t0_ns = int(round((sweeps[0].start_t if sweeps else 0.0) * 1e9)) - 1_000_000_000
            writer.write_static_transforms(
                [
                    StampedTransform(s.parent, s.child, s.matrix, max(t0_ns, 0))
                    for s in robot.static_transforms()
                ]
            )
            writer.write_map(occupancy_map(world), max(t0_ns, 0))
            if workers == 1:
                _init_worker(world_spec, world, width, height, seed, baseline)
                results = map(_render_sweep, sweeps)
            else:
                import multiprocessing as mp

                # Never fork: a caller that already runs threads (torch, the app) would deadlock the workers.
                ctx = mp.get_context("forkserver" if "forkserver" in mp.get_all_start_methods() else "spawn")
                pool = ctx.Pool(
                    workers,
                    initializer=_init_worker,
                    initargs=(world_spec, world, width, height, seed, baseline),
                )
                results = _bounded_imap(pool, _render_sweep, sweeps, 2 * workers)
            for sw, res in zip(sweeps, results):
                tw = time.perf_counter()
                for (stamp, color, depth), tfs in zip(res["frames"], res["tfs"]):
                    writer.write_transforms(tfs)
                    writer.write_frame(stamp, color, depth, intr, camera_frame=CAMERA_OPTICAL_FRAME)
                    n_frames += 1
                writer.write_sweep_marker(
                    sw.sweep_id,
                    sw.waypoint.id,
                    int(round(sw.start_t * 1e9)),
                    int(round(sw.end_t * 1e9)),
                    sw.pattern,
                )
                timings["write"] += time.perf_counter() - tw
                for k in ("raycast", "shading", "noise"):
                    timings[k] += res["timings"][k]
                timings["render_total"] += res["timings"]["total"]
                cpu_render += res["timings"]["cpu"]
                faults += res["timings"]["minor_faults"]
                states.append(res["state"])
                true_poses.append(res["true_pose"])
                pub_poses.append(res["published_pose"])
                visibility.append(res["visibility"])
                bar.update(1)
        os.replace(tmp, out)
    finally:
        bar.close()
        if pool is not None:
            pool.terminate()
            pool.join()
        limits = _W.pop("limits", None) if workers == 1 else None
        if limits is not None:  # rendered here: this process's BLAS threads as before, and any
            from threadpoolctl import OpenBLASController  # thread may limit them again

            limits.restore_original_limits()
            OpenBLASController.clear_controlling_thread()
        if tmp.exists():
            tmp.unlink()
    truth = build_truth(
        world,
        sweeps,
        states,
        true_poses,
        visibility,
        recording=out.name,
        seed=seed,
        days=days,
        pattern=pattern,
        width=width,
        height=height,
        intrinsics={"fx": intr.fx, "fy": intr.fy, "cx": intr.cx, "cy": intr.cy},
        robot_published_poses=[[round(v, 4) for v in p] for p in pub_poses],
        camera_model={
            "tf": [
                MAP_FRAME,
                ODOM_FRAME,
                BASE_FRAME,
                PAN_FRAME,
                TILT_FRAME,
                CAMERA_LINK,
                CAMERA_OPTICAL_FRAME,
            ],
            "pan_height": robot.pan_height,
            "camera_offset": list(robot.camera_offset),
            "tilt_convention": "pattern tilt positive up; ptu_pan_link→ptu_tilt_link pitch = −tilt",
        },
    )
    write_truth(truth_path, truth)
    seconds = time.perf_counter() - t_start
    cpu_main = time.process_time() - cpu_start
    if workers == 1:  # the rendering ran in this process: its CPU is in cpu_main
        cpu_main = max(0.0, cpu_main - cpu_render)
    return {
        "recording": str(out),
        "truth": str(truth_path),
        "world": world.name,
        "sweeps": len(sweeps),
        "frames": n_frames,
        "bytes": out.stat().st_size,
        "seconds": round(seconds, 2),
        "width": width,
        "height": height,
        "pattern": pattern,
        "seed": seed,
        "workers": workers,
        "timings_s": {k: round(v, 2) for k, v in timings.items()},
        "cpu_s": {"render": round(cpu_render, 2), "main": round(cpu_main, 2)},
        "render_minor_faults": int(faults),
    }


def _bounded_imap(pool, fn, items, window: int):
    """Ordered imap with at most ``window`` tasks in flight (bounded memory)."""
    pending: deque[AsyncResult[Any]] = deque()
    it = iter(items)
    for item in it:
        pending.append(pool.apply_async(fn, (item,)))
        if len(pending) >= window:
            break
    while pending:
        res = pending.popleft().get()
        nxt = next(it, None)
        if nxt is not None:
            pending.append(pool.apply_async(fn, (nxt,)))
        yield res
