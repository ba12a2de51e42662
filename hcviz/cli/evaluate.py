"""`hcviz evaluate` (scores against the ground truth) and `hcviz experiment` (the paper's
Section V, random offices)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Literal

import tyro
from tyro.conf import Positional

from hcviz.cli.common import (
    check_ranges,
    check_selection,
    input_files,
    load_params,
    warn_partial,
)
from hcviz.cli.follow import follow_run
from hcviz.errors import HcvizError


def evaluate(
    recording: Positional[Path],
    params: Path | None = None,
    preset: Literal["paper", "hcviz"] | None = None,
    window: str | None = None,
    sweeps: int | None = None,
    reference: Path | None = None,
    truth: Path | None = None,
    json_: Annotated[bool, tyro.conf.arg(name="json")] = False,
    allow_partial: bool = False,
    detector: str | None = None,
    topics: str | None = None,
    follow: bool = False,
    idle_timeout: float | None = None,
    store: str = "sqlite",
    robot: str | None = None,
    floor: str | None = None,
) -> None:
    """Run what `process` runs (cached), then score perception, regions and density.

    Exit status: 0 done; 2 bad input; 3 partial result (sweeps in corrupt chunks unreadable; the
    scores cover the sweeps read, `sweeps.unreadable` in the JSON lists the others).

    Args:
        recording: The recording (.mcap).
        params: A parameter file (JSON).
        preset: `paper` (the paper's method, bit for bit; the default) or `hcviz` (tighter, usage-pruned regions, docs/results.md); replaces the params file's `preset`, whose sections apply over its values.
        window: T0,T1 — ISO 8601 times or seconds from the recording's start.
        sweeps: N sweeps chosen the paper's way.
        reference: Reference regions (GeoJSON); default: those of the truth file.
        truth: Ground truth (default: PATH.truth.json beside the recording).
        json_: Print one JSON object.
        allow_partial: Exit 0 on a partial result (batch use); the warning is still printed.
        detector: The detector: `auto` (default: the built-in model for hcviz's simulator recordings, the best pulled COCO model for real data), `builtin`, a pulled model's NAME (hcviz models list) or `onnx:PATH`; default: the params file's perception.detector, else auto.
        topics: Override the discovered topics: `colour=TOPIC,depth=TOPIC,info=TOPIC` (also depth_info, map, joints, waypoint); for ROS bags, rosbag2 and foreign MCAP; replaces the params file's perception.topics.
        follow: The recording is still being written: process each sweep as it completes, score
            once the writer has closed it (the truth file is read then).
        idle_timeout: With --follow: stop following when the recording has not grown for this many seconds.
        store: The memory: `sqlite` (beside the recording) or `postgresql://…` (the recording's part of a PostGIS memory).
        robot: The robot the recording's rows are keyed by in a PostGIS memory (default `robot`).
        floor: The floor the recording's rows are keyed by in a PostGIS memory (default `map`).
    """
    from hcviz.io_util import dumps_json
    from hcviz.memory.open import check_store_spec, shared_part
    from hcviz.workflows.evaluate import evaluate_recording

    p = load_params(params, detector, topics, preset)
    check_selection(window, sweeps)
    check_ranges(idle_timeout=idle_timeout)
    url = check_store_spec(store)
    if follow:
        from hcviz.recording.follow import final_name

        if topics is not None:
            raise HcvizError("--follow reads hcviz's own topics: no --topics")
        follow_run(recording, p, None, idle_timeout_s=idle_timeout, store_url=url, robot=robot, floor=floor)
        recording = final_name(recording) or recording  # a .NAME.part is NAME once complete
    with shared_part(url, recording, robot=robot, floor=floor) as memory:
        result = evaluate_recording(
            recording,
            p,
            window=window,
            sweeps=sweeps,
            reference=reference,
            truth=truth,
            progress=not json_,
            store=memory,
        ).numbers
    if json_:
        print(dumps_json(result, indent=2))
    else:
        from hcviz.workflows.evaluate import format_evaluation

        print(format_evaluation(result))
    warn_partial(result.get("damage"), allow_partial)


def experiment(
    name: Positional[Literal["paper", "random"]],
    out: Path | None = None,
    json_: Annotated[bool, tyro.conf.arg(name="json")] = False,
    days: int | None = None,
    recording: Path | None = None,
    seeds: str = "1,2,3,4,5",
    pattern: Literal["complete", "medium"] = "complete",
) -> None:
    """Reproduce the paper's Section V on the replica office (`paper`), or check its properties on
    random offices (`random`); writes DIR/report.md (with figures for `paper`).

    Args:
        name: `paper` or `random`.
        out: Output folder of the report (default out/paper or out/random).
        json_: Print the report's numbers as one JSON object.
        days: Days simulated when a recording is missing (paper: 30, random: 1).
        recording: `paper` only: use this replica recording instead of recordings/replica.mcap.
        seeds: `random` only: comma-separated world seeds.
        pattern: Pan-tilt pattern of recordings simulated here.
    """
    from hcviz.io_util import dumps_json
    from hcviz.outputs import REPORT_FILES, check_folder
    from hcviz.workflows.experiment import paper_experiment, random_offices_experiment

    out = out or Path(f"out/{name}")
    check_ranges(days=days)
    check_folder(out, REPORT_FILES, inputs=input_files(recording=recording))
    if name == "random":
        result = random_offices_experiment(
            out, seeds=[int(s) for s in seeds.split(",")], days=days or 1, progress=not json_, pattern=pattern
        )
    else:
        result = paper_experiment(
            out, days=days or 30, recording=recording, progress=not json_, pattern=pattern
        )
    if json_:
        print(dumps_json(result, indent=2))
    else:
        print(f"report: {out / 'report.md'}")
