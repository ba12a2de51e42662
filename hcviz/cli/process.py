"""`hcviz process`, `hcviz viewpoints`, `hcviz query`: a recording through perception and
reasoning, and what is asked of its regions."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Annotated, Any, Literal

import tyro
from tyro.conf import Positional

from hcviz.cli.common import (
    check_ranges,
    check_selection,
    input_files,
    load_params,
    say_run,
    warn_partial,
    ws_url,
)
from hcviz.cli.follow import follow_run
from hcviz.cli.writers import write_outputs, write_region_files
from hcviz.errors import HcvizError


def process(
    recording: Positional[tuple[Path, ...]],
    out: Path,
    params: Path | None = None,
    preset: Literal["paper", "hcviz"] | None = None,
    window: str | None = None,
    sweeps: int | None = None,
    allow_partial: bool = False,
    detector: str | None = None,
    topics: str | None = None,
    follow: bool = False,
    idle_timeout: float | None = None,
    store: str = "sqlite",
    robot: str | None = None,
    floor: str | None = None,
    cluster: str | None = None,
) -> None:
    """Run perception (cached in PATH.hcdb) and reasoning; write DIR/regions.geojson, DIR/summary.json
    and DIR/profiles.csv (each region's occupancy: `region_id, weekday, hour, observed_sweeps,
    presence`; weekday 0 = Monday, presence empty where no sweep observed the region).

    Exit status: 0 done; 2 bad input (one line on stderr); 3 partial result: sweeps in corrupt
    chunks of the recording were unreadable (stderr says how many; the outputs of the sweeps read
    are written all the same).

    Args:
        recording: The recording (.mcap), or `ws://HOST:PORT` (a Foxglove WebSocket stream, recorded
            into DIR/stream-TIME.mcap as it arrives; implies --follow); several (or a folder of .mcap
            files) with `--store postgresql://…` share one memory and give regions per floor
            (DIR/FLOOR/regions.geojson).
        out: Output folder.
        params: A parameter file, JSON or TOML (.toml), checked before anything runs; default: the paper's.
        preset: `paper` (the paper's method, bit for bit; the default) or `hcviz` (tighter, usage-pruned regions, docs/results.md); replaces the params file's `preset`, whose sections apply over its values.
        window: T0,T1 — ISO 8601 times or seconds from the recording's start.
        sweeps: N sweeps chosen the paper's way (spread over waypoints and times of day).
        allow_partial: Exit 0 on a partial result (batch use); the warning is still printed.
        detector: The detector: `auto` (default: the built-in model for hcviz's simulator recordings, the best pulled COCO model for real data), `builtin`, a pulled model's NAME (hcviz models list) or `onnx:PATH`; default: the params file's perception.detector, else auto.
        topics: Override the discovered topics: `colour=TOPIC,depth=TOPIC,info=TOPIC` (also depth_info, map, joints, waypoint); for ROS bags, rosbag2 and foreign MCAP; replaces the params file's perception.topics.
        follow: The recording is still being written (an MCAP growing on disk, or `ws://HOST:PORT`):
            process each sweep as it completes, refresh DIR/ after each, stop when the writer closes the file.
        idle_timeout: With --follow: stop when the recording has not grown for this many seconds
            (default: wait until the writer closes it).
        store: The memory: `sqlite` (PATH.hcdb beside the recording) or `postgresql://USER@HOST:PORT/DB` (a PostGIS memory several robots and processes share).
        robot: The robot the recordings' rows are keyed by in a PostGIS memory (default `robot`).
        floor: The floor the recordings' rows are keyed by in a PostGIS memory (default: the recording's map frame).
        cluster: Run perception on Dask workers that write into the PostGIS memory: `local:N` (N worker processes here) or a scheduler `tcp://HOST:PORT`.
    """
    from hcviz.memory.open import check_store_spec, shared_part
    from hcviz.outputs import PROCESS_FILES, check_folder
    from hcviz.workflows.fleet import expand_recordings
    from hcviz.workflows.process import run_selection

    p = load_params(
        params, detector, topics, preset
    )  # validate every value before anything is read or computed
    url = check_store_spec(store)
    check_ranges(idle_timeout=idle_timeout)
    check_folder(out, PROCESS_FILES, inputs=input_files(recording=list(recording), parameter_file=params))
    if not recording:
        raise HcvizError("process: give a recording (or several, with --store postgresql://…)")
    first = recording[0]
    if follow or ws_url(first):
        if window is not None or sweeps is not None or topics is not None:
            raise HcvizError("--follow takes every sweep as it arrives: no --window, --sweeps or --topics")
        if len(recording) != 1 or cluster is not None:
            raise HcvizError("--follow takes one recording (no --cluster)")
        run = follow_run(first, p, out, idle_timeout_s=idle_timeout, store_url=url, robot=robot, floor=floor)
        shown: Any = ws_url(first) or first
    else:
        recordings = expand_recordings(recording)
        if not recordings:
            raise HcvizError("process: give a recording (or several, with --store postgresql://…)")
        if cluster is not None:
            _perceive_on_cluster(recordings, p, url, cluster, window, sweeps, robot, floor)
        if len(recordings) != 1 or len(recording) != 1:
            _process_many(recordings, p, url, out, window, sweeps, robot, floor, allow_partial)
            return
        (shown,) = recordings
        with shared_part(url, shown, robot=robot, floor=floor) as memory:
            run = run_selection(
                shown,
                p,
                window=window,
                sweeps=sweeps,
                viewpoints=p.viewpoints.enabled,
                profiles=True,
                store=memory,
            )
    ids, report, analysis = run.sweep_ids, run.report, run.analysis
    write_outputs(out, shown, p, run)
    choice = getattr(report, "detector", None)
    regions = f"{analysis.summary['regions']['generated']} regions → {out / 'regions.geojson'}"
    say_run(ids, report, regions + (f"; {choice.line()}" if choice is not None else ""), allow_partial)


def _perceive_on_cluster(
    recordings: list[Path],
    p: Any,
    url: str | None,
    cluster: str,
    window: str | None,
    sweeps: int | None,
    robot: str | None,
    floor: str | None,
) -> None:
    """`process --cluster`: perception of the recordings' (selected) sweeps on Dask workers; the
    analysis that follows finds them stored."""
    from hcviz.recording.open import open_recording
    from hcviz.workflows.cluster import parse_cluster, process_on_cluster
    from hcviz.workflows.sweeps import select_sweeps

    parse_cluster(cluster)
    if url is None:
        raise HcvizError("--cluster: the workers write into a shared memory; give --store postgresql://…")
    for rec in recordings:
        reader = open_recording(rec, topics=p.perception.topics or None)
        ids = select_sweeps(reader.sweep_index(), window=window, sweeps=sweeps)
        rec_floor = floor or str(getattr(reader, "map_frame", "") or "map")
        report = process_on_cluster(rec, p, url, cluster, sweep_ids=ids, robot=robot, floor=rec_floor)
        print(
            f"{rec}: {report.processed} sweeps on {cluster}, {report.skipped} cached ({report.seconds:.1f} s)"
        )


def _process_many(
    recordings: list[Path],
    p: Any,
    url: str | None,
    out: Path,
    window: str | None,
    sweeps: int | None,
    robot: str | None,
    floor: str | None,
    allow_partial: bool,
) -> None:
    """`process` of several recordings into one PostGIS memory: regions, profiles and
    viewpoints per floor."""
    from hcviz.outputs import PROCESS_FILES, check_folder
    from hcviz.workflows.fleet import process_fleet

    if url is None:
        raise HcvizError("several recordings share one memory only with --store postgresql://…")
    if window is not None or sweeps is not None:
        raise HcvizError("--window / --sweeps select sweeps of one recording; give one recording")
    reports, floors = process_fleet(recordings, p, url, robot=robot, floor=floor)
    for res in floors:
        d = out / (re.sub(r"[^A-Za-z0-9._-]+", "_", res.floor) or "_")
        head = {
            "floor": res.floor,
            "recordings": [{"recording": r, "robot": b, "floor": f} for r, b, f in res.recordings],
        }
        check_folder(d, PROCESS_FILES, inputs=input_files(recording=recordings))
        write_region_files(d, head, p, res.analysis, res.viewpoints, res.profiles)
        print(
            f"floor {res.floor}: {len(res.recordings)} recordings, {len(res.analysis.sweep_ids)} sweeps: "
            f"{res.analysis.summary['regions']['generated']} regions → {d / 'regions.geojson'}"
        )
    processed = sum(r.processed for r in reports)
    print(
        f"{len(recordings)} recordings: {processed} sweeps processed, {sum(r.skipped for r in reports)} cached"
    )
    damage = "; ".join(f"{rec}: {r.damage_line()}" for rec, r in zip(recordings, reports) if r.partial)
    warn_partial(damage, allow_partial)


def viewpoints(
    recording: Positional[Path],
    params: Path | None = None,
    window: str | None = None,
    sweeps: int | None = None,
    json_: Annotated[bool, tyro.conf.arg(name="json")] = False,
    out: Path | None = None,
    detector: str | None = None,
    topics: str | None = None,
) -> None:
    """Where to watch each region from: the best robot poses per region and a greedy set of poses
    that sees every region, on the recording's occupancy map (/map), reachable from its waypoints.

    Runs what `process` runs (cached), then casts rays against the map's walls and furniture. A
    pose is [x, y, yaw, visible_fraction]: map metres, the camera's viewing direction (radians,
    counter-clockwise from +x; the pan-tilt head pans, the base's heading is free), and the
    fraction of the region's area one view of the camera's horizontal field of view sees. The
    robot, the camera and the search are the params file's `viewpoints` section.

    Args:
        recording: The recording (needs /map).
        params: A parameter file, JSON or TOML (.toml); its `viewpoints` section (robot_radius,
            camera_range, min_range, hfov_deg, grid_step, sample_step, yaw_step_deg, per_region,
            min_separation, cover_fraction, see_over_tables, outside_regions).
        window: T0,T1 — ISO 8601 times or seconds from the recording's start.
        sweeps: N sweeps chosen the paper's way.
        json_: Print one JSON object (regions with their viewpoints, the cover, the parameters).
        out: Also write that JSON object to this file.
        detector: `auto` (default), `builtin`, a pulled model's NAME or `onnx:PATH`.
        topics: Override the discovered topics (as for `process`).
    """
    from hcviz.analysis.viewpoints import viewpoint_lines
    from hcviz.io_util import atomic_write_text, dumps_json
    from hcviz.outputs import VIEWPOINTS, check_file
    from hcviz.workflows.process import run_selection

    p = load_params(params, detector, topics)
    if not p.viewpoints.enabled:
        raise HcvizError(f"{params}: viewpoints.enabled is false")
    if out is not None:
        check_file(out, VIEWPOINTS, inputs=input_files(recording=recording, parameter_file=params))
    run = run_selection(recording, p, window=window, sweeps=sweeps, viewpoints=True)
    if run.viewpoints is None:
        raise HcvizError(f"{recording}: no occupancy map (/map): viewpoints need one")
    report = {"recording": str(recording), "selected_sweeps": len(run.sweep_ids), **run.viewpoints.to_dict()}
    if out is not None:
        atomic_write_text(Path(out), dumps_json(report, indent=2) + "\n")
    if json_:
        print(dumps_json(report, indent=2))
        return
    for line in [*run.viewpoints.notes, *viewpoint_lines(run.viewpoints)]:
        print(line)


def query(
    recording: Positional[Path],
    region: str,
    at: str,
    params: Path | None = None,
    window: str | None = None,
    sweeps: int | None = None,
    json_: Annotated[bool, tyro.conf.arg(name="json")] = False,
    detector: str | None = None,
    topics: str | None = None,
) -> None:
    """When is a region used? Run what `process` runs (cached), then print, for region R at a time,
    the periodic model's probability that someone is there, and the observed presence of that
    weekday and hour with its counts (sweeps that observed the region, sweeps with someone present).

    Args:
        recording: The recording (.mcap, ROS bag, rosbag2 folder, KTH rooms).
        region: The region's id (as in regions.geojson).
        at: The time, ISO 8601 (UTC unless it names a zone), e.g. 2026-03-04T10:30.
        params: A parameter file (its `profiles` section sets the rule, the model and the local time).
        window: T0,T1 — the sweeps the profile is made from (default: all).
        sweeps: N sweeps chosen the paper's way.
        json_: Print one JSON object.
        detector: The detector: `auto` (default), `builtin`, a pulled model's NAME or `onnx:PATH`.
        topics: Override the discovered topics (as `process`).
    """
    from hcviz.analysis.profiles import parse_at
    from hcviz.io_util import dumps_json
    from hcviz.workflows.process import run_selection

    p = load_params(params, detector, topics)
    t = parse_at(at)  # a bad time is one line before anything is read
    if not str(region).strip():
        raise HcvizError("--region: give a region id")
    check_selection(window, sweeps)
    run = run_selection(recording, p, window=window, sweeps=sweeps, profiles=True, progress=not json_)
    answer = run.profiles.region(region).at(t)
    if json_:
        print(dumps_json(answer, indent=2))
        return
    seen = (
        f"observed {answer['presence']:.0%} present"
        if answer["presence"] is not None
        else "never observed (unknown)"
    )
    predicted = "unknown" if answer["predicted"] is None else f"{answer['predicted']:.2f}"
    print(
        f"region {answer['region_id']} at {answer['time']} ({answer['weekday_name']} {answer['hour']:02d}h): "
        f"predicted {predicted}; {answer['weekday_name']} {answer['hour']:02d}h {seen} "
        f"({answer['present_sweeps']} of {answer['observed_sweeps']} observing sweeps)"
    )
