"""Detector-training benchmark: augmentation ms per image and seconds per training step (at the
batch sizes given; the default is that of ``train-detector``), float32 and (where the CPU supports
it) bfloat16 autocast, on real training frames.

    .venv/bin/python bench/bench_training.py [--steps 60] [--frames 48] [--batch-sizes 12,24]

The frames are the first training chunk (world ``random:1000``), rendered into the detector's
frame cache when missing. Prints its figures.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
import torch


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=60, help="timed training steps per precision")
    ap.add_argument("--frames", type=int, default=48, help="training frames to load or render")
    ap.add_argument(
        "--batch-sizes", default=None, help="comma-separated crops per step (default: train-detector's)"
    )
    args = ap.parse_args()

    from hcviz.training.data import build_training_set
    from hcviz.training.train import BATCH_SIZE, augment, bf16_available, noise_bank, train_model

    batch_sizes = [int(b) for b in args.batch_sizes.split(",")] if args.batch_sizes else [BATCH_SIZE]

    torch.set_num_threads(2)
    cache = Path(tempfile.gettempdir()) / "hcviz-detector-cache"
    t = time.perf_counter()
    images, labels = build_training_set(cache, args.frames, workers=1, chunk_frames=48)
    print(f"{len(images)} training frames ready in {time.perf_counter() - t:.1f} s")

    rng = np.random.default_rng(0)
    bank = noise_bank(rng)
    n = 600
    t = time.perf_counter()
    for i in range(n):
        augment(images[i % len(images)], labels[i % len(images)], rng, (224, 160), bank)
    print(
        f"augmentation (zoom-crop 224x160, flip, colour LUT, blur, noise): "
        f"{(time.perf_counter() - t) / n * 1000:.2f} ms per image"
    )

    precisions = ["fp32"] + (["bf16"] if bf16_available() else [])
    if len(precisions) == 1:
        print("bf16: not supported natively on this CPU (skipped)")
    warm = 10
    for precision in precisions:
        for batch in batch_sizes:
            common = {"minutes": 1, "precision": precision, "batch_size": batch, "log": lambda *_: None}
            _, short = train_model(images, labels, steps=warm, **common)
            _, full = train_model(images, labels, steps=warm + args.steps, **common)
            per = (full["train_seconds"] - short["train_seconds"]) / args.steps
            print(
                f"training step ({precision}, batch {batch}, 224x160 crops, 2 threads): {per:.3f} s "
                f"-> {int(3600 / per)} steps per hour, {batch / per:.0f} crops per second"
            )


if __name__ == "__main__":
    main()
