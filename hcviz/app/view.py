"""How the app shows the scene (no viser): clipping clouds under the ceiling, framing the floor.

These are view settings, not analysis parameters: they change what the browser draws, never a
region, a score or the perception cache, so they are not in :mod:`hcviz.params` (nor in saved
parameter files). Their defaults come from the data:

* the *ceiling* of a sweep is the highest dense horizontal layer of its fused cloud (a real
  recording has no world model to ask), and clouds are clipped :data:`CLIP_BELOW_CEILING` under
  it, or at :data:`DEFAULT_CLIP_HEIGHT` when no ceiling is seen (a sweep that never looks up);
* the camera looks down at the observed floor (the occupancy map's known cells, else the
  floor points seen) so that all of it is in view beside the GUI panel.

:class:`ViewSettings` holds them in the app's state, with the layers switched on.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Sequence

import numpy as np

from hcviz.app.events import Events
from hcviz.errors import HcvizError

Bounds = tuple[float, float, float, float]
"""(x0, y0, x1, y1) in the map frame, metres."""

DEFAULT_CLIP_HEIGHT = 2.2
"""Clouds are drawn up to this height (m) when the sweep shows no ceiling."""
CLIP_BELOW_CEILING = 0.2
"""The default clip is this far (m) under the measured ceiling."""
CLIP_MIN, CLIP_MAX, CLIP_STEP = 0.3, 6.0, 0.05
"""The clip slider's range and step (m)."""

CEILING_MIN_HEIGHT = 1.8
"""A ceiling is above this (m): above any table (the table rules stop at 1.1 m) and any seat."""
LAYER_BIN = 0.05
"""Height bins (m) in which horizontal layers are counted."""
LAYER_CONTRAST = 3.0
"""A dense layer holds at least this many times the median count of the occupied height bins…"""
LAYER_SHARE = 0.02
"""…and at least this share of the cloud's points."""
LAYER_MIN_AREA = 1.0
"""…and covers at least this much floor (m²) of its own, in cells of :data:`LAYER_CELL`: a
surface, not a lamp or the top of a wall."""
LAYER_CELL = 0.2
FLOOR_BAND = 0.1
"""Points within this of z = 0 are the observed floor (framing without a map)."""


def ceiling_height(points: np.ndarray) -> float | None:
    """The height of the highest dense horizontal layer above :data:`CEILING_MIN_HEIGHT` in a
    cloud (N, 3) — its median z — or None when there is none (no ceiling in view)."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    if len(pts) < 100:
        return None
    z = pts[:, 2]
    lo = math.floor(float(z.min()) / LAYER_BIN)
    bins = np.floor(z / LAYER_BIN).astype(np.int64) - lo
    counts = np.bincount(bins)
    occupied = counts[counts > 0]
    dense = (counts >= LAYER_CONTRAST * float(np.median(occupied))) & (counts >= LAYER_SHARE * len(z))
    centres = (np.arange(len(counts)) + lo + 0.5) * LAYER_BIN
    cells = np.floor(pts[:, :2] / LAYER_CELL).astype(np.int64)
    keys = cells[:, 0] * 1_000_003 + cells[:, 1]
    for top in np.flatnonzero(dense & (centres >= CEILING_MIN_HEIGHT))[::-1]:
        first = top
        while first > 0 and dense[first - 1]:
            first -= 1
        in_layer = (bins >= first) & (bins <= top)
        around = ((bins >= first - 3) & (bins < first)) | ((bins > top) & (bins <= top + 3))
        # The floor the layer covers where the heights just above and below have nothing (a wall
        # runs through every height; a ceiling, a tabletop or a shelf covers floor of its own).
        own = np.setdiff1d(keys[in_layer], keys[around])
        if len(own) * LAYER_CELL**2 >= LAYER_MIN_AREA:
            return float(np.median(pts[in_layer, 2]))
    return None


def clip_for_ceiling(ceiling: float | None) -> float:
    """The default clip height for a measured ceiling (None: :data:`DEFAULT_CLIP_HEIGHT`), on the
    slider's step (the nearest) and within its range."""
    h = DEFAULT_CLIP_HEIGHT if ceiling is None else ceiling - CLIP_BELOW_CEILING
    h = round(round(h / CLIP_STEP) * CLIP_STEP, 4)
    return float(min(max(h, CLIP_MIN), CLIP_MAX))


