"""Benchmark the recording layer: size per frame / sweep / month, encode time, read+decode rate.

Writes one 51-frame 640x480 "complete" sweep (pan -160..160 deg in 20 deg steps x tilt -30, 0,
30) per encoding. Content: the office simulator's renderer (hcviz.sim.render) on the replica
office when it is available, else synthetic frames (textured colour, quantised noisy depth ramp).
Targets: <= ~270 KB per frame (720 sweeps <= 10 GB); read+decode >= 100 frames/s.

    .venv/bin/python bench/bench_recording.py [--frames 51] [--sweeps-for-index 20] [--repeat 3]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from hcviz.geometry import CameraIntrinsics
from hcviz.recording.reader import RecordingReader
from hcviz.recording.types import CAMERA_OPTICAL_FRAME, MAP_FRAME
from hcviz.recording.writer import RecordingWriter
from hcviz_testkit.recordings import compose, dynamic_chain, static_chain, synthetic_images

W, H = 640, 480
MONTH_SWEEPS = 720
START = 1_700_000_000 * 10**9
DT = 700_000_000


def sweep_poses(n: int, xy: tuple[float, float]) -> list[tuple[float, float, list]]:
    out = []
    pans = np.deg2rad(np.arange(-160, 161, 20))
    tilts = np.deg2rad([-30.0, 0.0, 30.0])
    combos = [(p, t) for t in tilts for p in pans][:n]
    for i, (pan, tilt) in enumerate(combos):
        out.append((pan, tilt, dynamic_chain(START + i * DT, xy, 0.0, pan, tilt)))
    return out


def make_frames(n: int) -> tuple[str, list[tuple[np.ndarray, np.ndarray]], list[list]]:
    """(content description, [(colour, depth)], [dynamic transforms per frame])."""
    k = CameraIntrinsics.xtion(W, H)
    statics = static_chain()
    try:
        from hcviz.sim.render import OfficeRenderer
        from hcviz.sim.replica import replica_world

        world = replica_world()
        wp = world.waypoints[0]
        poses = sweep_poses(n, (wp.x, wp.y))
        ren = OfficeRenderer(world, k)
        rng = np.random.default_rng(0)
        frames = []
        for _pan, _tilt, dyn in poses:
            res = ren.render(compose(statics + dyn, MAP_FRAME, CAMERA_OPTICAL_FRAME), rng=rng)
            frames.append((res.color, res.depth))
        return f"hcviz.sim.render, replica office, {wp.id}", frames, [p[2] for p in poses]
    except Exception as e:  # noqa: BLE001 - the simulator is optional here
        rng = np.random.default_rng(0)
        poses = sweep_poses(n, (1.0, 1.0))
        frames = [synthetic_images(W, H, rng, phase=0.4 * i) for i in range(n)]
        return f"synthetic frames (simulator unavailable: {type(e).__name__})", frames, [p[2] for p in poses]


def write(path: Path, frames, dyns, sweeps: int = 1, **kw) -> float:
    k = CameraIntrinsics.xtion(W, H)
    t_frames = 0.0
    with RecordingWriter(path, **kw) as w:
        w.write_static_transforms(static_chain())
        for s in range(sweeps):
            off = s * 100 * 10**9
            for i, ((c, d), dyn) in enumerate(zip(frames, dyns)):
                stamp = START + off + i * DT
                w.write_transforms([type(t)(t.parent, t.child, t.matrix, stamp) for t in dyn])
                t0 = time.perf_counter()
                w.write_frame(stamp, c, d, k)
                t_frames += time.perf_counter() - t0
            w.write_sweep_marker(
                s, "WayPoint1", START + off, START + off + (len(frames) - 1) * DT, "complete"
            )
    return t_frames / (len(frames) * sweeps)


def fidelity(path: Path, frames) -> tuple[float, float]:
    (sw,) = list(RecordingReader(path).sweeps())
    mse, dmax = [], 0.0
    for f, (c, d) in zip(sw.frames, frames):
        mse.append(np.mean((f.color.astype(np.float64) - c) ** 2))
        ok = ~np.isnan(d)
        dmax = max(dmax, float(np.nanmax(np.abs(f.depth[ok] - d[ok]))))
    m = float(np.mean(mse))
    return (99.0 if m == 0 else 10 * np.log10(255.0**2 / m)), dmax


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=51)
    ap.add_argument("--sweeps-for-index", type=int, default=20)
    ap.add_argument("--repeat", type=int, default=3, help="reads per encoding; the best is reported")
    args = ap.parse_args()
    try:
        import cv2

        threads = cv2.getNumThreads()
    except Exception:  # noqa: BLE001
        threads = -1
    t0 = time.perf_counter()
    what, frames, dyns = make_frames(args.frames)
    print(
        f"content: {what}; {len(frames)} frames {W}x{H} made in {time.perf_counter() - t0:.1f} s; "
        f"cpus {os.cpu_count()}, cv2 threads {threads}"
    )
    configs = [
        dict(color_encoding="jpeg", depth_encoding="png", jpeg_quality=90),
        dict(color_encoding="jpeg", depth_encoding="png", jpeg_quality=90, png_compression=3),
        dict(color_encoding="jpeg", depth_encoding="png", jpeg_quality=80),
        dict(color_encoding="jpeg", depth_encoding="raw16", jpeg_quality=90),
        dict(color_encoding="raw", depth_encoding="raw16"),
        dict(color_encoding="raw", depth_encoding="raw32"),
    ]
    with tempfile.TemporaryDirectory() as tmp:
        print(
            f"{'encoding':34s} {'KB/frame':>9s} {'MB/sweep':>9s} {'GB/month':>9s} {'enc ms/fr':>9s} "
            f"{'read fps':>9s} {'seek fps':>9s} {'PSNR dB':>8s} {'depth err mm':>12s}"
        )
        for cfg in configs:
            name = (
                f"{cfg['color_encoding']}"
                + (f"/q{cfg['jpeg_quality']}" if cfg["color_encoding"] == "jpeg" else "")
                + f" + {cfg['depth_encoding']}"
                + (f"/z{cfg['png_compression']}" if "png_compression" in cfg else "")
            )
            p = Path(tmp) / "one.mcap"
            enc_s = write(p, frames, dyns, **cfg)
            size = p.stat().st_size
            read_s = seek_s = float("inf")
            for _ in range(args.repeat):  # best of N: the machine is shared
                r = RecordingReader(p)
                t0 = time.perf_counter()
                (sw,) = list(r.sweeps())
                read_s = min(read_s, time.perf_counter() - t0)
                t0 = time.perf_counter()
                r.read_sweep(0)
                seek_s = min(seek_s, time.perf_counter() - t0)
            psnr, derr = fidelity(p, frames)
            n = len(sw.frames)
            print(
                f"{name:34s} {size / n / 1e3:9.1f} {size / 1e6:9.2f} {size * MONTH_SWEEPS * 51 / n / 1e9:9.2f} "
                f"{enc_s * 1e3:9.1f} {n / read_s:9.1f} {n / seek_s:9.1f} {psnr:8.1f} {derr * 1e3:12.2f}"
            )
        # the sweep index over a multi-sweep file (default encoding): marker chunks only
        p = Path(tmp) / "many.mcap"
        few = frames[: min(len(frames), 6)]
        write(p, few, dyns[: len(few)], sweeps=args.sweeps_for_index)
        t0 = time.perf_counter()
        idx = RecordingReader(p).sweep_index()
        t_idx = time.perf_counter() - t0
        t0 = time.perf_counter()
        (one,) = list(RecordingReader(p).sweeps({args.sweeps_for_index - 1}))
        t_one = time.perf_counter() - t0
        print(
            f"sweep index of {len(idx)} sweeps (open + index): {t_idx * 1e3:.1f} ms "
            f"({t_idx / len(idx) * 1e3:.2f} ms per sweep -> {t_idx / len(idx) * MONTH_SWEEPS:.2f} s for a month)"
        )
        print(f"sweeps({{last}}) on that file (seek, {len(one.frames)} frames): {t_one * 1e3:.1f} ms")


if __name__ == "__main__":
    main()
