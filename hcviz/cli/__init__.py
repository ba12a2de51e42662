"""The one hcviz entry point: `hcviz <command> --help` documents each command."""

from __future__ import annotations

import re
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Literal

import tyro
from tyro.conf import Positional

from hcviz.assets import DETECTOR_DIR
from hcviz.errors import HcvizError

DEMO_RECORDING = Path("recordings/demo.mcap")
DEMO_DAYS = 2
DEMO_PATTERN: Literal["complete", "medium"] = "complete"
EXIT_PARTIAL = 3
"""Exit status of `process`/`evaluate` when sweeps of the recording were unreadable (corrupt
chunks): the outputs of the sweeps that could be read are written all the same."""


class PartialResult(Exception):
    """Raised by a command after writing its outputs when part of the recording was unreadable."""


def _partial(line: str | None, allow: bool) -> None:
    """Say on stderr what could not be read (``line``); raise PartialResult unless ``allow``."""
    if not line:
        return
    tail = "" if allow else f" (exit status {EXIT_PARTIAL}; --allow-partial for 0)"
    print(f"hcviz: warning: {line}; results cover the sweeps that could be read{tail}", file=sys.stderr)
    if not allow:
        raise PartialResult(line)


def _params(
    path: Path | None, detector: str | None = None, topics: str | None = None, preset: str | None = None
):
    """The parameters of a run: the file's (JSON, or TOML by suffix), validated field by field, or
    the paper's. A bad file raises one line, ``PATH: section.name: what is wrong``. ``detector``
    (``--detector``) replaces ``perception.detector``; the detector's identity is computed here, so
    a missing ONNX file is one line before anything is read. ``topics`` (``--topics``) replaces
    ``perception.topics``. ``preset`` (``--preset``) replaces the file's ``preset``: the file's
    sections apply over its values."""
    import dataclasses

    from hcviz.errors import ParamsError
    from hcviz.params import Params, perception_hash, preset_params, with_topics

    if path is None:
        p = Params() if preset is None else preset_params(preset)
    else:
        p = Params.from_json(path, preset)
    if detector is not None:
        try:
            p = dataclasses.replace(p, perception=dataclasses.replace(p.perception, detector=detector))
        except ParamsError as exc:
            raise ParamsError(f"--detector: {exc}") from None
    if topics is not None:
        try:
            p = with_topics(p, topics)
        except ParamsError as exc:
            raise ParamsError(f"--topics: {exc}") from None
    perception_hash(p.perception)
    return p


def _check_selection(window: str | None, sweeps: int | None) -> None:
    """Validate `--window` / `--sweeps` before anything is read from the recording."""
    from hcviz.workflows.sweeps import select_sweeps

    select_sweeps([], window=window, sweeps=sweeps)


RANGES: dict[str, tuple[type, dict[str, float]]] = {
    "port": (int, {"ge": 0, "le": 65535}),
    "width": (int, {"ge": 16, "le": 4096}),
    "height": (int, {"ge": 16, "le": 4096}),
    "days": (int, {"ge": 1, "le": 3660}),
    "sweeps_per_day": (int, {"ge": 1, "le": 1440}),
    "max_sweeps": (int, {"ge": 1, "le": 1_000_000}),
    "workers": (int, {"ge": 1, "le": 256}),
    "threads": (int, {"ge": 1, "le": 1024}),
    "seed": (int, {"ge": 0, "le": 2**32 - 1}),
    "trials": (int, {"ge": 1, "le": 1_000_000}),
    "folds": (int, {"ge": 2, "le": 10_000}),
    "report_every": (int, {"ge": 1, "le": 1_000_000}),
    "steps": (int, {"ge": 1, "le": 100_000_000}),
    "batch_size": (int, {"ge": 1, "le": 4096}),
    "extra_weight": (float, {"ge": 0.0, "le": 1e6}),
    "rate": (float, {"gt": 0.0, "le": 1e6}),
    "max_gap": (float, {"gt": 0.0, "le": 1e9}),
    "idle_timeout": (float, {"gt": 0.0, "le": 1e9}),
    "minutes": (float, {"gt": 0.0, "le": 1e6}),
    "threshold": (float, {"ge": 0.0, "le": 1.0}),
}
"""The sane range of each numeric option (by parameter name), checked up front by :func:`_check_ranges`:
a port, image sizes a camera gives (16..4096 pixels), counts that fit a machine."""


def _check_ranges(**values: Any) -> None:
    """One line ``--name: what is wrong`` for the first option outside its :data:`RANGES` (None: not given)."""
    from hcviz.errors import ParamsError
    from hcviz.params import check_value

    for name, value in values.items():
        if value is None:
            continue
        kind, bounds = RANGES[name]
        _, problem = check_value(kind, bounds, value)
        if problem:
            raise ParamsError(f"--{name.replace('_', '-')}: {problem}")