def clip_cloud(points: np.ndarray, colors: np.ndarray, height: float) -> tuple[np.ndarray, np.ndarray]:
    """The points (and their colours) at or below ``height``."""
    keep = np.asarray(points)[:, 2] <= height
    return points[keep], colors[keep]


def floor_bounds(points: np.ndarray, margin: float = 0.5) -> Bounds | None:
    """The extent of a cloud's floor points (within :data:`FLOOR_BAND` of z = 0) plus ``margin``;
    None when it shows no floor."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    floor = pts[np.abs(pts[:, 2]) <= FLOOR_BAND]
    if len(floor) < 10:
        return None
    lo, hi = floor[:, :2].min(axis=0), floor[:, :2].max(axis=0)
    return (float(lo[0]) - margin, float(lo[1]) - margin, float(hi[0]) + margin, float(hi[1]) + margin)


def union_bounds(a: Bounds | None, b: Bounds) -> Bounds:
    if a is None:
        return b
    return (min(a[0], b[0]), min(a[1], b[1]), max(a[2], b[2]), max(a[3], b[3]))


DEFAULT_FOV_Y = math.radians(75.0)
"""viser's default vertical field of view (a page reports its own once connected)."""
DEFAULT_ASPECT = 16 / 9
PANEL_PX = 420
"""The GUI panel covers about this many pixels on the right of the page."""
PITCH_DEG = 60.0
"""The camera looks down at this angle below the horizon, from the south."""


def visible_width(image_width: int | None) -> float:
    """The share of the page's width not under the GUI panel."""
    if not image_width:
        return 0.7
    return float(min(1.0, max(0.45, 1.0 - PANEL_PX / float(image_width))))


def camera_axes(pitch_deg: float = PITCH_DEG) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(forward, right, up) of a camera looking north, ``pitch_deg`` below the horizon."""
    p = math.radians(pitch_deg)
    forward = np.array([0.0, math.cos(p), -math.sin(p)])
    right = np.array([1.0, 0.0, 0.0])
    return forward, right, np.cross(right, forward)


def project(points: np.ndarray, position: np.ndarray, pitch_deg: float = PITCH_DEG) -> np.ndarray:
    """(N, 2) tangent-plane coordinates (x right, y up) of points seen from ``position`` with
    :func:`camera_axes`; an axis' screen edge is at ``tan(fov/2)`` of it."""
    forward, right, up = camera_axes(pitch_deg)
    v = np.asarray(points, float) - np.asarray(position, float)
    depth = v @ forward
    return np.column_stack([(v @ right) / depth, (v @ up) / depth])


