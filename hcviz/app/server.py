"""``serve()``: the hcviz viser app on one recording (``hcviz view`` / ``hcviz demo``).

Several browsers may connect at once: they share one :class:`~hcviz.app.state.AppState` (and so
the GUI, the regions, the annotations), each with its own camera.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hcviz.app.fitting import FitPanel
from hcviz.app.layers import Layers
from hcviz.app.live_source import open_source
from hcviz.app.occupancy import OccupancyView
from hcviz.app.panel_labels import LabelsView
from hcviz.app.panels import Panels
from hcviz.app.processing import Progress
from hcviz.app.security import GatedServer, start_viser
from hcviz.app.sources import DataSource
from hcviz.app.state import AppState
from hcviz.errors import HcvizError
from hcviz.io_util import remove_stale_temp_files
from hcviz.params import Params

log = logging.getLogger("hcviz.app")

_COLORS = {"info": "blue", "warning": "yellow", "error": "red"}
REPLAYED_MESSAGES = 3
"""A browser that connects is shown this many of the latest warnings and errors."""
SERVER_STOP_WAIT_S = 0.5
"""How long :meth:`AppHandle.stop` waits for viser's server to wind down."""


@dataclass
class AppHandle:
    """A running app: its viser server, its shared state, the scene layers and the GUI panels."""

    server: Any
    state: AppState
    layers: Layers
    panels: Panels
    occupancy: OccupancyView
    url: str
    fit: Any = None
    """The "Fit to my references" panel (:class:`hcviz.app.fitting.FitPanel`)."""
    labels: LabelsView | None = None
    """The "Region labels" panel (:class:`hcviz.app.panel_labels.LabelsView`)."""
    _notes: dict[int, Any] = field(default_factory=dict)
    _stopped: bool = False

    def stop(self, server_wait_s: float = SERVER_STOP_WAIT_S) -> None:
        """Stop perception, the workers and the server. The server's own wind-down (viser waits for
        connections still in their opening handshake: a half-open socket holds it for seconds) is
        waited for at most ``server_wait_s`` seconds; it goes on in the background (Ctrl-C exits)."""
        if self._stopped:
            return
        self._stopped = True
        self.state.stop()
        self.layers.stop()
        stopper = threading.Thread(target=self.server.stop, name="hcviz-viser-stop", daemon=True)
        stopper.start()
        stopper.join(server_wait_s)

    def wait_until_processed(self, timeout: float | None = None) -> bool:
        """Block until perception has finished and the regions shown cover it (False on timeout)."""
        return self.state.wait_until_processed(timeout)


def build_app(
    source: DataSource,
    server: Any,
    params: Params | None = None,
    *,
    process: bool = True,
    url: str | None = None,
    params_dir: Path | None = None,
    perception_in_process: bool = True,
    analysis_in_one_batch: bool = True,
) -> AppHandle:
    """Wire state, layers and panels onto a viser server (tests pass their own source).

    ``server`` is a :class:`viser.ViserServer` or the :class:`~hcviz.app.security.GatedServer`
    that :func:`~hcviz.app.security.start_viser` returns (then ``url`` carries its token).
    ``perception_in_process``: perception of a recording in a process of its own (the default, see
    :attr:`hcviz.app.state.AppState.perception_in_process`), or in a thread of this one.
    ``analysis_in_one_batch``: everything a new analysis changes — the scene, the metrics and every
    other panel that listens to it (the region lists, the labels' and occupancy panels) — reaches
    the browsers in one ``server.atomic()`` update (:class:`AnalysisBatch`); False: only the scene
    and the metrics together, the panels' updates before them on their own (the path before, kept
    as ``bench/bench_app.py``'s baseline).
    """
    if isinstance(server, GatedServer):
        url = url or server.url
        server = server.server
    state = AppState(source, params, params_dir=params_dir)
    state.perception_in_process = perception_in_process
    batch = AnalysisBatch(server) if analysis_in_one_batch else None
    if batch is not None:  # the first listener: opens the update the last one closes
        state.on("analysis", batch.begin)
    layers = Layers(server, state)
    panels = Panels(server, state, layers)
    occupancy = OccupancyView(server, state, layers)
    handle = AppHandle(
        server=server,
        state=state,
        layers=layers,
        panels=panels,
        occupancy=occupancy,
        url=url or f"http://{server.get_host()}:{server.get_port()}",
    )
    _wire_notifications(handle)
    handle.fit = FitPanel(server, state)
    handle.labels = LabelsView(server, state, layers)

    def on_analysis(a: Any) -> None:
        # The regions and the metrics that describe them reach the browsers together.
        with server.atomic():
            layers.analysis.draw(a)
            panels.metrics.show_analysis(a)
        server.flush()

    state.on("analysis", on_analysis)
    if batch is not None:
        state.on("analysis", batch.end)
    state.start(process=process)
    return handle


class AnalysisBatch:
    """One ``server.atomic()`` update around all the listeners of an analysis event: :meth:`begin`
    is registered before every other listener, :meth:`end` after them (listeners are called in the
    order they were registered, each one's error caught, so an update that begins always ends), so
    a browser applies what the analysis changed — scene, metrics, region lists, panels — in one
    batch (one React commit, one frame) instead of one per listener."""

    def __init__(self, server: Any) -> None:
        self._server = server
        self._open = threading.local()

    def begin(self, _analysis: Any) -> None:
        block = self._server.atomic()
        block.__enter__()
        stack = getattr(self._open, "blocks", None)
        if stack is None:
            stack = self._open.blocks = []
        stack.append(block)

    def end(self, _analysis: Any) -> None:
        stack = getattr(self._open, "blocks", None)
        if stack:
            stack.pop().__exit__(None, None, None)
        self._server.flush()