def _inputs(**given: Any) -> list[tuple[Any, str]]:
    """A command's input files as :func:`hcviz.outputs.check_file` takes them: ``(path, what)``,
    lists flattened (``recording=[a, b]``, ``params=p``)."""
    out: list[tuple[Any, str]] = []
    for what, value in given.items():
        for path in value if isinstance(value, (list, tuple)) else [value]:
            if path is not None and not _ws_url(path):
                out.append((path, f"the {what.replace('_', ' ')}"))
    return out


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

    _check_ranges(days=days, seed=seed, width=width, height=height, workers=workers)
    _check_ranges(sweeps_per_day=sweeps_per_day, max_sweeps=max_sweeps)
    _check_simulation_outputs(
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


def _check_simulation_outputs(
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
    inputs = _inputs(world_file=world if Path(world).is_file() else None)
    simulation = Output("a recording of hcviz's simulator", written_by_simulator, suffixes=(".mcap",))
    check_file(out, simulation, inputs=inputs, need_bytes=max(need, 1 << 20))
    check_file(out.with_suffix(".truth.json"), truth_of(out), inputs=inputs)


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

    p = _params(params, detector, topics, preset)  # validate every value before anything is read or computed
    url = check_store_spec(store)
    _check_ranges(idle_timeout=idle_timeout)
    check_folder(out, PROCESS_FILES, inputs=_inputs(recording=list(recording), parameter_file=params))
    if not recording:
        raise HcvizError("process: give a recording (or several, with --store postgresql://…)")
    first = recording[0]
    if follow or _ws_url(first):
        if window is not None or sweeps is not None or topics is not None:
            raise HcvizError("--follow takes every sweep as it arrives: no --window, --sweeps or --topics")
        if len(recording) != 1 or cluster is not None:
            raise HcvizError("--follow takes one recording (no --cluster)")
        run = _follow(first, p, out, idle_timeout_s=idle_timeout, store_url=url, robot=robot, floor=floor)
        shown: Any = _ws_url(first) or first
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
    print(
        f"{len(ids)} sweeps ({report.processed} processed, {report.skipped} cached): "
        f"{analysis.summary['regions']['generated']} regions → {out / 'regions.geojson'}"
        + (f"; {choice.line()}" if choice is not None else "")
    )
    _partial(report.damage_line(), allow_partial)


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

    p = _params(params, detector, topics)
    if not p.viewpoints.enabled:
        raise HcvizError(f"{params}: viewpoints.enabled is false")
    if out is not None:
        check_file(out, VIEWPOINTS, inputs=_inputs(recording=recording, parameter_file=params))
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

    p = _params(params, detector, topics)
    t = parse_at(at)  # a bad time is one line before anything is read
    if not str(region).strip():
        raise HcvizError("--region: give a region id")
    _check_selection(window, sweeps)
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
        check_folder(d, PROCESS_FILES, inputs=_inputs(recording=recordings))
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
    _partial(damage, allow_partial)


def _ws_url(recording: Path | str) -> str | None:
    """The ``ws://HOST:PORT`` URL a recording argument names (a Path folds ``//``), else None."""
    text = str(recording)
    for scheme in ("ws", "wss"):
        if text.startswith(f"{scheme}:/"):
            return f"{scheme}://" + text[len(scheme) + 1 :].lstrip("/")
    return None


FOLLOW_APPEAR_S = 10.0
"""``--follow`` waits this long for a recording (or the ``.NAME.part`` its writer makes) to appear."""


def _appears(path: Path, timeout_s: float) -> bool:
    """Whether ``path`` or its writer's ``.NAME.part`` exists within ``timeout_s`` seconds."""
    import time

    deadline = time.monotonic() + timeout_s
    while True:
        if path.exists() or path.with_name(f".{path.name}.part").exists():
            return True
        if time.monotonic() >= deadline:
            return False
        time.sleep(0.1)


def _follow(
    recording: Path,
    params: Any,
    out: Path | None,
    *,
    idle_timeout_s: float | None = None,
    store_url: str | None = None,
    robot: str | None = None,
    floor: str | None = None,
) -> Any:
    """`process --follow`: perception of each sweep as it completes in a growing MCAP, ``out``/
    refreshed after each (atomically; nothing written when ``out`` is None). ``store_url``: a PostGIS
    memory, the recording's part of it (keyed by its final name, ``robot`` and ``floor``) is
    written instead of the SQLite store beside it."""
    import threading
    from types import SimpleNamespace

    from hcviz.memory.open import shared_part
    from hcviz.recording.follow import final_name
    from hcviz.workflows.follow import follow_recording
    from hcviz.workflows.process import ProcessReport

    url = _ws_url(recording)
    shown = url or recording  # what summary.json names as the recording
    writer_alive = None
    stop = threading.Event()
    stream = None
    if url is not None:  # recorded into DIR/stream-TIME.mcap (kept: a second open is a file's)
        stream = _StreamRecording(url, (out or Path("recordings")) / _stream_name())
        recording, writer_alive = stream.path, stream.alive
    elif not _appears(Path(recording), FOLLOW_APPEAR_S):
        raise HcvizError(f"{recording}: no such recording (waited {FOLLOW_APPEAR_S:.0f} s for it to appear)")

    def on_analysis(analysis: Any, ids: list[int]) -> None:
        partial = SimpleNamespace(report=ProcessReport(len(ids), 0, 0, ids), analysis=analysis, sweep_ids=ids)
        if out is not None:
            write_outputs(out, shown, params, partial)

    def on_status(st: Any) -> None:
        print(
            f"hcviz: {st.done} sweeps through perception, {st.queued} queued, {st.behind_s:.0f} s behind"
            + ("" if st.live else " (recording closed)"),
            file=sys.stderr,
            flush=True,
        )

    print(f"hcviz: following {recording} (until its writer closes it)", file=sys.stderr, flush=True)
    key = final_name(Path(recording)) or Path(recording)
    try:
        with shared_part(store_url, key, robot=robot, floor=floor) as memory:
            run = follow_recording(
                Path(recording),
                params,
                writer_alive=writer_alive,
                stop_event=stop,
                on_analysis=on_analysis if out is not None else None,
                on_status=on_status,
                idle_timeout_s=idle_timeout_s,
                with_outputs=out is not None,
                store=memory,
            )
    finally:
        stop.set()
        if stream is not None:
            stream.stop()
    if stream is not None and stream.error is not None and not run.sweep_ids:
        raise stream.error
    return run


def _stream_name() -> str:
    from datetime import UTC, datetime

    return f"stream-{datetime.now(UTC).strftime('%Y%m%dT%H%M%SZ')}.mcap"


class _StreamRecording:
    """A Foxglove WebSocket stream recorded into ``path`` by ``hcviz.live.client.record_stream`` in
    a thread (what `process --follow ws://…` and `view ws://…` follow)."""

    def __init__(self, url: str, path: Path, *, say_errors: bool = False) -> None:
        import threading

        from hcviz.live.client import record_stream

        self.url, self.path = url, Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.error: HcvizError | None = None
        self._stop = threading.Event()

        def run() -> None:
            try:
                record_stream(url, self.path, self._stop)
            except HcvizError as exc:
                self.error = exc
                if say_errors:  # the app keeps running: the error is said here
                    print(f"hcviz: error: {exc}", file=sys.stderr, flush=True)

        self._thread = threading.Thread(target=run, name="hcviz-record-stream", daemon=True)
        self._thread.start()
        print(f"hcviz: recording {url} into {self.path}", file=sys.stderr, flush=True)

    def alive(self) -> bool:
        return self._thread.is_alive()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=30)


def write_outputs(out: Path, recording: Any, params: Any, run: Any) -> None:
    """DIR/regions.geojson, DIR/profiles.csv and DIR/summary.json of a run (:func:`write_region_files`)."""
    report = run.report
    params = getattr(run, "params", None) or params  # the detector made concrete for the recording
    head = {
        "recording": str(recording),
        "selected_sweeps": run.sweep_ids,
        "processed": report.processed,
        "cached": report.skipped,
        "error": report.error,
        "unreadable_sweeps": report.unreadable,
        "detector": _detector_summary(getattr(report, "detector", None), params),
    }
    write_region_files(
        out, head, params, run.analysis, getattr(run, "viewpoints", None), getattr(run, "profiles", None)
    )


def _detector_summary(choice: Any, params: Any) -> dict[str, Any]:
    """``summary.json``'s ``detector``: the spec that ran, as asked, why, and its identity."""
    from hcviz.perception.detector.plugins import detector_identity_for, extra_classes_for

    pp = params.perception
    spec = pp.detector
    out = choice.to_dict() if choice is not None else {"spec": spec, "requested": spec, "reason": "as asked"}
    out["identity"] = detector_identity_for(spec, pp.detector_classes, extra_classes_for(pp))
    return out


def write_region_files(
    out: Path, head: dict[str, Any], params: Any, analysis: Any, viewpoints: Any, profiles: Any
) -> None:
    """DIR/regions.geojson (each region with its best viewpoints), DIR/profiles.csv (when
    ``profiles``) and DIR/summary.json (``head``, the analysis' summary, the profiles' and
    viewpoints' summaries, the parameters), each written atomically."""
    from hcviz.analysis import reasoning_to_geojson, write_geojson
    from hcviz.io_util import atomic_write_text, dumps_json

    out.mkdir(parents=True, exist_ok=True)
    # each region's best viewpoints (an empty list per region when the recording has no map)
    vps = (viewpoints.by_region() if viewpoints is not None else {}) if params.viewpoints.enabled else None
    from hcviz.analysis.objects import objects_by_region, office_objects

    objects = objects_by_region(office_objects(analysis.observations), analysis.reasoning.regions)
    write_geojson(out / "regions.geojson", reasoning_to_geojson(analysis.reasoning, vps, objects))
    if profiles is not None:
        atomic_write_text(out / "profiles.csv", profiles.to_csv())
    summary = {
        **head,
        **analysis.summary,
        "objects": {
            "in_regions": sum(len(v) for k, v in objects.items() if k),
            "outside_regions": [o.to_dict() for o in objects[""]],
        },
        **({"profiles": profiles.summary()} if profiles is not None else {}),
        "params": params.to_dict(),
    }
    if viewpoints is not None:
        vp = viewpoints.to_dict()
        summary["viewpoints"] = {k: vp[k] for k in ("cover", "covered_fraction", "notes")}
    atomic_write_text(out / "summary.json", dumps_json(summary, indent=2))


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
    target = output_path(recording, fmt, out, _inputs(parameter_file=params))
    p = _params(params, detector, topics)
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
    print(
        f"{len(ids)} sweeps ({report.processed} processed, {report.skipped} cached): "
        f"{len(scene.final.reasoning.regions)} regions, {len(scene.steps)} steps over time → {written['path']}"
    )
    _partial(report.damage_line(), allow_partial)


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

    p = _params(params, detector, topics, preset)
    _check_selection(window, sweeps)
    _check_ranges(idle_timeout=idle_timeout)
    url = check_store_spec(store)
    if follow:
        from hcviz.recording.follow import final_name

        if topics is not None:
            raise HcvizError("--follow reads hcviz's own topics: no --topics")
        _follow(recording, p, None, idle_timeout_s=idle_timeout, store_url=url, robot=robot, floor=floor)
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
    _partial(result.get("damage"), allow_partial)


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
    _check_ranges(days=days)
    check_folder(out, REPORT_FILES, inputs=_inputs(recording=recording))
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


def view(
    recording: Annotated[Path | None, tyro.conf.Positional, tyro.conf.arg(metavar="[RECORDING]")] = None,
    host: str = "127.0.0.1",
    port: int = 8080,
    params: Path | None = None,
    preset: Literal["paper", "hcviz"] | None = None,
    params_dir: Path | None = None,
    detector: str | None = None,
    topics: str | None = None,
    follow: bool = False,
    store: str = "sqlite",
    robot: str | None = None,
    floor: str | None = None,
) -> None:
    """Open the app on a recording (perception runs live in the background).

    The page needs the per-run access token that the printed URL carries (a page without it, or a
    websocket from another origin, is refused; docs/security.md).

    Args:
        recording: The recording (.mcap; one still being written is followed live), or
            `ws://HOST:PORT`: a Foxglove WebSocket stream, recorded into recordings/stream-TIME.mcap
            as it arrives and followed. With `--store postgresql://…` it may be left out: the
            app then shows `--floor` of the memory.
        host: Interface to bind (loopback unless told otherwise; 0.0.0.0 for a demo room, the token
            is still needed).
        port: Port; a busy port is an error, 0 takes any free port.
        params: A parameter file to start from.
        preset: `paper` (the paper's method, bit for bit; the default) or `hcviz` (tighter, usage-pruned regions, docs/results.md); replaces the params file's `preset`, whose sections apply over its values.
        params_dir: The one folder the app saves and loads parameter files in, by name (default:
            the recording's folder).
        detector: The detector perception runs with: `auto` (the built-in model for hcviz's
            simulator recordings, the best pulled COCO model for real data), `builtin`, a pulled
            model's NAME or `onnx:PATH` (default: the params file's perception.detector, else auto);
            the page's Detector dropdown switches it.
        topics: Override the discovered topics: `colour=TOPIC,depth=TOPIC,info=TOPIC` (also depth_info, map, joints, waypoint); for ROS bags, rosbag2 and foreign MCAP; replaces the params file's perception.topics.
        follow: Follow the recording as it is written until its writer closes it (a file without
            MCAP footer written to in the last two minutes is followed without it).

        store: The memory: `sqlite` (beside the recording) or `postgresql://…`: the recording's floor
            of a PostGIS memory, with every robot's and recording's sweeps of it and a
            robot/recording filter in the page.
        robot: The robot the recording's rows are keyed by in a PostGIS memory (default `robot`).
        floor: The floor the recording's rows are keyed by in a PostGIS memory (default: the
            recording's map frame); without a recording, the floor shown (may be left out when
            the memory has one).
    """
    from hcviz.app.server import serve

    p = _params(params, detector, topics, preset)
    _check_ranges(port=port)
    if params_dir is not None and not Path(params_dir).is_dir():
        raise HcvizError(f"{params_dir}: --params-dir is not a folder")
    url = None if recording is None else _ws_url(recording)
    if url is not None:
        _view_stream(url, p, host=host, port=port, params_dir=params_dir)
        return
    source = None
    if follow and store != "sqlite":
        raise HcvizError(
            "view --follow writes the SQLite store beside the recording; for a PostGIS memory run `process REC --follow --store URL` and `view --store URL`"
        )
    if follow and recording is not None:
        from hcviz.app.live_source import LiveRecordingSource

        source = LiveRecordingSource(Path(recording))  # until its writer closes it
    serve(
        None if recording is None else Path(recording),
        host=host,
        port=port,
        params=p,
        block=True,
        params_dir=params_dir,
        topics=p.perception.topics or None,
        source=source,
        store=store,
        robot=robot,
        floor=floor,
    )


def _view_stream(url: str, params: Any, **serve_options: Any) -> None:
    """`view ws://HOST:PORT`: the stream recorded into recordings/stream-TIME.mcap as it arrives,
    the app following that file."""
    from hcviz.app.live_source import LiveRecordingSource
    from hcviz.app.server import serve

    stream = _StreamRecording(url, Path("recordings") / _stream_name(), say_errors=True)
    try:
        source = LiveRecordingSource(stream.path, writer_alive=stream.alive)
        serve(stream.path, params=params, block=True, source=source, **serve_options)
    finally:
        stream.stop()


def demo(
    host: str = "127.0.0.1",
    port: int = 8080,
    recording: Path = DEMO_RECORDING,
    days: int = DEMO_DAYS,
    pattern: Literal["complete", "medium"] = DEMO_PATTERN,
    width: int = 640,
    height: int = 480,
    max_sweeps: int | None = None,
    workers: int = 1,
) -> None:
    """View the replica demo recording; when it is missing, the simulator writes it live and the
    page is served at once, perception taking each sweep as it is written.

    Args:
        host: Interface to bind.
        port: Port; a busy port is an error, 0 takes any free port.
        recording: The demo recording (simulated here when missing).
        days: Days of patrol simulated when the recording is missing.
        pattern: Pan-tilt pattern simulated: `complete` (51 frames) or `medium` (17).
        width: Image width simulated.
        height: Image height simulated.
        max_sweeps: Stop the simulation after this many sweeps.
        workers: Rendering processes of the simulator (perception shares the CPU with them).
    """
    import subprocess

    from hcviz.app.security import check_port_free
    from hcviz.recording.follow import is_closed_mcap

    _check_ranges(port=port, days=days, width=width, height=height, max_sweeps=max_sweeps, workers=workers)
    check_port_free(host, port)  # before anything starts
    recording = Path(recording)
    part = recording.with_name(f".{recording.name}.part")
    if recording.exists() or _being_written(part):
        view(recording, host=host, port=port)  # finished, or another demo is writing it: follow
        return
    from hcviz.app.live_source import LiveRecordingSource
    from hcviz.app.server import serve

    _check_simulation_outputs(recording, "replica", days, pattern, width, height, None, max_sweeps)
    part.unlink(missing_ok=True)  # left by a simulator that was killed
    from hcviz.sim.truth import preliminary_truth, write_truth
    from hcviz.sim.worldfile import load_world

    # the truth's references before the page opens: the demo scores against them from the start
    write_truth(
        recording.with_suffix(".truth.json"), preliminary_truth(load_world("replica"), recording.name)
    )
    cmd = [sys.executable, "-m", "hcviz.cli", "simulate", "--world", "replica", "--out", str(recording)]
    cmd += ["--days", str(days), "--seed", "0", "--pattern", pattern, "--width", str(width)]
    cmd += ["--height", str(height), "--workers", str(workers)]
    cmd += [] if max_sweeps is None else ["--max-sweeps", str(max_sweeps)]
    running: list[subprocess.Popen] = []  # the simulator, started once the page is served

    def start_simulator(_app: Any) -> None:
        print(
            f"hcviz: simulating {recording} live ({days} days, {pattern} pattern); the page follows it",
            flush=True,
        )
        running.append(subprocess.Popen(cmd, stdout=subprocess.DEVNULL))

    def writer_alive() -> bool:
        return not running or running[0].poll() is None

    _stop_on_sigterm()
    try:
        source = LiveRecordingSource(part, final=recording, writer_alive=writer_alive)
        source.simulated = True  # the demo runs hcviz's simulator: auto takes the built-in model
        serve(recording, host=host, port=port, block=True, source=source, on_served=start_simulator)
    finally:
        for sim in running:
            if sim.poll() is None:
                sim.terminate()
            sim.wait(timeout=30)
            if sim.returncode != 0:  # stopped part-way: its sweeps are in the store, a rerun redoes the file
                part.unlink(missing_ok=True)
                if not is_closed_mcap(recording):
                    print(
                        f"hcviz: warning: the simulator stopped (exit status {sim.returncode})",
                        file=sys.stderr,
                    )


def _stop_on_sigterm() -> None:
    """SIGTERM stops like Ctrl-C (the app stops, the demo's simulator is ended with it)."""
    import signal
    import threading

    def interrupt(_sig: int, _frame: Any) -> None:
        raise KeyboardInterrupt

    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, interrupt)


