"""`hcviz export`: a run's result for other tools (Foxglove, Rerun, GeoJSON, PNG, Nav2)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import tyro
from tyro.conf import Positional

from hcviz.cli.common import input_files, load_params, say_run


def export(
    recording: Positional[Path],
    format_: Annotated[str, tyro.conf.arg(name="format")] = "foxglove",
    out: Path | None = None,
    params: Path | None = None,
    window: str | None = None,
    sweeps: int | None = None,
    over_time: bool = True,
    allow_partial: bool = False,
    detector: str | None = None,
    topics: str | None = None,
    store: str = "sqlite",
    robot: str | None = None,
    floor: str | None = None,
) -> None:
    """Run what `process` runs (cached), then write the result for other tools: `foxglove` (a sidecar
    MCAP of SceneUpdates and OccupancyGrids to open beside the recording), `rerun` (.rrd),
    `geojson` (regions.geojson) or `png` (a top-down figure).

    Exit status: 0 done; 2 bad input (one line); 3 partial result (as `process`).

    Args:
        recording: The recording (.mcap, ROS bag, rosbag2 folder, KTH rooms).
        format_: `foxglove`, `rerun`, `geojson`, `png` or `nav2` (a folder: a Nav2 costmap-filter
            mask of the regions by kind on the recording's /map, mask.pgm + mask.yaml, and regions.yaml).
        out: The file to write, or a folder for the default name (default: beside the recording,
            REC.hcviz.mcap, REC.hcviz.rrd, REC.regions.geojson, REC.regions.png).
        params: A parameter file, JSON or TOML, checked before anything runs; default: the paper's.
        window: T0,T1 — ISO 8601 times or seconds from the recording's start.
        sweeps: N sweeps chosen the paper's way.
        over_time: Also write the regions and density as they formed, one state per day (foxglove, rerun).
        allow_partial: Exit 0 on a partial result; the warning is still printed.
        detector: The detector: `auto` (default), `builtin`, a pulled model's NAME or `onnx:PATH`.
        topics: Override the discovered topics: `colour=TOPIC,depth=TOPIC,info=TOPIC` (also depth_info, map, joints, waypoint); for ROS bags, rosbag2 and foreign MCAP; replaces the params file's perception.topics.
        store: The memory: `sqlite` (beside the recording) or `postgresql://…` (the recording's part of a PostGIS memory).
        robot: The robot the recording's rows are keyed by in a PostGIS memory (default `robot`).
        floor: The floor the recording's rows are keyed by in a PostGIS memory (default `map`).
    """
    from hcviz.export import build_scene, check_format, output_path, write_scene
    from hcviz.memory.open import check_store_spec, open_memory, shared_part
    from hcviz.workflows.process import run_selection

    fmt = check_format(format_)
    url = check_store_spec(store)
    # refuse an unwritable target, or one hcviz must not write over, before minutes of perception
    target = output_path(recording, fmt, out, input_files(parameter_file=params))
    p = load_params(params, detector, topics)
    with_vp = fmt in ("geojson", "nav2") and p.viewpoints.enabled  # regions as `process` writes them
    with shared_part(url, recording, robot=robot, floor=floor) as memory:
        run = run_selection(
            recording,
            p,
            window=window,
            sweeps=sweeps,
            read_map=fmt in ("png", "nav2"),
            viewpoints=with_vp,
            store=memory,
        )
    ids, report = run.sweep_ids, run.report
    over = open_memory(url, recording, robot=robot, floor=floor, readonly=True)  # the analyses over time
    try:
        scene = build_scene(
            recording,
            over,
            p,
            ids,
            run.index,
            final=run.analysis,
            over_time=over_time and fmt in ("foxglove", "rerun"),
            occupancy=run.occupancy,
        )
    finally:
        over.close()
    if with_vp:
        import dataclasses

        vps = run.viewpoints.by_region() if run.viewpoints is not None else {}
        scene = dataclasses.replace(scene, viewpoints=vps)
    written = write_scene(scene, fmt, target)
    steps = f"{len(scene.final.reasoning.regions)} regions, {len(scene.steps)} steps over time"
    say_run(ids, report, f"{steps} → {written['path']}", allow_partial)
