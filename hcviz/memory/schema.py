"""The memory store's file: its SQLite schema, migrations, and opening/validating a file.

Layout (schema version :data:`SCHEMA_VERSION` in ``PRAGMA user_version``; the file is marked as an
hcviz store by ``PRAGMA application_id`` = :data:`APPLICATION_ID` and ``meta.format``; older
versions are migrated in one transaction by :data:`MIGRATIONS`):

* ``sweeps``: one row per processed sweep — waypoint, start, end, the hash of the perception
  parameters that produced its rows, status — and the contiguous id range of its observations.
* ``observations``: kind, sweep, waypoint, time and footprint bbox as columns (what SQL filters
  on); the record (id, kind, sweep, waypoint, t, x, y, z, score, area, angle, inliers, number of
  polygon points) as a float64 blob ``rec`` and the polygon as a float64 (N, 2) blob ``poly``.
  A query returns all matching ``rec`` and ``poly`` concatenated by SQLite (``group_concat``),
  which numpy splits with ``frombuffer`` — no Python work per row.
* ``obs_rtree``: R*Tree over (x, y, t, kind) (entries built by :mod:`hcviz.memory.codec`). An entry covers a run of up to 64 observations of one
  sweep, one kind and one ``index_tile`` (8 m) square: their footprint bbox (polygon and centroid)
  in x, y, their time span in t (nearly degenerate: one sweep lasts a minute) in hours since
  ``meta.t_ref`` (32-bit floats keep sub-second precision), the kind as a degenerate interval far
  apart from the others. Entries, not single rows, because an insert into SQLite's R*Tree costs
  ~10 µs, the whole budget of writing 100 k rows/s; with 80-row sweeps there are ~11 entries per
  sweep, and a room-sized query reads ~3x the rows it returns (inside SQLite, before any fetch).
  The R*Tree rounds outwards and groups are coarse, so it only pre-selects: time, kind and bbox are
  then tested exactly in SQL on the float64 columns, footprints against polygons with shapely.
* ``sweep_kinds`` (rows per sweep and kind: ``count``), ``sweep_meta`` (the observations' ``meta``
  dicts, one JSON list per sweep), ``coverage`` (the observed floor cells of each sweep as a bitmap
  over their bbox on the store's lattice of ``meta.coverage_res`` metres).
* ``reference_regions``: every saved version of the manual reference regions (latest = current).
* ``meta.recording_fingerprint``: the fingerprint of the recording the rows were made from
  (:mod:`hcviz.recording.fingerprint`; absent in stores made before it, which are given one).
* ``shelf`` (version 3): the rows a sweep had under earlier perception parameters, up to
  :data:`SHELF_DEPTH` parameter sets per sweep, so that switching back (to a detector used
  before) restores them instead of re-running perception; they are outside every query.

Opening refuses — and never modifies — a file that is not an hcviz store (:func:`check_header`,
:func:`validate`), a corrupt one and one of a newer schema version; an older one is migrated.
"""

from __future__ import annotations

import os
import sqlite3
import time
import uuid
from pathlib import Path

import numpy as np

from hcviz.errors import StoreError

SCHEMA_VERSION = 3
APPLICATION_ID = 0x68637664  # "hcvd"
FORMAT = "hcviz-store"
DEFAULT_COVERAGE_RES = 0.2
SQLITE_MAGIC = b"SQLite format 3\x00"