def _being_written(part: Path, within_s: float = 60.0) -> bool:
    """Whether a ``.NAME.part`` recording is being written now (changed in the last ``within_s``)."""
    import time

    try:
        return time.time() - part.stat().st_mtime < within_s
    except OSError:
        return False


def train_detector(
    out: Path = DETECTOR_DIR,
    minutes: float = 58.0,
    seed: int = 0,
    workers: int = 2,
    steps: int | None = None,
    batch_size: int | None = None,
    data_version: Literal[4, 5] = 4,
) -> None:
    """Train the built-in chair/person detector on simulated frames of random offices.

    Args:
        out: Folder for weights.pt and metrics.json.
        minutes: Training time budget.
        seed: Seed (deterministic for a seed).
        workers: Rendering processes.
        steps: Stop after this many optimiser steps (smoke tests).
        batch_size: Training crops per optimiser step (the learning rate scales with its square root);
            None: the default of the shipped weights (train.BATCH_SIZE).
        data_version: The training-data generator: 4 (the offices as the simulator renders them;
            the shipped weights' data) or 5 (with distractors, extra chair kinds, procedural
            textures and camera effects; docs/detector.md measures it).
    """
    from hcviz.io_util import dumps_json
    from hcviz.outputs import DETECTOR_FILES, check_folder
    from hcviz.training.train import train_detector as run

    _check_ranges(minutes=minutes, seed=seed, workers=workers, steps=steps, batch_size=batch_size)
    check_folder(out, DETECTOR_FILES)
    extra: dict[str, Any] = {} if batch_size is None else {"batch_size": batch_size}
    metrics = run(
        out_dir=out,
        minutes=minutes,
        seed=seed,
        workers=workers,
        steps=steps,
        data_version=data_version,
        **extra,
    )
    print(dumps_json(metrics, indent=2, default=str))


