"""Small synthetic recordings (no simulator): for tests, benchmarks and format checks.

The TF tree is the KTH robot's: ``map → odom → base_link → ptu_base → ptu_pan → ptu_tilt →
head_xtion_link → head_xtion_rgb_optical_frame`` (map→odom, odom→base_link, the pan and the tilt
on /tf; the rest on /tf_static). Content is a textured colour image and a depth ramp quantised like
a structured-light sensor (depth steps growing with the square of the range) with holes.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hcviz.geometry import R_LINK_OPTICAL, CameraIntrinsics, make_pose, rot_y, rot_z
from hcviz.recording.types import (
    BASE_FRAME,
    CAMERA_OPTICAL_FRAME,
    MAP_FRAME,
    ODOM_FRAME,
    OccupancyMap,
    StampedTransform,
    SweepInfo,
)
from hcviz.recording.writer import RecordingWriter

PTU_BASE = "ptu_base"
PTU_PAN = "ptu_pan"
PTU_TILT = "ptu_tilt"
CAMERA_LINK = "head_xtion_link"


@dataclass(frozen=True)
class SyntheticSpec:
    """What :func:`write_synthetic_recording` writes."""

    n_sweeps: int = 3
    frames_per_sweep: int = 3
    width: int = 64
    height: int = 48
    start_ns: int = 1_700_000_000 * 1_000_000_000
    frame_dt_ns: int = 500_000_000
    sweep_gap_ns: int = 60_000_000_000
    seed: int = 0


@dataclass
class SyntheticTruth:
    """What was written: per sweep its info, and per frame its stamp, images and true pose."""

    intrinsics: CameraIntrinsics
    sweeps: list[SweepInfo] = field(default_factory=list)
    stamps: list[list[int]] = field(default_factory=list)
    colors: list[list[np.ndarray]] = field(default_factory=list)
    depths: list[list[np.ndarray]] = field(default_factory=list)
    poses: list[list[np.ndarray]] = field(default_factory=list)
    occupancy: OccupancyMap | None = None


def structured_light_quantise(
    depth_m: np.ndarray, baseline_focal: float = 0.075 * 580.0, subpixel: int = 8
) -> np.ndarray:
    """Quantise depth like a structured-light sensor: disparity in 1/``subpixel`` pixel steps."""
    with np.errstate(divide="ignore", invalid="ignore"):
        disp = np.round(baseline_focal * subpixel / depth_m) / subpixel
        return (baseline_focal / disp).astype(np.float32)


def synthetic_images(
    w: int, h: int, rng: np.random.Generator, phase: float = 0.0, holes: float = 0.03
) -> tuple[np.ndarray, np.ndarray]:
    """A textured colour image (H, W, 3) uint8 and a noisy quantised depth ramp (H, W) float32
    metres with NaN holes — content that compresses like a real indoor frame."""
    u, v = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    base = np.stack(
        [
            110 + 70 * np.sin(u / 23.0 + phase) * np.cos(v / 31.0),
            120 + 60 * np.cos(u / 17.0 - v / 29.0 + phase),
            100 + 50 * np.sin((u + v) / 41.0 + 2 * phase),
        ],
        axis=-1,
    )
    # Blocky "objects" with edges, plus fine sensor noise.
    bx, by = (u // max(w // 8, 1)).astype(int), (v // max(h // 6, 1)).astype(int)
    blocks = ((bx * 7 + by * 13 + int(phase * 10)) % 5 == 0)[..., None] * np.array([60.0, -40.0, 30.0])
    color = np.clip(base + blocks + rng.normal(0, 4.0, base.shape), 0, 255).astype(np.uint8)
    depth = 1.2 + 2.5 * (v / max(h - 1, 1)) + 0.6 * (u / max(w - 1, 1)) + 0.2 * np.sin(phase)
    depth = depth + rng.normal(0, 0.0015, depth.shape) * depth**2
    depth = structured_light_quantise(depth.astype(np.float32))
    depth[rng.random(depth.shape) < holes] = np.nan
    depth[: max(h // 10, 1), : max(w // 6, 1)] = np.nan  # a missing patch (too near / glossy)
    return color, depth.astype(np.float32)


def static_chain() -> list[StampedTransform]:
    """The static part of the robot's TF tree (stamp 0)."""
    return [
        StampedTransform(BASE_FRAME, PTU_BASE, make_pose(np.eye(3), [0.1, 0.0, 1.2])),
        StampedTransform(PTU_TILT, CAMERA_LINK, make_pose(np.eye(3), [0.0, 0.0, 0.08])),
        StampedTransform(CAMERA_LINK, CAMERA_OPTICAL_FRAME, make_pose(R_LINK_OPTICAL, [0.0, -0.02, 0.0])),
    ]


