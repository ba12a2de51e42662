"""`process --follow` / `evaluate --follow`: perception of a growing recording (or a stream) as it
arrives, the outputs refreshed after each sweep."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

from hcviz.cli.common import ws_url
from hcviz.cli.stream import StreamRecording, stream_name
from hcviz.cli.writers import write_outputs
from hcviz.errors import HcvizError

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


def follow_run(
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

    url = ws_url(recording)
    shown = url or recording  # what summary.json names as the recording
    writer_alive = None
    stop = threading.Event()
    stream = None
    if url is not None:  # recorded into DIR/stream-TIME.mcap (kept: a second open is a file's)
        stream = StreamRecording(url, (out or Path("recordings")) / stream_name())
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
