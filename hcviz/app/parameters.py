"""The app's current parameters: slider moves, presets, parameter files by name (no viser; a part
of :class:`hcviz.app.state.AppState`). Perception parameters change only through a detector
switch (:class:`hcviz.app.processing.Processing`): they need a re-run."""

from __future__ import annotations

import dataclasses
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

from hcviz.app.controls import SPEC_BY_KEY, with_param
from hcviz.app.events import Events
from hcviz.app.paramfiles import ParamFolder, params_from_bytes
from hcviz.errors import HcvizError
from hcviz.params import Params


class ParameterState:
    """The parameters every analysis of the app uses; each change emits ``params`` and asks for a
    recompute (``changed``)."""

    def __init__(
        self,
        params: Params,
        folder: ParamFolder,
        recording: Path | None,
        events: Events,
        lock: threading.RLock,
        changed: Callable[[], None],
    ) -> None:
        self.params = params
        self.defaults = Params()
        self.param_folder = folder
        """The only folder the app reads and writes parameter files in (by name)."""
        self._recording = recording
        self._events = events
        self._lock = lock
        self._changed = changed

    def _apply(self, change: Callable[[Params], Params]) -> None:
        """Replace the parameters with ``change(current)`` (under the lock); emits when they differ."""
        with self._lock:
            new = change(self.params)
            if new == self.params:
                return
            self.params = new
        self._events.emit("params", self.params)
        self._changed()

    def set_param(self, key: str, value: Any) -> None:
        """Change one parameter (``section.name``); redraws the regions, no reload. A bad value
        (see :func:`hcviz.app.controls.with_param`) raises :class:`ParamsError` and changes nothing."""
        if key not in SPEC_BY_KEY:
            raise KeyError(f"not a tunable parameter: {key}")
        self._apply(lambda current: with_param(current, key, value))

    def set_params(self, params: Params) -> None:
        """Replace every tunable parameter (perception parameters stay: they need a re-run)."""
        self._apply(lambda current: dataclasses.replace(params, perception=current.perception))

    def reset_params(self) -> None:
        self.set_params(self.defaults)

    def set_preset(self, name: str) -> None:
        """Start over from preset ``name`` (``paper`` or ``hcviz``): every tunable parameter takes
        the preset's value (ParamsError for an unknown name; perception parameters stay)."""
        from hcviz.params import preset_params

        self.set_params(preset_params(name))

    def save_params(self, name: str) -> Path:
        """Save the parameters as the named file in :attr:`param_folder` (a name, never a path)."""
        try:
            path = self.param_folder.save(name, self.params)
        except HcvizError as exc:
            self._events.notify("error", str(exc))
            raise
        self._events.notify("info", f"parameters saved to {path.name}")
        return path

    def load_params(self, name: str) -> None:
        """Load the named parameter file of :attr:`param_folder` (a name, never a path)."""
        try:
            params, path = self.param_folder.load(name)
        except HcvizError as exc:
            self._events.notify("error", str(exc))
            raise
        self.set_params(params)
        self._events.notify("info", f"parameters loaded from {path.name}")

    def load_params_bytes(self, content: bytes, source: str) -> None:
        """Apply an uploaded parameter file (parsed in memory; nothing is written)."""
        try:
            params = params_from_bytes(content, source)
        except HcvizError as exc:
            self._events.notify("error", str(exc))
            raise
        self.set_params(params)
        self._events.notify("info", f"parameters loaded from {source}")

    def params_name(self) -> str:
        """The default parameter-file name: the recording's stem (REC.params.json)."""
        rec = self._recording
        try:
            return ParamFolder.clean_name(rec.stem) if rec is not None else "params"
        except HcvizError:
            return "params"
