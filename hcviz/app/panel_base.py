"""What every GUI panel of the app shares (no handles of its own): reading values the page sent
(:func:`page_number`, :func:`page_text`), the guard that keeps a state → GUI update from echoing
back into the state (:class:`Guard`), and small helpers of the panels."""

from __future__ import annotations

import math
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, Protocol, TypeVar

import numpy as np
from shapely.geometry import Point

from hcviz.app.state import AppState
from hcviz.errors import HcvizError

NO_REGION = "(none)"
"""A region dropdown's "no region" choice (the Annotation and Occupancy folders)."""
MAX_TEXT = 200
"""Text boxes (labels, names) keep at most this many characters of what the page sends."""


def page_number(control: str, value: Any) -> float:
    """A finite number from the page, or an HcvizError naming the control."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise HcvizError(f"{control}: must be a number (got {type(value).__name__})")
    if not math.isfinite(float(value)):
        raise HcvizError(f"{control}: must be finite (got {value})")
    return float(value)


def page_text(value: Any) -> str:
    """Printable text of at most :data:`MAX_TEXT` characters from a page's text box."""
    text = value if isinstance(value, str) else str(value)
    return "".join(ch if ch.isprintable() else " " for ch in text[:MAX_TEXT])


T = TypeVar("T")
T_co = TypeVar("T_co", covariant=True)


class ShowsValue(Protocol[T_co]):
    """A viser handle with a value (an input, the progress bar)."""

    @property
    def value(self) -> T_co: ...


def show_value(handle: ShowsValue[T], value: T) -> None:
    """Set what a handle shows (viser's ``value`` setter is apart from its getter, so mypy reads
    the property as read-only: the one place that says so)."""
    handle.value = value  # type: ignore[misc]


def fmt_time(t: float) -> str:
    return datetime.fromtimestamp(t, tz=UTC).strftime("%Y-%m-%d %H:%M")


class Guard:
    """State → GUI updates (another browser moved a slider, a preset changed the window, a
    recompute finished) run under :meth:`syncing`, per thread, so that setting a handle's value
    from the state does not echo back into the state; :meth:`page_value` reports a bad value the
    page sent."""

    def __init__(self, state: AppState) -> None:
        self._state = state
        self._local = threading.local()

    @contextmanager
    def syncing(self) -> Iterator[None]:
        prev = getattr(self._local, "syncing", False)
        self._local.syncing = True
        try:
            yield
        finally:
            self._local.syncing = prev

    @contextmanager
    def page_value(self, control: str, show: Callable[[], None]) -> Iterator[None]:
        """Run a callback on a value the page sent: a bad one is reported (one line naming the
        control) and the control shows the state's value again; nothing else changes."""
        try:
            yield
        except (HcvizError, ValueError, TypeError, KeyError, OverflowError) as exc:
            text = str(exc) if isinstance(exc, HcvizError) else f"{control}: not a usable value ({exc})"
            self._state.notify("error", text[:300])
            show()

    def user(self) -> bool:
        """True when a callback comes from a user (not from the state being shown)."""
        return not getattr(self._local, "syncing", False)


def recording_labels(names: list[str]) -> dict[str, str]:
    """Short labels of recordings (their file names; the folder added where two share a name)
    → their names in the memory."""
    out: dict[str, str] = {}
    for name in names:
        p = Path(name)
        label = p.name if sum(Path(n).name == p.name for n in names) == 1 else f"{p.parent.name}/{p.name}"
        while label in out:
            label = f"{label} ({len(out)})"
        out[label] = name
    return out


def floor_point(origin: Any, direction: Any, z: float = 0.0) -> tuple[float, float] | None:
    """Where a click ray meets the floor plane z = ``z`` (None if it points away)."""
    o = np.asarray(origin, float)
    d = np.asarray(direction, float)
    if abs(d[2]) < 1e-9:
        return None
    t = (z - o[2]) / d[2]
    if t <= 0:
        return None
    p = o + t * d
    return float(p[0]), float(p[1])


def region_at(state: AppState, x: float, y: float) -> str | None:
    """The id of the smallest final region at (x, y) (within 5 cm of its outline), or None."""
    a = state.analysis
    if a is None:
        return None
    hits = [(r.area, str(r.id)) for r in a.reasoning.regions if r.polygon.buffer(0.05).contains(Point(x, y))]
    return min(hits)[1] if hits else None


class RegionClicks:
    """A folder whose region dropdown (``region``) a click on a final region's fill selects; the
    click ray is met with the floor plane at ``click_z``."""

    state: AppState
    region: ShowsValue[str]
    click_z: float

    def click_event(self, event: Any) -> None:
        """A click on a final region's fill (a scene pointer event)."""
        xy = floor_point(event.ray_origin, event.ray_direction, self.click_z)
        if xy is not None:
            self.click(*xy)

    def click(self, x: float, y: float) -> str | None:
        """A click on the floor at (x, y): select the (smallest) final region there."""
        rid = region_at(self.state, x, y)
        if rid is not None:
            show_value(self.region, rid)  # fires show_region
        return rid
