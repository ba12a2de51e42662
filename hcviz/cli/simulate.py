"""`hcviz simulate`: an office simulated into a recording and its ground truth."""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from hcviz.cli.common import (
    check_ranges,
    input_files,
)


def simulate(
    world: str = "replica",
    days: int = 30,
    out: Path = Path("recordings/replica.mcap"),
    seed: int = 0,
    pattern: Literal["complete", "medium"] = "complete",
    width: int = 640,
    height: int = 480,
    sweeps_per_day: int | None = None,
    max_sweeps: int | None = None,
    workers: int = 2,
    depth_encoding: Literal["raw16", "png", "raw32"] = "raw16",
    color_encoding: Literal["jpeg", "raw"] = "jpeg",
) -> None:
    """Simulate an office and write PATH.mcap (ROS 2 messages) and PATH.truth.json.

    Args:
        world: `replica` (the paper's office), `random:SEED` (a generated office floor), or a world file.
        days: Days of patrol to simulate.
        out: The recording to write (.mcap); the ground truth goes beside it as .truth.json.
        seed: Seed of every random draw (same seed, same truth, same pixels).
        pattern: Pan-tilt pattern: `complete` (51 frames) or `medium` (17 frames).
        width: Image width (the Xtion gives 640).
        height: Image height (the Xtion gives 480).
        sweeps_per_day: Sweeps a day (default: the world's patrol, 24 for the replica).
        max_sweeps: Stop after this many sweeps (for quick looks).
        workers: Rendering processes.
        depth_encoding: `raw16` (Image 16UC1, mm; the MCAP chunks are compressed), `png`
            (CompressedImage, 16-bit PNG, mm) or `raw32` (Image 32FC1, m).
        color_encoding: `jpeg` (CompressedImage, quality 90) or `raw` (Image rgb8).
    """
    from hcviz.io_util import dumps_json
    from hcviz.sim.simulate import simulate as run

    check_ranges(days=days, seed=seed, width=width, height=height, workers=workers)
    check_ranges(sweeps_per_day=sweeps_per_day, max_sweeps=max_sweeps)
    check_simulation_outputs(
        Path(out),
        world,
        days,
        pattern,
        width,
        height,
        sweeps_per_day,
        max_sweeps,
        (color_encoding, depth_encoding),
    )
    summary = run(
        world,
        days,
        Path(out),
        seed=seed,
        pattern=pattern,
        width=width,
        height=height,
        sweeps_per_day=sweeps_per_day,
        workers=workers,
        progress=True,
        max_sweeps=max_sweeps,
        depth_encoding=depth_encoding,
        color_encoding=color_encoding,
    )
    print(dumps_json(summary, indent=2, default=str))


SIM_BYTES_PER_PIXEL = {"jpeg": 0.1, "raw": 3.0, "raw16": 0.4, "png": 0.6, "raw32": 2.0}
"""A simulated frame's bytes per pixel in the recording, by encoding (a low estimate)."""


def check_simulation_outputs(
    out: Path,
    world: str,
    days: int,
    pattern: str,
    width: int,
    height: int,
    sweeps_per_day: int | None,
    max_sweeps: int | None,
    encodings: tuple[str, str] = ("jpeg", "raw16"),
) -> None:
    """The recording and its truth file may be written (new files, or the simulator's own
    recording and its truth) with room for about the recording's size, before any rendering."""
    from hcviz.outputs import Output, check_file, truth_of
    from hcviz.recording.provenance import written_by_simulator

    sweeps = days * (sweeps_per_day or 24)
    sweeps = min(sweeps, max_sweeps) if max_sweeps is not None else sweeps
    per_pixel = sum(SIM_BYTES_PER_PIXEL[e] for e in encodings)
    need = int(sweeps * (51 if pattern == "complete" else 17) * width * height * per_pixel)
    inputs = input_files(world_file=world if Path(world).is_file() else None)
    simulation = Output("a recording of hcviz's simulator", written_by_simulator, suffixes=(".mcap",))
    check_file(out, simulation, inputs=inputs, need_bytes=max(need, 1 << 20))
    check_file(out.with_suffix(".truth.json"), truth_of(out), inputs=inputs)