def _progress_text(p: Progress) -> str:
    return f"{p.done} / {p.total} sweeps through perception; the regions refine as they come"


def _wire_notifications(app: AppHandle) -> None:
    server, state = app.server, app.state
    lock = threading.Lock()
    last = {"t": 0.0}

    def loading_note(client: Any) -> None:
        p = state.progress
        if not p.running:
            return
        with lock:
            if client.client_id in app._notes:
                return
            app._notes[client.client_id] = client.add_notification(
                "Processing the recording", _progress_text(p), loading=True, with_close_button=False
            )

    @server.on_client_connect
    def _(client: Any) -> None:
        layers = app.layers
        if layers.floor.bounds is not None:
            layers.floor.reset_camera(client)
        loading_note(client)
        # The latest few problems only: a page opened after many errors is not buried under them.
        recent = [(level, text) for level, text in list(state.messages) if level in ("warning", "error")]
        for level, text in recent[-REPLAYED_MESSAGES:]:
            client.add_notification(level.capitalize(), text, color=_COLORS[level], auto_close_seconds=30.0)

    @server.on_client_disconnect
    def _(client: Any) -> None:
        with lock:
            app._notes.pop(client.client_id, None)

    def on_progress(p: Progress) -> None:
        now = time.monotonic()
        if p.running:
            for client in server.get_clients().values():
                if client.client_id not in app._notes:
                    loading_note(client)
            if now - last["t"] < 0.5:
                return
            last["t"] = now
            with lock:
                for note in app._notes.values():
                    note.body = _progress_text(p)
            return
        with lock:
            notes = list(app._notes.values())
            app._notes.clear()
        for note in notes:
            try:
                if p.error:
                    note.title, note.body, note.color = "Perception stopped", p.error, "red"
                else:
                    note.title, note.body = "Recording processed", f"{p.done} / {p.total} sweeps"
                note.loading = False
                note.with_close_button = True
                note.auto_close_seconds = 4.0
            except Exception:  # a client that left meanwhile
                pass

    def on_message(level: str, text: str) -> None:
        for client in server.get_clients().values():
            client.add_notification(
                level.capitalize() if level != "info" else "hcviz",
                text,
                color=_COLORS.get(level, "blue"),
                auto_close_seconds=6.0 if level == "info" else 20.0,
            )

    state.on("progress", on_progress)
    state.on("message", on_message)


def serve(
    recording: Path | None,
    host: str = "127.0.0.1",
    port: int = 8080,
    params: Params | None = None,
    block: bool = True,
    token: str | None = None,
    params_dir: Path | None = None,
    topics: str | None = None,
    source: DataSource | None = None,
    on_served: Callable[[AppHandle], None] | None = None,
    store: str | None = None,
    robot: str | None = None,
    floor: str | None = None,
) -> AppHandle:
    """Open the app on a recording: perception runs in the background, the browser shows it live.

    ``store``: ``None`` / ``"sqlite"`` (the store beside the recording) or a ``postgresql://`` URL:
    a floor of that PostGIS memory (:class:`hcviz.app.floor_source.FloorSource`) — the recording's
    floor (its rows keyed by ``robot`` and ``floor``) with every robot's sweeps of it and a
    robot/recording filter; ``recording`` may then be None and ``floor`` names the floor.

    Binds to ``host`` (loopback by default) and ``port`` (a busy port is an error; 0 takes any free
    one). Parameter files are saved and loaded by name in ``params_dir`` (default: the recording's
    folder) only. The page and its websocket need the per-run access token (``token``, default a fresh
    random one) that the printed URL carries; websockets from another origin are refused
    (docs/security.md). With ``block`` it serves until Ctrl-C and then stops; otherwise it returns
    the running :class:`AppHandle`. A recording still being written is followed
    (:func:`hcviz.app.live_source.open_source`); ``source`` replaces the one made from ``recording``.
    ``on_served(app)`` is called once the page is served (the demo starts its simulator there).
    """
    shared = store is not None and store != "sqlite"
    if recording is None and source is None and not shared:
        raise HcvizError("view: give a recording (or --store postgresql://… for a floor of a shared memory)")
    recording = None if recording is None else Path(recording)
    if source is None:
        if (
            recording is not None
            and not recording.exists()
            and not recording.with_name(f".{recording.name}.part").exists()
        ):
            raise HcvizError(f"{recording}: no such recording")
        if shared:  # the recording's floor of a PostGIS memory, every robot's sweeps of it
            from hcviz.app.floor_source import FloorSource
            from hcviz.memory.open import check_store_spec

            url = check_store_spec(store)
            assert url is not None
            source = FloorSource(url, recording=recording, floor=floor, robot=robot, topics=topics)
        else:
            assert recording is not None
            source = open_source(recording, topics)  # live when the file is still being written
    if recording is not None:
        remove_stale_temp_files(recording.parent)  # left by writers killed mid-write (annotations, params)
    gated = start_viser(host=host, port=port, token=token)
    try:
        app = build_app(source, gated, params, params_dir=params_dir)
    except BaseException:
        gated.server.stop()
        raise
    shown = recording.name if recording is not None else f"floor {getattr(source, 'floor', '?')}"
    print(f"hcviz: {shown} at {app.url} (Ctrl-C stops)", flush=True)
    print(f"hcviz: {app.state.detector_choice.line()}", flush=True)
    if on_served is not None:
        try:
            on_served(app)
        except BaseException:
            app.stop()
            raise
    if not block:
        return app
    try:
        while True:
            time.sleep(1.0)
    except KeyboardInterrupt:
        print("hcviz: stopping", flush=True)
    finally:
        app.stop()
    return app
