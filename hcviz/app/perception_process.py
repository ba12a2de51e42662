"""The app's perception in a process of its own, so that it never holds the page's GIL.

Open3D's voxel grid and normals and the detector's Python glue hold the interpreter lock for
hundreds of milliseconds at a time; run in a thread of the app's process they stall the viser
server (slider answers, page updates) for as long. Here the same pipeline call runs in a child
process (``spawn``: no fork of the app's threads), writing into the same memory store (SQLite in
WAL mode, PostGIS: both take several processes), and sends each stored sweep back through a queue;
the app's thread that waits on it calls the state's callbacks as before.

A job is ``(target, kwargs)``: ``target`` a ``module:function`` of the pipeline that takes
``on_sweep`` and ``stop_event`` (:func:`hcviz.workflows.process.process_recording`), ``kwargs`` picklable. The child
runs at a lower OS priority (``os.nice(NICE)``): on a machine with few cores the page's work goes first.

The store: the child opens its own connection to it (nothing opened in the app is inherited) and
closes it at the end. That close once deleted the WAL under the app's open connections ("database
disk image is malformed"): the store's header check read the file with a plain ``open()``/``close()``,
which dropped the app process' POSIX locks on it; it reads the header through SQLite now
(:func:`hcviz.memory.schema.check_header`, tests/memory/test_store_locks.py).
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


def _child(target: str, kwargs: dict[str, Any], out: Any, stop: Any, nice: int = NICE) -> None:
    """Runs in the child: the job, each stored sweep and the end put on ``out``."""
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