def floor_camera(
    bounds: Bounds,
    fov_y: float = DEFAULT_FOV_Y,
    aspect: float = DEFAULT_ASPECT,
    width_share: float = 0.7,
    *,
    pitch_deg: float = PITCH_DEG,
    fill: float = 0.9,
    heights: Sequence[float] = (0.0, 1.0),
) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """(position, look_at) of a camera that looks down from the south at the whole floor
    ``bounds`` (and what stands on it up to ``max(heights)``): it fills ``fill`` of the left
    ``width_share`` of a view of vertical field of view ``fov_y`` (radians) and ``aspect``."""
    x0, y0, x1, y1 = bounds
    box = np.array([[x, y, z] for x in (x0, x1) for y in (y0, y1) for z in heights], float)
    ty = math.tan(fov_y / 2)
    tx = ty * aspect
    # The target window in tangent units: the left share of the width, all of the height.
    wx0, wx1 = -tx, -tx + 2 * tx * width_share
    half_w, half_h = fill * (wx1 - wx0) / 2, fill * ty
    cx_t, cy_t = (wx0 + wx1) / 2, 0.0
    forward, right, up = camera_axes(pitch_deg)
    centre = np.array([(x0 + x1) / 2, (y0 + y1) / 2, 0.0])
    ext = max(x1 - x0, y1 - y0, 1.0)
    pos = centre - forward * 2.0 * ext
    for _ in range(12):  # converges in a few steps (perspective makes it not quite linear)
        uv = project(box, pos, pitch_deg)
        depth = float((centre - pos) @ forward)
        (u0, v0), (u1, v1) = uv.min(axis=0), uv.max(axis=0)
        scale = max((u1 - u0) / 2 / half_w, (v1 - v0) / 2 / half_h)
        shift_u, shift_v = (u0 + u1) / 2 - cx_t, (v0 + v1) / 2 - cy_t
        pos = pos + right * shift_u * depth + up * shift_v * depth
        pos = pos - forward * (scale - 1.0) * depth
    look = pos + forward * float(-pos[2] / forward[2])  # where the view's axis meets the floor
    return (
        (float(pos[0]), float(pos[1]), float(pos[2])),
        (float(look[0]), float(look[1]), float(look[2])),
    )


class ViewSettings:
    """What the scene shows (a part of :class:`hcviz.app.state.AppState`): the layers switched on
    and the clouds' clip height, which follows the measured ceiling until the user sets it. Changes
    emit ``layers`` / ``clip``; nothing is recomputed."""

    def __init__(self, layers: dict[str, bool], events: Events, lock: threading.RLock) -> None:
        self.layers = layers
        """Layer name → visible (:data:`hcviz.app.controls.LAYERS`, those this recording has)."""
        self.clip_height = DEFAULT_CLIP_HEIGHT
        """Clouds are drawn without their points above this (m)."""
        self.clip_auto = True
        """The clip follows the measured ceiling until the user sets it."""
        self.ceiling: float | None = None
        """The ceiling height measured in the current sweep's cloud (the last one seen), or None."""
        self._events = events
        self._lock = lock

    def set_layer(self, name: str, visible: bool) -> None:
        if name not in self.layers:
            raise KeyError(f"unknown layer {name!r}")
        with self._lock:
            if self.layers[name] == bool(visible):
                return
            self.layers[name] = bool(visible)
        self._events.emit("layers", name, bool(visible))

    def set_clip_height(self, height: float) -> None:
        """Draw clouds without their points above ``height`` (m); the clip no longer follows the
        ceiling. Out of the slider's range or not finite: HcvizError, nothing changes."""
        h = float(height)
        if not (CLIP_MIN <= h <= CLIP_MAX):
            raise HcvizError(f"Clip clouds above (m): must be in [{CLIP_MIN:g}, {CLIP_MAX:g}] (got {height})")
        self._put_clip(h, auto=False)

    def clip_under_ceiling(self) -> None:
        """Let the clip follow the measured ceiling again (just under it, or the default height)."""
        self._put_clip(None, auto=True)

    def note_ceiling(self, ceiling: float | None) -> None:
        """The scene measured the current sweep's ceiling (None: none in view; the last one stays)."""
        with self._lock:
            if ceiling is not None:
                self.ceiling = float(ceiling)
        self._put_clip(None, auto=None)

    def _put_clip(self, height: float | None, *, auto: bool | None) -> None:
        """Set the clip (``None``: the ceiling's default, when it follows the ceiling) and whether
        it follows the ceiling (``None``: as it was); emits ``clip`` when either changed."""
        with self._lock:
            before = (self.clip_height, self.clip_auto)
            if auto is not None:
                self.clip_auto = auto
            if height is None and self.clip_auto:
                height = clip_for_ceiling(self.ceiling)
            if height is not None:
                self.clip_height = height
            if (self.clip_height, self.clip_auto) == before:
                return
        self._events.emit("clip", self.clip_height)
