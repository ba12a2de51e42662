"""Helpers every command shares: the parameters of a run, the checks of options before any
work, the input files, the summary line and the partial-result exit status."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

EXIT_PARTIAL = 3
"""Exit status of `process`/`evaluate` when sweeps of the recording were unreadable (corrupt
chunks): the outputs of the sweeps that could be read are written all the same."""


class PartialResult(Exception):
    """Raised by a command after writing its outputs when part of the recording was unreadable."""


def warn_partial(line: str | None, allow: bool) -> None:
    """Say on stderr what could not be read (``line``); raise PartialResult unless ``allow``."""
    if not line:
        return
    tail = "" if allow else f" (exit status {EXIT_PARTIAL}; --allow-partial for 0)"
    print(f"hcviz: warning: {line}; results cover the sweeps that could be read{tail}", file=sys.stderr)
    if not allow:
        raise PartialResult(line)


def say_run(sweep_ids: list[int], report: Any, outcome: str, allow_partial: bool) -> None:
    """The last lines of a run over a recording's sweeps: ``N sweeps (P processed, C cached):
    OUTCOME`` on stdout, then what could not be read (:func:`warn_partial`)."""
    print(f"{len(sweep_ids)} sweeps ({report.processed} processed, {report.skipped} cached): {outcome}")
    warn_partial(report.damage_line(), allow_partial)


def load_params(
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


def check_selection(window: str | None, sweeps: int | None) -> None:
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
"""The sane range of each numeric option (by parameter name), checked up front by :func:`check_ranges`:
a port, image sizes a camera gives (16..4096 pixels), counts that fit a machine."""


def check_ranges(**values: Any) -> None:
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


def input_files(**given: Any) -> list[tuple[Any, str]]:
    """A command's input files as :func:`hcviz.outputs.check_file` takes them: ``(path, what)``,
    lists flattened (``recording=[a, b]``, ``params=p``)."""
    out: list[tuple[Any, str]] = []
    for what, value in given.items():
        for path in value if isinstance(value, (list, tuple)) else [value]:
            if path is not None and not ws_url(path):
                out.append((path, f"the {what.replace('_', ' ')}"))
    return out


def ws_url(recording: Path | str) -> str | None:
    """The ``ws://HOST:PORT`` URL a recording argument names (a Path folds ``//``), else None."""
    text = str(recording)
    for scheme in ("ws", "wss"):
        if text.startswith(f"{scheme}:/"):
            return f"{scheme}://" + text[len(scheme) + 1 :].lstrip("/")
    return None
