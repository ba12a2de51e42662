"""The one hcviz entry point: `hcviz <command> --help` documents each command.

A thin layer over :mod:`hcviz.workflows` and the stages, one module per command group:
:mod:`~hcviz.cli.simulate`, :mod:`~hcviz.cli.process` (process, viewpoints, query; ``--follow``
in :mod:`~hcviz.cli.follow`), :mod:`~hcviz.cli.evaluate` (evaluate, experiment),
:mod:`~hcviz.cli.export`, :mod:`~hcviz.cli.view` (view, demo), :mod:`~hcviz.cli.detector`
(train-detector, evaluate-detector), :mod:`~hcviz.cli.stream` (serve-recording, record-stream),
:mod:`~hcviz.cli.tune`, :mod:`~hcviz.cli.models`; what they share is :mod:`~hcviz.cli.common`
and the result files :mod:`~hcviz.cli.writers`.
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from typing import Any

import tyro

from hcviz.cli.common import EXIT_PARTIAL, PartialResult
from hcviz.cli.detector import evaluate_detector, train_detector
from hcviz.cli.evaluate import evaluate, experiment
from hcviz.cli.export import export
from hcviz.cli.models import models
from hcviz.cli.process import process, query, viewpoints
from hcviz.cli.simulate import simulate
from hcviz.cli.stream import record_stream, serve_recording
from hcviz.cli.tune import tune
from hcviz.cli.view import demo, view
from hcviz.errors import HcvizError

__all__ = ["COMMANDS", "EXIT_PARTIAL", "main"]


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