def evaluate_detector(
    images: Path | None = None,
    labels: Path | None = None,
    rgbd: Path | None = None,
    detector: str | None = None,
    params: Path | None = None,
    threshold: float | None = None,
    json_: Annotated[bool, tyro.conf.arg(name="json")] = False,
    threads: int | None = None,
) -> None:
    """Score a detector on labelled photos (standard COCO labels): AP50, and precision and recall at
    the operating threshold, per class (person, chair), with the standard COCO tools (pycocotools;
    crowd boxes ignored). Needs hcviz[onnx] (pycocotools).
    With --rgbd: on real RGB-D frames, the phantom people per frame without people before and
    after the 3D verification, and the chairs kept (hcviz.perception.rgbd_eval).

    Args:
        images: Folder of the images (the labels' file_name are relative to it).
        labels: COCO labels (JSON: images, annotations with bbox [x, y, w, h] and iscrowd, categories
            named person and chair).
        rgbd: A frames file (JSON: frames with color, depth, depth_format, intrinsics, people, chairs;
            see hcviz.perception.rgbd_eval) of RGB-D frames to verify the detections on in 3D.
        detector: `auto` (default: the built-in model for hcviz's simulator recordings, the best pulled COCO model for real data), `builtin`, a pulled model's NAME or `onnx:PATH`.
        params: A parameter file (its perception.detector, detector_classes and detector_score_threshold).
        threshold: Operating threshold for precision and recall (default: perception.detector_score_threshold, 0.4).
        json_: Print one JSON object {"person": {"ap50", "precision", "recall", ...}, "chair": {...}, ...}.
        threads: CPU threads of the detector (default: the runtime's).
    """
    from hcviz.io_util import dumps_json
    from hcviz.perception.detector.coco_eval import evaluate_detector_on_images
    from hcviz.workflows.process import choose_detector_for

    # photos and real RGB-D frames are real data: auto takes the best pulled COCO model
    pv, choice = choose_detector_for(_params(params, detector), images or rgbd, simulated=False)
    p = pv.perception
    _check_ranges(threshold=threshold, threads=threads)
    thr = p.detector_score_threshold if threshold is None else threshold
    if (images is None) != (labels is None) or (images is None and rgbd is None):
        raise HcvizError(
            "evaluate-detector: give --images and --labels (COCO photos), or --rgbd FRAMES.json, or all three"
        )
    rgbd_result = None
    if rgbd is not None:
        from dataclasses import replace

        from hcviz.perception.rgbd_eval import evaluate_rgbd_frames

        rgbd_result = evaluate_rgbd_frames(
            rgbd,
            choice.spec,
            perception=replace(p, detector_score_threshold=thr),
            verification=pv.verification,
        )
    if images is None or labels is None:
        _say_detector(choice)
        _print_rgbd(rgbd_result, json_)
        return
    result = evaluate_detector_on_images(
        choice.spec, images, labels, threshold=thr, class_map=p.detector_classes, threads=threads
    )
    result["detector_choice"] = choice.to_dict()
    _say_detector(choice)  # after the work: a bad input stays the one line on stderr
    if rgbd_result is not None:
        result["rgbd"] = rgbd_result
    if json_:
        print(dumps_json(result, indent=2))
        return
    print(
        f"{result['detector']} ({result['identity']}) on {result['images']} images, "
        f"{result['ms_per_image']} ms per image; precision and recall at score >= {thr}:"
    )
    for cls in ("person", "chair"):
        r = result[cls]
        show = {k: ("-" if r[k] is None else f"{r[k]:.3f}") for k in ("ap50", "precision", "recall")}
        print(
            f"  {cls:7s} AP50 {show['ap50']}  precision {show['precision']}  recall {show['recall']}  "
            f"({r['tp']} TP, {r['fp']} FP, {r['n_gt']} labelled)"
        )
    _print_rgbd(rgbd_result)


