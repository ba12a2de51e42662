"""`hcviz view` (the app on a recording, a stream or a floor of the memory) and `hcviz demo`."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Annotated, Any, Literal

import tyro

from hcviz.cli.common import (
    check_ranges,
    load_params,
    ws_url,
)
from hcviz.cli.simulate import check_simulation_outputs
from hcviz.cli.stream import StreamRecording, stream_name
from hcviz.errors import HcvizError

DEMO_RECORDING = Path("recordings/demo.mcap")


DEMO_DAYS = 2


DEMO_PATTERN: Literal["complete", "medium"] = "complete"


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

    p = load_params(params, detector, topics, preset)
    check_ranges(port=port)
    if params_dir is not None and not Path(params_dir).is_dir():
        raise HcvizError(f"{params_dir}: --params-dir is not a folder")
    url = None if recording is None else ws_url(recording)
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

    stream = StreamRecording(url, Path("recordings") / stream_name(), say_errors=True)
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

    check_ranges(port=port, days=days, width=width, height=height, max_sweeps=max_sweeps, workers=workers)
    check_port_free(host, port)  # before anything starts
    recording = Path(recording)
    part = recording.with_name(f".{recording.name}.part")
    if recording.exists() or _being_written(part):
        view(recording, host=host, port=port)  # finished, or another demo is writing it: follow
        return
    check_simulation_outputs(recording, "replica", days, pattern, width, height, None, max_sweeps)
    part.unlink(missing_ok=True)  # left by a simulator that was killed
    from hcviz.sim.truth import preliminary_truth, write_truth
    from hcviz.sim.worldfile import load_world

    # the truth's references before the page opens: the demo scores against them from the start
    write_truth(
        recording.with_suffix(".truth.json"), preliminary_truth(load_world("replica"), recording.name)
    )
    options = {"out": str(recording), "days": days, "pattern": pattern, "width": width, "height": height}
    options |= {"workers": workers, "max_sweeps": max_sweeps}
    cmd = [sys.executable, "-c", _SIMULATOR, json.dumps(options)]
    running: list[subprocess.Popen[bytes]] = []

    def writer_alive() -> bool:
        return not running or running[0].poll() is None

    def on_served(app: Any) -> None:
        print(
            f"hcviz: simulating {recording} live ({days} days, {pattern} pattern); the page follows it",
            flush=True,
        )
        yielded: list[bool] = []

        def yield_to_perception(progress: Any) -> None:
            if progress.total > 0 and not yielded:  # the first sweep is there: the rest can wait
                yielded.append(True)
                for pid in [running[0].pid, *_descendants(running[0].pid)]:  # its render workers too
                    _lower_priority(pid, SIMULATOR_NICE)

        app.state.on("progress", yield_to_perception)
        yield_to_perception(app.state.progress)

    _stop_on_sigterm()
    try:
        # The simulator first: its start (Open3D, the renderer) and its first sweep overlap the
        # app's imports and start, which used to come before it.
        running.append(subprocess.Popen(cmd, stdout=subprocess.DEVNULL))
        _lower_priority(running[0].pid, SIMULATOR_NICE_AT_START)
        from hcviz.app.live_source import LiveRecordingSource
        from hcviz.app.server import serve

        source = LiveRecordingSource(part, final=recording, writer_alive=writer_alive, poll_s=DEMO_POLL_S)
        source.simulated = True  # the demo runs hcviz's simulator: auto takes the built-in model
        source.perception_nice = DEMO_PERCEPTION_NICE
        serve(recording, host=host, port=port, block=True, source=source, on_served=on_served)
    finally:
        for sim in running:
            if sim.poll() is None:
                sim.terminate()
            sim.wait(timeout=30)
            if sim.returncode != 0:  # stopped part-way: its sweeps are in the store, a rerun redoes the file
                from hcviz.recording.follow import is_closed_mcap

                part.unlink(missing_ok=True)
                if not is_closed_mcap(recording):
                    print(
                        f"hcviz: warning: the simulator stopped (exit status {sim.returncode})",
                        file=sys.stderr,
                    )


DEMO_POLL_S = 0.1
"""How often the demo's app looks for a new complete sweep in the file the simulator writes."""

SIMULATOR_NICE_AT_START = 5
"""The demo's simulator runs this much nicer than the demo from its start: on a busy machine the
page is served first (on an idle one the two use a core each)."""

SIMULATOR_NICE = 10
"""… and this much nicer once its first sweep is written: perception and the page go first (the
simulator writes ahead of perception anyway)."""

DEMO_PERCEPTION_NICE = 0
"""The demo's perception process runs at the page's priority, ahead of the simulator (5, then 10).
The default (:data:`hcviz.app.perception_process.NICE`, 10) put it level with the simulator's render
workers, and its first sweep waited for them: first regions 18.6 s, against 13.4 s when perception
ran in a thread of the app; 13.3 and 13.0 s at 0, 14.3 and 21.5 s at 2, 15.2 s at 5 (idle,
bench_demo.py, one run each after the other)."""

_SIMULATOR = """\
import json, sys
from pathlib import Path

from hcviz.errors import HcvizError
from hcviz.sim.simulate import simulate

o = json.loads(sys.argv[1])
try:
    simulate("replica", o["days"], Path(o["out"]), seed=0, pattern=o["pattern"], width=o["width"],
             height=o["height"], workers=o["workers"], max_sweeps=o["max_sweeps"], progress=True)
except (HcvizError, ValueError, OSError) as exc:
    print(f"hcviz: error: {exc}", file=sys.stderr)
    sys.exit(2)
"""
"""The demo's simulator (``python -c``): `hcviz simulate --world replica --seed 0` without the
CLI's imports and parsing (the demo has checked its options and outputs already)."""


def _lower_priority(pid: int, nicer: int) -> None:
    """Make a child process ``nicer`` than this one (never less nice than it is; where the OS allows)."""
    import os

    try:
        nice = os.getpriority(os.PRIO_PROCESS, 0) + nicer
        if nice > os.getpriority(os.PRIO_PROCESS, pid):
            os.setpriority(os.PRIO_PROCESS, pid, nice)
    except (AttributeError, OSError):  # not POSIX, or the process is gone
        pass


def _descendants(pid: int) -> list[int]:
    """The pids below ``pid`` (its children, theirs, …) from Linux's /proc; [] elsewhere."""
    from pathlib import Path

    out: list[int] = []
    todo = [pid]
    while todo:
        p = todo.pop()
        try:
            kids = [
                int(k)
                for t in Path(f"/proc/{p}/task").iterdir()
                for k in (t / "children").read_text().split()
            ]
        except (OSError, ValueError):
            continue
        out += kids
        todo += kids
    return out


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