# Each entry brings a store from version (key - 1) to version key; applied in one transaction.
MIGRATIONS: dict[int, tuple[str, ...]] = {
    1: (
        "CREATE TABLE meta(key TEXT PRIMARY KEY, value TEXT NOT NULL) WITHOUT ROWID",
        "CREATE TABLE kinds(kind_id INTEGER PRIMARY KEY, name TEXT NOT NULL UNIQUE)",
        "CREATE TABLE waypoints(waypoint_id INTEGER PRIMARY KEY, name TEXT NOT NULL UNIQUE)",
        # A sweep's observations are the contiguous id range first_id..last_id.
        """CREATE TABLE sweeps(
            sweep_id INTEGER PRIMARY KEY, waypoint_id INTEGER NOT NULL, start_t REAL NOT NULL,
            end_t REAL NOT NULL, params_hash TEXT NOT NULL, status TEXT NOT NULL,
            n_obs INTEGER NOT NULL, first_id INTEGER NOT NULL, last_id INTEGER NOT NULL,
            written_t REAL NOT NULL)""",
        "CREATE INDEX sweeps_params ON sweeps(params_hash)",
        """CREATE TABLE sweep_kinds(
            sweep_id INTEGER NOT NULL, kind_id INTEGER NOT NULL, n INTEGER NOT NULL,
            PRIMARY KEY (sweep_id, kind_id)) WITHOUT ROWID""",
        # meta of a sweep's observations: one JSON list in id order (null when a row has none)
        "CREATE TABLE sweep_meta(sweep_id INTEGER PRIMARY KEY, meta TEXT NOT NULL)",
        # minx..maxy: bbox of the footprint polygon and the centroid (x, y). ``rec``: the record as
        # 13 little-endian float64 (hcviz.memory.codec.REC_FIELDS); ``poly``: the polygon, float64 (N, 2) xy.
        """CREATE TABLE observations(
            id INTEGER PRIMARY KEY, kind_id INTEGER NOT NULL, sweep_id INTEGER NOT NULL,
            waypoint_id INTEGER NOT NULL, t REAL NOT NULL, minx REAL NOT NULL, miny REAL NOT NULL,
            maxx REAL NOT NULL, maxy REAL NOT NULL, rec BLOB NOT NULL, poly BLOB NOT NULL)""",
        # One entry per index group: observations id..last_id of one sweep, one kind, one tile.
        """CREATE VIRTUAL TABLE obs_rtree USING rtree(
            id, minx, maxx, miny, maxy, mint, maxt, mink, maxk, +last_id)""",
        """CREATE TABLE reference_regions(
            version INTEGER PRIMARY KEY, saved_t REAL NOT NULL, note TEXT NOT NULL,
            geojson TEXT NOT NULL)""",
        f"INSERT INTO meta VALUES ('format', '{FORMAT}'), ('next_id', '1')",
    ),
    2: (
        """CREATE TABLE coverage(
            sweep_id INTEGER PRIMARY KEY, n INTEGER NOT NULL, cells BLOB NOT NULL)""",
        f"INSERT OR IGNORE INTO meta VALUES ('coverage_res', '{DEFAULT_COVERAGE_RES}')",
    ),
    # The shelf: a sweep's rows of earlier perception parameters (another detector, other
    # thresholds), kept when a new run replaces them so that switching back restores them
    # instead of re-running perception. ``rec``/``poly``: the observations' blobs concatenated
    # in id order; ``meta``: their meta list (JSON); ``cells``: the coverage bitmap or NULL.
    3: (
        """CREATE TABLE shelf(
            sweep_id INTEGER NOT NULL, params_hash TEXT NOT NULL, shelved_t REAL NOT NULL,
            waypoint TEXT NOT NULL, start_t REAL NOT NULL, end_t REAL NOT NULL, status TEXT NOT NULL,
            n_obs INTEGER NOT NULL, rec BLOB NOT NULL, poly BLOB NOT NULL, meta TEXT,
            cells BLOB, PRIMARY KEY (sweep_id, params_hash)) WITHOUT ROWID""",
    ),
}
assert max(MIGRATIONS) == SCHEMA_VERSION

SHELF_DEPTH = 3
"""Earlier perception results kept per sweep on the shelf (the oldest beyond this are dropped)."""

DEFAULT_INDEX_TILE = 8.0
"""Side (m) of the tiles that split a sweep's observations of one kind into R*Tree entries."""


def create_store_file(path: Path, coverage_res: float, index_tile: float) -> None:
    """Create an empty store at ``path`` (built beside it, then linked in: never half a file,
    and a store created meanwhile by another process wins)."""
    if not (coverage_res > 0 and np.isfinite(coverage_res)) or not index_tile > 0:
        raise StoreError(
            f"{path}: coverage resolution and index tile must be > 0, got {coverage_res}, {index_tile}"
        )
    tmp = path.with_name(f".{path.name}.{uuid.uuid4().hex[:12]}.tmp")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        _create_at(path, tmp, coverage_res, index_tile)
    except (OSError, sqlite3.Error) as exc:
        raise StoreError(f"{path}: cannot create the memory store ({exc})") from exc


def _create_at(path: Path, tmp: Path, coverage_res: float, index_tile: float) -> None:
    try:
        conn = sqlite3.connect(tmp, isolation_level=None)
        try:
            conn.execute("PRAGMA journal_mode=WAL")
            conn.execute(f"PRAGMA application_id={APPLICATION_ID}")
            migrate(conn, 0, tmp)
            conn.execute(
                "INSERT OR REPLACE INTO meta VALUES ('coverage_res', ?)", (repr(float(coverage_res)),)
            )
            conn.execute("INSERT OR REPLACE INTO meta VALUES ('created_t', ?)", (repr(time.time()),))
            conn.execute("INSERT OR REPLACE INTO meta VALUES ('index_tile', ?)", (repr(float(index_tile)),))
        finally:
            conn.close()  # checkpoints the WAL into the file, removes it
        try:
            os.link(tmp, path)  # no-clobber: a store created meanwhile by another process wins
        except FileExistsError:
            pass
    finally:
        for p in (tmp, Path(f"{tmp}-wal"), Path(f"{tmp}-shm")):
            if p.exists():
                p.unlink()