def _say_detector(choice: Any) -> None:
    """The detector a command ran (and the notice of the built-in model on real data), on stderr."""
    print(f"hcviz: {choice.line()}", file=sys.stderr)
    if choice.notice:
        print(f"hcviz: note: {choice.notice}", file=sys.stderr)


def _print_rgbd(result: dict[str, Any] | None, json_: bool = False) -> None:
    """The RGB-D part of ``evaluate-detector`` (JSON, or a few lines)."""
    from hcviz.io_util import dumps_json

    if result is None:
        return
    if json_:
        print(dumps_json({"rgbd": result}, indent=2))
        return
    for name, f in result["frames"].items():
        pr, ch = f["person"], f["chair"]
        print(
            f"  {name}: person boxes {pr['boxes']}, lifted {pr['lifted']}, kept {pr['accepted']}"
            f" (true {f['people_true'] if f['people_true'] is not None else '?'}); chair boxes {ch['boxes']},"
            f" lifted {ch['lifted']}, kept {ch['accepted']} (true {f['chairs_true'] if f['chairs_true'] is not None else '?'})"
        )
    p = result["phantom_people_per_empty_frame"]
    if p is not None:
        print(
            f"  phantom people per frame without people ({result['empty_frames']} frames): "
            f"{p['without_verification']:.2f} without 3D verification, {p['with_verification']:.2f} with it"
        )


