"""The app's perception in a process of its own, so that it never holds the page's GIL.

Open3D's voxel grid and normals and the detector's Python glue hold the interpreter lock for
hundreds of milliseconds at a time; run in a thread of the app's process they stall the viser
server (slider answers, page updates) for as long. Here the same pipeline call runs in a child
process (``spawn``: no fork of the app's threads), writing into the same memory store (SQLite in
WAL mode, PostGIS: both take several processes), and sends each stored sweep back through a queue;
the app's thread that waits on it calls the state's callbacks as before.

A job is ``(target, kwargs)``: ``target`` a ``module:function`` of the pipeline that takes
``on_sweep`` and ``stop_event`` (:func:`process_recording_in_child`), ``kwargs`` picklable. The child
runs at a lower OS priority (``os.nice(NICE)``): on a machine with few cores the page's work goes first.

The store and the child's end: the app's process keeps store connections open (the recompute
worker's) while it opens others, and every open reads the file's header with a plain ``open()`` /
``close()`` (:func:`hcviz.memory.schema.check_header`). A ``close()`` of any descriptor of a file
drops every POSIX lock the process holds on it, so the app holds no SQLite lock on the store's file
although its connections are open; a child whose connection then closes last (as SQLite sees it)
takes the exclusive lock, checkpoints and deletes the ``-wal`` and ``-shm`` files under the app's
connections, the next child creates new ones, and the app reads pages through a stale WAL index:
"database disk image is malformed". So the child's connection is never closed: the child ends with
``os._exit`` after its queue is flushed (SQLite's commits are durable without a close; the WAL stays
for the app and the next child, and the app's own last close checkpoints it).
"""

from __future__ import annotations

import importlib
import multiprocessing as mp
import os
import queue as queue_mod
import threading
import time
from collections.abc import Callable
from typing import Any

from hcviz.errors import HcvizError

POLL_S = 0.1
NICE = 10
"""The child's niceness increment (its CPU time yields to the app's threads)."""
STOP_GRACE_S = 30.0
"""After a stop, the child finishes its sweep and ends; past this it is terminated."""


_KEPT: list[Any] = []
"""The child's stores, referenced until ``os._exit`` so that no close (or garbage collection) runs."""


def process_recording_in_child(recording: Any, **kwargs: Any) -> Any:
    """:func:`hcviz.workflows.process.process_recording` into the store beside ``recording`` opened
    here and never closed (the module docstring says why); run in the child only."""
    from hcviz.workflows.process import process_recording, store_for

    store = store_for(recording, check=False)
    _KEPT.append(store)
    return process_recording(recording, store=store, **kwargs)


def _child(target: str, kwargs: dict[str, Any], out: Any, stop: Any, nice: int = NICE) -> None:
    """Runs in the child: the job, each stored sweep and the end put on ``out``; ends with
    ``os._exit`` once ``out`` is flushed (no store connection of the child is closed)."""
    code = 0
    try:
        if nice:
            try:
                os.nice(nice)
            except OSError:
                pass
        module, _, name = target.partition(":")
        fn = getattr(importlib.import_module(module), name)

        def on_sweep(record: Any, n_done: int, n_total: int) -> None:
            out.put(("sweep", record, n_done, n_total))

        report = fn(on_sweep=on_sweep, stop_event=stop, **kwargs)
        out.put(("done", report))
    except HcvizError as exc:
        out.put(("error", str(exc)))
    except BaseException as exc:  # noqa: BLE001 - reported to the app, which keeps running
        out.put(("error", f"{type(exc).__name__}: {exc}"))
    finally:
        try:
            out.close()
            out.join_thread()  # every message is in the pipe before the process ends
        except BaseException:  # noqa: BLE001 - ending regardless
            code = 1
        os._exit(code)


def run_in_process(
    target: str,
    kwargs: dict[str, Any],
    on_sweep: Callable[[Any, int, int], None],
    stop_event: threading.Event,
    on_start: Callable[[int], None] | None = None,
    nice: int = NICE,
) -> Any:
    """Run the job in a child process; ``on_sweep`` is called here for each sweep it stores. Returns
    the job's result (a :class:`~hcviz.workflows.process.ProcessReport`); an error in the child is an
    :class:`~hcviz.errors.HcvizError` (one line). ``stop_event`` stops the child after its sweep.
    ``on_start(pid)``: the child's pid, once it runs; ``nice``: the child's niceness increment."""
    ctx = mp.get_context("spawn")
    out = ctx.Queue()
    stop = ctx.Event()
    proc = ctx.Process(
        target=_child, args=(target, kwargs, out, stop, nice), name="hcviz-perception", daemon=True
    )
    proc.start()
    if on_start is not None and proc.pid is not None:
        on_start(proc.pid)
    result: Any = None
    error: str | None = None
    finished = False
    stop_sent_at: float | None = None
    try:
        while not finished:
            if stop_event.is_set() and stop_sent_at is None:
                stop.set()
                stop_sent_at = time.monotonic()
            if stop_sent_at is not None and time.monotonic() - stop_sent_at > STOP_GRACE_S:
                proc.terminate()
                break
            try:
                msg = out.get(timeout=POLL_S)
            except queue_mod.Empty:
                if not proc.is_alive():
                    try:  # the last message may land after the child ended
                        msg = out.get(timeout=POLL_S)
                    except queue_mod.Empty:
                        error = f"the perception process ended without a result (exit code {proc.exitcode})"
                        break
                else:
                    continue
            kind = msg[0]
            if kind == "sweep":
                on_sweep(msg[1], msg[2], msg[3])
            elif kind == "done":
                result, finished = msg[1], True
            else:
                error, finished = str(msg[1]), True
    finally:
        proc.join(timeout=STOP_GRACE_S)
        if proc.is_alive():
            proc.terminate()
            proc.join(timeout=5)
        out.close()
    if error is not None:
        raise HcvizError(error)
    return result
