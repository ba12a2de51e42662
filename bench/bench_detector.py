"""Detector benchmark: ms per 640×480 frame for each backend, pre- and post-processing included.

    .venv/bin/python bench/bench_detector.py [--onnx PATH ...] [--frames 17] [--repeats 3] [--threads 2]

Backends: the built-in model (``builtin``, batches of 17 frames as perception feeds it, and one
frame at a time) and every ``--onnx`` model (default: the real YOLOX-nano of
``../shared/realdata/models/yolox_nano/`` when it is there), run through
:func:`hcviz.perception.detector.plugins.load_detector`. Frames: the real COCO photos of
``../shared/realdata/coco/`` resized to 640×480 (the Xtion's size), or simulated noise where that
folder is absent. Prints one line per backend and a JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time
from pathlib import Path

import numpy as np

REALDATA = Path(__file__).resolve().parents[2] / "shared" / "realdata"


def frames(n: int) -> tuple[list[np.ndarray], str]:
    import cv2

    files = sorted((REALDATA / "coco").glob("*.jpg"))[:n]
    if files:
        ims = [cv2.resize(cv2.imread(str(f)), (640, 480))[:, :, ::-1].copy() for f in files]
        return ims, f"{len(ims)} real COCO photos resized to 640×480"
    rng = np.random.default_rng(0)
    return [
        rng.integers(0, 255, (480, 640, 3), dtype=np.uint8) for _ in range(n)
    ], f"{n} noise frames 640×480"


def time_backend(detector, images: list[np.ndarray], repeats: int, batch: bool) -> dict:
    from hcviz.perception.detector.base import detect_batch

    run = (
        (lambda: detect_batch(detector, images))
        if batch
        else (lambda: [detector.detect(im) for im in images])
    )
    run()  # warm-up
    wall, cpu = [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        run()
        wall.append((time.perf_counter() - t0) * 1000 / len(images))
        cpu.append((time.process_time() - c0) * 1000 / len(images))
    return {
        "ms_per_frame": round(statistics.median(wall), 1),
        "best_ms": round(min(wall), 1),
        "cpu_ms_per_frame": round(statistics.median(cpu), 1),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    default_onnx = REALDATA / "models" / "yolox_nano" / "yolox_nano.onnx"
    ap.add_argument("--onnx", action="append", type=Path, default=None, help="an ONNX detector (repeatable)")
    ap.add_argument("--frames", type=int, default=17)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()
    import torch

    torch.set_num_threads(args.threads)
    from hcviz.perception.detector.plugins import load_detector

    images, what = frames(args.frames)
    onnx = args.onnx if args.onnx is not None else ([default_onnx] if default_onnx.is_file() else [])
    results: dict[str, dict] = {}
    builtin = load_detector("builtin", threads=args.threads)
    results["builtin (batch 17)"] = time_backend(builtin, images, args.repeats, batch=True)
    results["builtin (one frame at a time)"] = time_backend(builtin, images, args.repeats, batch=False)
    for path in onnx:
        det = load_detector(f"onnx:{path}", threads=args.threads)
        key = f"onnx {path.name} ({det.layout.name} {det.layout.input_hw[1]}×{det.layout.input_hw[0]})"
        results[key] = time_backend(det, images, args.repeats, batch=True)
    print(
        f"frames: {what}; {args.threads} threads; load average {os.getloadavg()[0]:.1f}; "
        f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores"
    )
    for name, r in results.items():
        print(
            f"{name:48s} {r['ms_per_frame']:7.1f} ms/frame (best {r['best_ms']:.1f}, CPU {r['cpu_ms_per_frame']:.1f})"
        )
    print(json.dumps({"frames": what, "threads": args.threads, "results": results}))
    from targetrow import load_average, target_row

    for name, r in results.items():  # DESIGN §6: the detector ≤ 30 ms per frame
        target_row(f"detector {name}, per 640×480 frame (DESIGN §6)", r["ms_per_frame"], 30.0, "ms")
    print(f"load average at the end: {load_average()}")


if __name__ == "__main__":
    main()