def check_header(path: Path) -> None:
    """Refuse a file that is not an hcviz store, from its header (nothing is written).

    The header is read through SQLite (``mode=ro&immutable=1``: no lock, no ``-wal``/``-shm``
    touched or created), never with a plain ``open()``: closing any descriptor of a file drops every
    POSIX lock this process holds on it, the shared locks of its open SQLite connections included,
    so another process's last close would then delete the WAL under those connections ("database
    disk image is malformed"). SQLite's own close keeps a descriptor open while locks are held.
    """
    try:
        size = path.stat().st_size
        readable = os.access(path, os.R_OK)
    except OSError as exc:
        raise StoreError(f"{path}: cannot read the memory store ({exc.strerror})") from exc
    if not readable:
        raise StoreError(f"{path}: cannot read the memory store (Permission denied)")
    if size < 100:
        raise StoreError(f"{path}: not an hcviz memory store (not an SQLite database); left untouched")
    try:
        conn = sqlite3.connect(f"{path.resolve().as_uri()}?mode=ro&immutable=1", uri=True)
    except sqlite3.Error as exc:
        raise StoreError(f"{path}: cannot read the memory store ({exc})") from None
    try:
        (app_id,) = conn.execute("PRAGMA application_id").fetchone()
    except sqlite3.DatabaseError as exc:
        if getattr(exc, "sqlite_errorname", "") == "SQLITE_NOTADB":
            raise StoreError(
                f"{path}: not an hcviz memory store (not an SQLite database); left untouched"
            ) from None
        raise StoreError(f"{path}: cannot read the memory store ({exc})") from None
    finally:
        conn.close()
    if app_id != APPLICATION_ID:
        raise StoreError(
            f"{path}: not an hcviz memory store (an SQLite database of another "
            f"application, application_id {app_id:#x}); left untouched"
        )


def connect(path: Path, readonly: bool, busy_timeout_s: float) -> sqlite3.Connection:
    """A connection with the store's pragmas (read-only: ``mode=ro``); raises sqlite3.Error."""
    if readonly:
        uri = f"{path.resolve().as_uri()}?mode=ro"
        conn = sqlite3.connect(
            uri, uri=True, isolation_level=None, check_same_thread=False, timeout=busy_timeout_s
        )
    else:
        conn = sqlite3.connect(path, isolation_level=None, check_same_thread=False, timeout=busy_timeout_s)
    conn.execute(f"PRAGMA busy_timeout={int(busy_timeout_s * 1000)}")
    conn.execute("PRAGMA cache_size=-65536")
    conn.execute("PRAGMA mmap_size=268435456")
    conn.execute("PRAGMA temp_store=MEMORY")
    conn.execute("PRAGMA automatic_index=OFF")  # never build a throw-away index per query
    if not readonly:
        conn.execute("PRAGMA synchronous=NORMAL")
        # checkpoint every ~40 MB of WAL rather than 4 MB: 10x fewer fsyncs while writing
        conn.execute("PRAGMA wal_autocheckpoint=10000")
        conn.execute("PRAGMA journal_size_limit=67108864")
    return conn


def validate(conn: sqlite3.Connection, path: Path, readonly: bool, check: bool) -> None:
    """Refuse a newer schema, a corrupt file (``quick_check`` when ``check``), one without hcviz
    meta; migrate an older schema (writable connections only)."""
    try:
        version = conn.execute("PRAGMA user_version").fetchone()[0]
        if version > SCHEMA_VERSION:
            raise StoreError(
                f"{path}: written by schema version {version}; this hcviz reads up "
                f"to {SCHEMA_VERSION}; upgrade hcviz"
            )
        if check:
            rows = conn.execute("PRAGMA quick_check").fetchall()
            if rows != [("ok",)]:
                raise StoreError(f"{path}: corrupt memory store (quick_check: {rows[0][0]}); left untouched")
        has_meta = conn.execute("SELECT 1 FROM sqlite_master WHERE type='table' AND name='meta'").fetchone()
        fmt = has_meta and conn.execute("SELECT value FROM meta WHERE key='format'").fetchone()
        if not fmt or fmt[0] != FORMAT:
            raise StoreError(f"{path}: not an hcviz memory store (no hcviz meta); left untouched")
        if version < SCHEMA_VERSION:
            if readonly:
                raise StoreError(
                    f"{path}: schema version {version} must be migrated to "
                    f"{SCHEMA_VERSION}; open it once writable"
                )
            migrate(conn, version, path)
    except sqlite3.OperationalError as exc:  # cannot open, locked, ...
        raise StoreError(f"{path}: cannot open the memory store ({exc})") from exc
    except sqlite3.DatabaseError as exc:  # corrupt, not a database
        raise StoreError(f"{path}: corrupt memory store ({exc}); left untouched") from exc


def migrate(conn: sqlite3.Connection, from_version: int, path: Path) -> None:
    """Bring the store to :data:`SCHEMA_VERSION` in one transaction (nothing changes on failure)."""
    conn.execute("BEGIN IMMEDIATE")
    try:
        # Re-read under the write lock: another process may have migrated meanwhile.
        current = conn.execute("PRAGMA user_version").fetchone()[0]
        for v in range(max(current, from_version) + 1, SCHEMA_VERSION + 1):
            for stmt in MIGRATIONS[v]:
                conn.execute(stmt)
            conn.execute(f"PRAGMA user_version={v}")
        conn.execute("COMMIT")
    except BaseException as exc:
        conn.execute("ROLLBACK")
        if isinstance(exc, sqlite3.Error):
            raise StoreError(f"{path}: migrating the memory store failed ({exc}); nothing changed") from exc
        raise