def serve_recording(
    recording: Positional[Path],
    port: int = 8765,
    rate: float = 1.0,
    host: str = "127.0.0.1",
    loop: bool = False,
    max_gap: float | None = None,
    wait: bool = True,
    exit_at_end: bool = False,
) -> None:
    """Play a recording as a Foxglove WebSocket server (Foxglove Studio, `hcviz record-stream`).

    Every channel is advertised with its ROS 2 schema and CDR encoding as stored, every message
    sent as stored with its log time; a client that subscribes late still gets the latest /tf_static
    and /map. At the end a status message says so and the latched topics stay served (Ctrl-C
    stops). Needs foxglove-sdk (`pip install 'hcviz[foxglove]'`).

    Args:
        recording: The recording (MCAP of any writer, rosbag2 directory or .db3, ROS 1 .bag).
        port: Port to listen on (0: any free port; the URL is printed).
        rate: Playback speed, times the recording's own (1 = real time, 10 = ten times faster).
        host: Interface to bind (loopback unless told otherwise).
        loop: Play the recording again from the start when it ends.
        max_gap: Shorten idle gaps between messages to at most this many seconds of recording
            time (e.g. the hours between sweeps).
        wait: Start playing when the first client subscribes (--no-wait: at once).
        exit_at_end: Exit when the recording has been played.
    """
    from hcviz.live.server import serve_recording as serve

    _check_ranges(port=port, rate=rate, max_gap=max_gap)
    serve(
        recording,
        host=host,
        port=port,
        rate=rate,
        loop=loop,
        max_gap_s=max_gap,
        wait_for_subscriber=wait,
        exit_at_end=exit_at_end,
    )


