"""The app state's events and user-facing messages (no viser).

Every part of :class:`hcviz.app.state.AppState` changes its data under the one shared lock, then
emits an event through one :class:`Events`; listeners (the viser layers and panels) are called
from whichever thread changed the state and must be thread-safe (viser's handles are).
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from typing import Any

log = logging.getLogger("hcviz.app")

Listener = Callable[..., None]

EVENTS = (
    "params",
    "window",
    "sweep",
    "progress",
    "analysis",
    "reference",
    "draft",
    "selection",
    "layers",
    "message",
    "play",
    "clip",
    "scoring",
    "index",
    "live",
    "filter",
)
"""What a listener may subscribe to (:meth:`Events.on`)."""


class Events:
    """Listeners per event and the messages shown as notifications in every browser."""

    def __init__(self, lock: threading.RLock) -> None:
        self._lock = lock
        self._listeners: dict[str, list[Listener]] = {e: [] for e in EVENTS}
        self.messages: list[tuple[str, str]] = []
        """(level, text) of every notification so far (a page that connects late sees them)."""

    def on(self, event: str, fn: Listener) -> Listener:
        """Call ``fn(*args)`` whenever ``event`` happens (see :data:`EVENTS`)."""
        if event not in self._listeners:
            raise ValueError(f"unknown event {event!r}")
        self._listeners[event].append(fn)
        return fn

    def emit(self, event: str, *args: Any) -> None:
        for fn in list(self._listeners[event]):
            try:
                fn(*args)
            except Exception:  # a broken listener must not break the state
                log.exception("listener for %s failed", event)

    def notify(self, level: str, text: str) -> None:
        """Record a user-facing message (shown as a notification in every browser)."""
        (log.warning if level in ("warning", "error") else log.info)(text)
        with self._lock:
            self.messages.append((level, text))
        self.emit("message", level, text)
