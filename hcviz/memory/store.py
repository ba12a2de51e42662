"""The memory interface the rest of hcviz uses (``Store``), independent of the backend.

The embedded default is :class:`hcviz.memory.sqlite.SQLiteStore` (``hcviz.memory.open_store``
opens one); a server backend (PostgreSQL/PostGIS, several robots sharing one memory) implements
the same protocol and the callers (pipeline, reasoning, app) do not change.

Query semantics every backend follows (all bounds are *closed*: touching a boundary counts):

* ``kind``: one kind, a sequence of kinds, or ``None`` (all).
* ``t0`` / ``t1``: ``t0 <= t <= t1`` on the observation time (either may be omitted).
* ``bbox`` = ``(xmin, ymin, xmax, ymax)`` and ``polygon`` (a shapely geometry or an (N, 2) ring):
  with ``where="intersects"`` (default) an observation matches when its footprint polygon
  intersects the region (an observation with fewer than 3 polygon points is tested as the point
  (x, y)); with ``where="centroid"`` when its (x, y) lies in the region (boundary included).
  Both given: both must hold.
* ``waypoint`` / ``sweep_ids``: the sweep's waypoint / the sweep ids.
* Results are ordered by (t, id).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Literal, Protocol, TypedDict, runtime_checkable

import numpy as np
from shapely.geometry.base import BaseGeometry

from hcviz.observations import Observation, ObservationBatch

SpatialMode = Literal["intersects", "centroid"]
PolygonLike = BaseGeometry | np.ndarray | Sequence[Sequence[float]]
"""A query polygon: a shapely geometry or an (N >= 3, 2) ring."""


class QueryArgs(TypedDict, total=False):
    """The keyword arguments of :meth:`Store.query` after ``kind``."""

    t0: float | None
    t1: float | None
    bbox: tuple[float, float, float, float] | None
    polygon: PolygonLike | None
    waypoint: str | None
    sweep_ids: Sequence[int] | None
    where: SpatialMode


STATUS_DONE = "done"
"""Status of a sweep whose perception finished; ``done_sweep_ids`` only reports these."""


@dataclass(frozen=True)
class SweepRecord:
    """One processed sweep: where, when, which perception parameters produced its rows."""

    sweep_id: int
    waypoint: str
    start_t: float
    end_t: float
    params_hash: str
    status: str = STATUS_DONE
    """``"done"``, or e.g. ``"failed"`` for a sweep perception could not process (kept so the
    pipeline does not retry it with the same parameters, but never reported as done)."""


@runtime_checkable
class Store(Protocol):
    """The spatio-temporal memory of observations, floor coverage and reference regions."""

    @property
    def coverage_res(self) -> float:
        """Cell size (m) of the global floor lattice coverage cells are given on."""
        ...

    def write_sweep(
        self,
        sweep: SweepRecord,
        observations: Sequence[Observation],
        coverage_cells: np.ndarray | None = None,
    ) -> None:
        """Store one sweep atomically (replacing what was stored for it before)."""
        ...

    def sweeps(self, params_hash: str | None = None) -> list[SweepRecord]:
        """The stored sweeps (of one parameter hash), ordered by start time."""
        ...

    def done_sweep_ids(self, params_hash: str) -> set[int]:
        """Sweeps stored as done with these perception parameters (the pipeline skips them)."""
        ...

    def shelved(self, params_hash: str) -> set[int]:
        """Sweeps with rows of these perception parameters put aside by a later run."""
        ...

    def restore(self, sweep_id: int, params_hash: str) -> bool:
        """Make a sweep's put-aside rows of ``params_hash`` current again (False when none)."""
        ...

    def invalidate(self, keep_params_hash: str) -> int:
        """Delete every sweep (rows, coverage) produced by another hash; returns sweeps removed."""
        ...

    def query(
        self,
        kind: str | Sequence[str] | None = None,
        *,
        t0: float | None = None,
        t1: float | None = None,
        bbox: tuple[float, float, float, float] | None = None,
        polygon: PolygonLike | None = None,
        waypoint: str | None = None,
        sweep_ids: Sequence[int] | None = None,
        where: SpatialMode = "intersects",
    ) -> ObservationBatch:
        """The matching observations as columnar numpy arrays (see the module docstring)."""
        ...

    def count(self, kind: str | None = None) -> int:
        """Number of stored observations (of one kind)."""
        ...

    def meta(self, ids: Sequence[int] | np.ndarray) -> list[dict[str, object]]:
        """The ``meta`` dicts of the observations with these ids (same order; {} when unknown)."""
        ...

    def coverage(
        self, sweep_ids: Sequence[int] | None = None, t0: float | None = None, t1: float | None = None
    ) -> tuple[np.ndarray, float]:
        """Observed floor cells ``(K, 2) int32`` (unique, sorted) of the chosen sweeps, and the
        lattice resolution; sweeps are chosen by id and/or by overlapping ``[t0, t1]``."""
        ...

    def save_reference_regions(self, geojson: Mapping[str, object], note: str = "") -> int:
        """Save a new version of the reference regions (a GeoJSON FeatureCollection)."""
        ...

    def reference_regions(self) -> dict[str, object] | None:
        """The latest saved reference regions, or None."""
        ...

    def reference_history(self) -> list[tuple[int, float, str]]:
        """Every saved version: (version, saved time, note), oldest first."""
        ...

    def recording_fingerprint(self) -> str | None:
        """The fingerprint of the recording the rows were made from, as recorded (None: none yet;
        the text is :class:`hcviz.recording.fingerprint.Fingerprint`'s, opaque to the store)."""
        ...

    def record_fingerprint(
        self, text: str, *, expect: str | None, shelve_as: str | None = None, unshelve: str | None = None
    ) -> int | None:
        """Record ``text`` as the recording's fingerprint, in one transaction, if the one recorded
        is still ``expect`` (else nothing is done: None). ``shelve_as``: the recording was
        replaced — first every sweep's rows go to the shelf under ``PARAMS@shelve_as`` (and the
        shelf's untagged entries get that tag too), out of every query and of :meth:`shelved`;
        ``unshelve``: the shelf's entries tagged so (the recording now there was stored before)
        become plain ones again (:meth:`restore` brings them back). Returns the sweeps shelved."""
        ...

    def check_writable(self) -> None:
        """Raise StoreError (one line) unless the store can be written; writes nothing."""
        ...

    def close(self) -> None: ...


def lattice_cells(xy: np.ndarray, res: float) -> np.ndarray:
    """Unique lattice cells ``(K, 2) int32`` (ix = floor(x / res), iy = floor(y / res)) of xy points
    (non-finite rows dropped), sorted by (ix, iy)."""
    xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    xy = xy[np.isfinite(xy).all(axis=1)]
    cells = np.floor(xy / res).astype(np.int32)
    return unique_cells(cells)


def unique_cells(cells: np.ndarray) -> np.ndarray:
    """Unique rows of an ``(K, 2) int32`` cell array, sorted by (ix, iy), without a Python loop."""
    cells = np.ascontiguousarray(np.asarray(cells, dtype=np.int32).reshape(-1, 2))
    if len(cells) == 0:
        return np.zeros((0, 2), np.int32)
    key = (cells[:, 0].astype(np.int64) << 32) | (cells[:, 1].astype(np.int64) + 2**31)
    key = np.unique(key)
    return np.stack([(key >> 32).astype(np.int32), ((key & 0xFFFFFFFF) - 2**31).astype(np.int32)], axis=1)