def record_stream(url: Positional[str], out: Path, topics: str | None = None) -> None:
    """Record a Foxglove WebSocket stream (a robot's foxglove_bridge, `hcviz serve-recording`) into
    a new MCAP recording until the stream ends or Ctrl-C; reconnects when the stream drops.

    Args:
        url: The server, `ws://HOST:PORT`.
        out: The recording to write (a new .mcap file).
        topics: Override the discovered topics: `colour=TOPIC,depth=TOPIC,info=TOPIC` (also
            depth_info, tf, tf_static, map, sweep, joints, waypoint).
    """
    import threading

    from hcviz.live.client import StreamStatus
    from hcviz.live.client import record_stream as record
    from hcviz.outputs import RECORDING, check_file

    check_file(out, RECORDING)
    last: list[str] = []

    def show(st: StreamStatus) -> None:
        if not last or last[-1] != st.state:
            print(
                f"hcviz: {st.url}: {st.state} ({st.messages} messages, {st.sweeps} sweeps)", file=sys.stderr
            )
            last.append(st.state)

    stop = threading.Event()
    try:
        path = record(url, out, stop, show, topics=topics)
    except KeyboardInterrupt:
        stop.set()
        path = Path(out)
    print(path)


def tune(
    recordings: Positional[list[Path]],
    out: Path,
    trials: int = 200,
    seed: int = 0,
    reference: list[Path] | None = None,
    params: Path | None = None,
    preset: Literal["paper", "hcviz"] | None = None,
    window: str | None = None,
    sweeps: int | None = None,
    folds: int | None = None,
    holdout: list[Path] | None = None,
    extra_weight: float = 0.1,
    report_every: int | None = None,
    json_: Annotated[bool, tyro.conf.arg(name="json")] = False,
    detector: str | None = None,
) -> None:
    """Fit τe (and its reading), τp, DBSCAN ε and min samples, τd and the table rules to the
    reference regions of one or more recordings; write PARAMS.json (`process --params` reads it)
    with its provenance. Objective: mean IoU (one-to-one matching) minus a penalty per extra
    region, every reference region covered as a constraint; optuna's TPE sampler, seeded.
    Perception runs once per recording (cached in its store); each trial re-runs only the
    reasoning. With several recordings, k-fold cross-validation across them (leave-one-out by
    default) gives out-of-sample scores beside the in-sample ones.

    Args:
        recordings: The recordings to fit on.
        out: The parameter file to write (JSON).
        trials: Trials of the search (per fold, and for the final fit).
        seed: Seed of the sampler (same seed, same result).
        reference: Reference regions (GeoJSON), one per recording in order; default: each
            recording's truth file.
        params: Start from this parameter file (its perception and unsearched values are kept).
        preset: `paper` (the paper's method, bit for bit; the default) or `hcviz` (tighter, usage-pruned regions, docs/results.md); replaces the params file's `preset`, whose sections apply over its values.
        window: T0,T1 — ISO 8601 times or seconds from the recording's start.
        sweeps: N sweeps chosen the paper's way, per recording.
        folds: Cross-validation folds (default: one per recording, leave-one-out).
        holdout: Recordings scored with the defaults and the fitted values, never fitted on
            (reference regions from their truth files).
        extra_weight: Objective penalty per extra region, per reference region.
        report_every: Print the best score every N trials (default: trials / 10).
        json_: Print one JSON object (the scores and the fitted values).
        detector: `auto` (default: the built-in model for hcviz's simulator recordings, the best pulled COCO model for real data), `builtin`, a pulled model's NAME or `onnx:PATH`.
    """
    from hcviz.io_util import dumps_json
    from hcviz.outputs import PARAMS, check_file
    from hcviz.workflows.tune import format_result, open_cases, progress_printer, tune_cases

    base = _params(params, detector, preset=preset)
    _check_selection(window, sweeps)
    _check_ranges(trials=trials, seed=seed, folds=folds, extra_weight=extra_weight, report_every=report_every)
    given = _inputs(
        recording=recordings, reference=reference, holdout_recording=holdout, parameter_file=params
    )
    check_file(out, PARAMS, inputs=given)
    every = report_every or max(1, trials // 10)
    with open_cases(recordings, base, references=reference, window=window, sweeps=sweeps) as (cases, sources):
        with open_cases(holdout or [], base, window=window, sweeps=sweeps) as (held, held_sources):
            result = tune_cases(
                cases,
                base=base,
                trials=trials,
                seed=seed,
                folds=folds,
                extra_weight=extra_weight,
                holdout=held,
                progress=progress_printer(every),
            )
    result.sources, result.holdout_sources = sources, held_sources
    result.fit.params.to_json(out, provenance=result.provenance())
    if json_:
        print(dumps_json({**result.to_dict(), "out": str(out)}, indent=2))
    else:
        print(format_result(result))
        print(f"parameters written to {out}")


# --------------------------------------------------------------------------------------------
# hcviz models: pretrained COCO detectors by name


@dataclass
class ModelsList:
    """List the registry's models and those pulled or added, with where they are and which one
    `--detector auto` takes for real data."""

    json_: Annotated[bool, tyro.conf.arg(name="json")] = False
    """Print one JSON object (`cache`, `auto`, `models`: name, pulled, path, sha256, licence, …)."""


@dataclass
class ModelsPull:
    """Download a registry model once into the cache (resumable), verified against its pinned
    sha256 (or, without a pin, loaded and its layout recognised; the sha256 is recorded and checked
    on every later load). `HCVIZ_MODEL_MIRROR=URL/` replaces the origin, keeping the file name."""

    name: Positional[Annotated[str, tyro.conf.arg(metavar="NAME")]]
    """yolox-nano, yolox-tiny, yolox-s or yolox-m."""


@dataclass
class ModelsAdd:
    """Import a model file you have (fetched by other means): a registry model's pinned checksum is
    verified; any other ONNX detector of a recognised layout becomes a custom entry."""

    name: Positional[Annotated[str, tyro.conf.arg(metavar="NAME")]]
    """The name `--detector NAME` will take (a registry name, or your own)."""
    file: Positional[Annotated[Path, tyro.conf.arg(metavar="FILE")]]
    """The ONNX file (copied into the cache; the original is left as it is)."""


@dataclass
class ModelsRemove:
    """Delete a model (its file, manifest and any partial download) from the cache."""

    name: Positional[Annotated[str, tyro.conf.arg(metavar="NAME")]]


ModelsCommand = (
    Annotated[ModelsList, tyro.conf.subcommand("list")]
    | Annotated[ModelsPull, tyro.conf.subcommand("pull")]
    | Annotated[ModelsAdd, tyro.conf.subcommand("add")]
    | Annotated[ModelsRemove, tyro.conf.subcommand("remove")]
)


def models(command: tyro.conf.OmitArgPrefixes[ModelsCommand]) -> None:
    """Pretrained COCO detectors by name (YOLOX, Apache-2.0), stored in $HCVIZ_CACHE_DIR/models/
    (default ~/.cache/hcviz/models/): `list [--json]`, `pull NAME`, `add NAME FILE`, `remove NAME`.
    `--detector auto` (the default) runs the best pulled one on real data; `--detector NAME` a
    given one."""
    from hcviz.io_util import dumps_json
    from hcviz.perception.detector import download
    from hcviz.perception.detector import models as registry

    if isinstance(command, ModelsPull):
        result = download.pull(command.name)
        man = result.manifest
        state = "already pulled" if result.already else "pulled"
        print(
            f"{command.name}: {state} {result.path} ({man.size_bytes} bytes, sha256 {man.sha256}, {man.verified})"
        )
    elif isinstance(command, ModelsAdd):
        result = download.add(command.name, command.file)
        man = result.manifest
        kind = "custom model" if man.custom else "registry model"
        print(
            f"{command.name}: added {kind} {result.path} ({man.layout} {man.input_size[1]}×{man.input_size[0]}, "
            f"{len(man.classes)} classes, sha256 {man.sha256}, {man.verified})"
        )
    elif isinstance(command, ModelsRemove):
        removed = registry.remove_model(command.name)
        print(f"{command.name}: removed {', '.join(str(p) for p in removed)}")
    else:
        report = registry.list_report()
        if command.json_:
            print(dumps_json(report, indent=2))
            return
        print(f"model cache: {report['cache']}")
        for row in report["models"]:
            size = row["size_bytes"]
            size_txt = "?" if size is None else f"{'' if row['size_exact'] else '≈'}{size / 1e6:.1f} MB"
            where = row.get("path") or f"not pulled ({row['url']})"
            print(
                f"  {row['name']:<12} {'pulled' if row['pulled'] else '      '} {row['layout'] or '?':<6} "
                f"{row['input_size']}  mAP {row['coco_map'] or '?'}  {size_txt:<9} {row['licence'] or '?'}  {where}"
            )
        print(f"--detector auto on real data: {report['auto']}")


COMMANDS: dict[str, Callable[..., Any]] = {
    "simulate": simulate,
    "process": process,
    "query": query,
    "export": export,
    "viewpoints": viewpoints,
    "evaluate": evaluate,
    "experiment": experiment,
    "view": view,
    "demo": demo,
    "train-detector": train_detector,
    "evaluate-detector": evaluate_detector,
    "serve-recording": serve_recording,
    "record-stream": record_stream,
    "tune": tune,
    "models": models,
}


def main(argv: list[str] | None = None) -> int:
    """Entry point of the `hcviz` console script. Run as the script (no ``argv``), Ctrl-C ends the
    process as soon as the command has cleaned up, without the seconds torch and Open3D take to
    unload at exit (the exit functions still run)."""
    import signal
    import threading

    script = argv is None and threading.current_thread() is threading.main_thread()
    interrupted: list[int] = []

    def on_sigint(signum: int, frame: Any) -> None:
        interrupted.append(signum)
        signal.default_int_handler(signum, frame)

    if script:
        signal.signal(signal.SIGINT, on_sigint)
    rc = _run(argv)
    if interrupted:
        import atexit
        import os

        atexit._run_exitfuncs()
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(rc)
    return rc


def _run(argv: list[str] | None) -> int:
    try:
        tyro.extras.subcommand_cli_from_dict(COMMANDS, args=argv, prog="hcviz")
    except PartialResult:
        return EXIT_PARTIAL
    except HcvizError as exc:
        print(f"hcviz: error: {exc}", file=sys.stderr)
        return 2
    except ValueError as exc:
        print(f"hcviz: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:  # a file system that refuses (read-only, full, a path below a file...)
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"hcviz: error: {where}{exc.strerror or exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