def dynamic_chain(
    stamp_ns: int, xy: tuple[float, float], yaw: float, pan: float, tilt: float
) -> list[StampedTransform]:
    """map→odom, odom→base_link, ptu_base→ptu_pan, ptu_pan→ptu_tilt at ``stamp_ns``."""
    odom = make_pose(rot_z(0.05), [0.3, -0.2, 0.0])
    t_map_base = make_pose(rot_z(yaw), [xy[0], xy[1], 0.0])
    t_odom_base = np.linalg.inv(odom) @ t_map_base
    return [
        StampedTransform(MAP_FRAME, ODOM_FRAME, odom, stamp_ns),
        StampedTransform(ODOM_FRAME, BASE_FRAME, t_odom_base, stamp_ns),
        StampedTransform(PTU_BASE, PTU_PAN, make_pose(rot_z(pan), [0.0, 0.0, 0.05]), stamp_ns),
        StampedTransform(PTU_PAN, PTU_TILT, make_pose(rot_y(-tilt), [0.0, 0.0, 0.03]), stamp_ns),
    ]


def compose(transforms: list[StampedTransform], target: str, source: str) -> np.ndarray:
    """T_target_source by walking a list of parent→child transforms from ``source`` up to ``target``."""
    parent = {t.child: t for t in transforms}
    m = np.eye(4)
    f = source
    while f != target:
        t = parent[f]
        m = np.asarray(t.matrix) @ m
        f = t.parent
    return m


def write_synthetic_recording(
    path: str | Path,
    spec: SyntheticSpec = SyntheticSpec(),
    *,
    drop_tf_for: set[tuple[int, int]] = frozenset(),
    with_map: bool = True,
    with_markers: bool = True,
    **writer_kwargs: Any,
) -> SyntheticTruth:
    """Write ``spec.n_sweeps`` sweeps of ``spec.frames_per_sweep`` frames; return what was written.

    ``drop_tf_for``: (sweep, frame) pairs whose dynamic transforms are left out (to test a
    missing transform). ``with_markers=False`` leaves out the sweep markers (as in a recording
    from a real robot without hcviz's marker). ``writer_kwargs`` go to :class:`RecordingWriter` (encodings).
    """
    rng = np.random.default_rng(spec.seed)
    k = CameraIntrinsics.xtion(spec.width, spec.height)
    truth = SyntheticTruth(k)
    statics = static_chain()
    with RecordingWriter(path, **writer_kwargs) as w:
        if with_map:
            grid = np.full((40, 60), -1, np.int8)
            grid[5:35, 5:55] = 0
            grid[5, 5:55] = grid[34, 5:55] = 100
            truth.occupancy = OccupancyMap(grid, 0.05, (-1.5, -1.0))
            w.write_map(truth.occupancy, spec.start_ns)
        w.write_static_transforms(statics)
        t = spec.start_ns
        for s in range(spec.n_sweeps):
            xy = (1.0 + 2.0 * s, 0.5 * s)
            yaw = 0.3 * s
            stamps, cols, deps, poses = [], [], [], []
            n = spec.frames_per_sweep
            for i in range(n):
                pan = np.deg2rad(-160 + 320 * i / max(n - 1, 1))
                tilt = np.deg2rad([-30.0, 0.0, 30.0][i % 3])
                dyn = dynamic_chain(t, xy, yaw, pan, tilt)
                if (s, i) not in drop_tf_for:
                    w.write_transforms(dyn)
                color, depth = synthetic_images(spec.width, spec.height, rng, phase=0.7 * i + s)
                w.write_frame(t, color, depth, k)
                stamps.append(t)
                cols.append(color)
                deps.append(depth)
                poses.append(compose(statics + dyn, MAP_FRAME, CAMERA_OPTICAL_FRAME))
                t += spec.frame_dt_ns
            info = SweepInfo(
                s, f"WayPoint{s + 1}", stamps[0], stamps[-1], "complete" if n == 51 else "custom"
            )
            if with_markers:
                w.write_sweep_marker(info.sweep_id, info.waypoint, info.start_ns, info.end_ns, info.pattern)
            truth.sweeps.append(info)
            truth.stamps.append(stamps)
            truth.colors.append(cols)
            truth.depths.append(deps)
            truth.poses.append(poses)
            t += spec.sweep_gap_ns
    return truth
