"""The embedded memory store: one SQLite file (``PATH.hcdb`` beside ``PATH.mcap``).

Layout (schema version :data:`SCHEMA_VERSION` in ``PRAGMA user_version``; the file is marked as an
hcviz store by ``PRAGMA application_id`` = :data:`APPLICATION_ID` and ``meta.format``; older
versions are migrated in one transaction by ``_MIGRATIONS``):

* ``sweeps``: one row per processed sweep — waypoint, start, end, the hash of the perception
  parameters that produced its rows, status — and the contiguous id range of its observations.
* ``observations``: kind, sweep, waypoint, time and footprint bbox as columns (what SQL filters
  on); the record (id, kind, sweep, waypoint, t, x, y, z, score, area, angle, inliers, number of
  polygon points) as a float64 blob ``rec`` and the polygon as a float64 (N, 2) blob ``poly``.
  A query returns all matching ``rec`` and ``poly`` concatenated by SQLite (``group_concat``),
  which numpy splits with ``frombuffer`` — no Python work per row.
* ``obs_rtree``: R*Tree over (x, y, t, kind). An entry covers a run of up to 64 observations of one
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

Concurrency: WAL mode, ``busy_timeout``, one short ``BEGIN IMMEDIATE`` transaction per sweep; a
reader (the app) queries while a writer (perception) appends. A process killed at any point leaves
every committed sweep and nothing of the one in flight (SQLite's atomic commit; ``synchronous =
NORMAL`` keeps that against process crashes, a power cut may lose the last sweeps, never the file).
"""

from __future__ import annotations

import json
import os
import sqlite3
import struct
import threading
import time
import uuid
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from itertools import repeat
from operator import attrgetter
from pathlib import Path
from typing import Any

import numpy as np
import shapely

from hcviz.errors import GeoJSONError, StoreError
from hcviz.memory.store import STATUS_DONE, SpatialMode, SweepRecord
from hcviz.observations import Observation, ObservationBatch

SCHEMA_VERSION = 2
APPLICATION_ID = 0x68637664  # "hcvd"
FORMAT = "hcviz-store"
DEFAULT_COVERAGE_RES = 0.2
_SQLITE_MAGIC = b"SQLite format 3\x00"

# Each entry brings a store from version (key - 1) to version key; applied in one transaction.
_MIGRATIONS: dict[int, tuple[str, ...]] = {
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
        # 13 little-endian float64 (_REC_FIELDS); ``poly``: the polygon, float64 (N, 2) xy.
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
}
assert max(_MIGRATIONS) == SCHEMA_VERSION

DEFAULT_INDEX_TILE = 8.0
"""Side (m) of the tiles that split a sweep's observations of one kind into R*Tree entries."""
_GROUP_MAX = 64
_T_SCALE = 1.0 / 3600.0
"""R*Tree time unit: hours since meta.t_ref (keeps float32 precision and balances space and time)."""
_K_SCALE = 1000.0
"""R*Tree kind coordinate: kind_id * this, so that the tree separates kinds first."""

_REC_FIELDS = ("id", "kind_id", "sweep_id", "waypoint_id", "t", "x", "y", "z", "score", "area", "angle_deg",
               "n_points", "npts")
"""The float64 fields of ``observations.rec`` (ints are exact in float64)."""
_REC = len(_REC_FIELDS)
# One aggregate row per query: every record and polygon concatenated in C (group_concat keeps a
# blob's bytes; both aggregates see the rows in the same order), split with numpy.
_COLUMNS = ("count(*), sum(length(o.poly)), CAST(group_concat(o.rec, '') AS BLOB), "
            "CAST(group_concat(o.poly, '') AS BLOB)")
_COLUMNS_ROWS = "o.rec, o.poly"


def _json_default(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f"not JSON-serialisable: {type(value).__name__}")


class SQLiteStore:
    """The SQLite implementation of :class:`hcviz.memory.store.Store` (see the module docstring).

    ``readonly=True`` opens for querying only (the app); ``create=False`` refuses a missing file.
    Opening refuses — and never modifies — a file that is not an hcviz store, a corrupt one
    (``PRAGMA quick_check``, skipped with ``check=False``) and one of a newer schema version;
    an older schema version is migrated (writable opens only).
    """

    def __init__(self, path: str | os.PathLike[str], *, readonly: bool = False, create: bool = True,
                 coverage_res: float = DEFAULT_COVERAGE_RES, index_tile: float = DEFAULT_INDEX_TILE,
                 check: bool = True,
                 busy_timeout_s: float = 30.0) -> None:
        self.path = Path(path)
        self.readonly = readonly
        self._lock = threading.RLock()
        self._kind_ids: dict[str, int] = {}
        self._wp_ids: dict[str, int] = {}
        self._kind_names: np.ndarray = np.zeros(0, dtype=object)
        self._wp_names: np.ndarray = np.zeros(0, dtype=object)
        self._t_ref: float | None = None
        if not self.path.exists():
            if readonly or not create:
                raise StoreError(f"{self.path}: no memory store there")
            self._create(coverage_res, index_tile)
        self._check_header()
        try:
            self._conn = self._connect(busy_timeout_s)
        except sqlite3.Error as exc:  # e.g. the WAL cannot be created beside it (a read-only folder)
            raise StoreError(f"{self.path}: cannot open the memory store ({exc}; is its folder writable?)") from None
        try:
            self._validate(check)
        except BaseException:
            self._conn.close()
            raise
        self._coverage_res = float(self._meta("coverage_res") or DEFAULT_COVERAGE_RES)
        self._index_tile = float(self._meta("index_tile") or DEFAULT_INDEX_TILE)
        self._reload_names()

    # ------------------------------------------------------------------ opening

    @classmethod
    def beside(cls, recording_path: str | os.PathLike[str], **kw: Any) -> SQLiteStore:
        """The store beside a recording: ``PATH.mcap`` (or ``.bag``, ``.db3``) → ``PATH.hcdb``; a
        recording that is a directory (rosbag2, KTH metric rooms) ``DIR/`` → ``DIR.hcdb`` beside it."""
        p = Path(recording_path)
        if p.is_dir():
            p = p.resolve()
            return cls(p.parent / f"{p.name}.hcdb", **kw)
        return cls(p.with_suffix(".hcdb"), **kw)

    def _create(self, coverage_res: float, index_tile: float) -> None:
        if not (coverage_res > 0 and np.isfinite(coverage_res)) or not index_tile > 0:
            raise StoreError(f"{self.path}: coverage resolution and index tile must be > 0, "
                             f"got {coverage_res}, {index_tile}")
        tmp = self.path.with_name(f".{self.path.name}.{uuid.uuid4().hex[:12]}.tmp")
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._create_at(tmp, coverage_res, index_tile)
        except (OSError, sqlite3.Error) as exc:
            raise StoreError(f"{self.path}: cannot create the memory store ({exc})") from exc

    def _create_at(self, tmp: Path, coverage_res: float, index_tile: float) -> None:
        try:
            conn = sqlite3.connect(tmp, isolation_level=None)
            try:
                conn.execute("PRAGMA journal_mode=WAL")
                conn.execute(f"PRAGMA application_id={APPLICATION_ID}")
                self._migrate(conn, 0, tmp)
                conn.execute("INSERT OR REPLACE INTO meta VALUES ('coverage_res', ?)", (repr(float(coverage_res)),))
                conn.execute("INSERT OR REPLACE INTO meta VALUES ('created_t', ?)", (repr(time.time()),))
                conn.execute("INSERT OR REPLACE INTO meta VALUES ('index_tile', ?)", (repr(float(index_tile)),))
            finally:
                conn.close()  # checkpoints the WAL into the file, removes it
            try:
                os.link(tmp, self.path)  # no-clobber: a store created meanwhile by another process wins
            except FileExistsError:
                pass
        finally:
            for p in (tmp, Path(f"{tmp}-wal"), Path(f"{tmp}-shm")):
                if p.exists():
                    p.unlink()

    def _check_header(self) -> None:
        """Refuse a file that is not an hcviz store from its raw header (nothing is opened)."""
        try:
            with open(self.path, "rb") as fh:
                head = fh.read(100)
        except OSError as exc:
            raise StoreError(f"{self.path}: cannot read the memory store ({exc.strerror})") from exc
        if len(head) < 100 or not head.startswith(_SQLITE_MAGIC):
            raise StoreError(f"{self.path}: not an hcviz memory store (not an SQLite database); left untouched")
        (app_id,) = struct.unpack(">I", head[68:72])
        if app_id != APPLICATION_ID:
            raise StoreError(f"{self.path}: not an hcviz memory store (an SQLite database of another "
                             f"application, application_id {app_id:#x}); left untouched")

    def _connect(self, busy_timeout_s: float) -> sqlite3.Connection:
        if self.readonly:
            uri = f"{self.path.resolve().as_uri()}?mode=ro"
            conn = sqlite3.connect(uri, uri=True, isolation_level=None, check_same_thread=False,
                                   timeout=busy_timeout_s)
        else:
            conn = sqlite3.connect(self.path, isolation_level=None, check_same_thread=False,
                                   timeout=busy_timeout_s)
        conn.execute(f"PRAGMA busy_timeout={int(busy_timeout_s * 1000)}")
        conn.execute("PRAGMA cache_size=-65536")
        conn.execute("PRAGMA mmap_size=268435456")
        conn.execute("PRAGMA temp_store=MEMORY")
        conn.execute("PRAGMA automatic_index=OFF")  # never build a throw-away index per query
        if not self.readonly:
            conn.execute("PRAGMA synchronous=NORMAL")
            # checkpoint every ~40 MB of WAL rather than 4 MB: 10x fewer fsyncs while writing
            conn.execute("PRAGMA wal_autocheckpoint=10000")
            conn.execute("PRAGMA journal_size_limit=67108864")
        return conn

    def _validate(self, check: bool) -> None:
        try:
            version = self._conn.execute("PRAGMA user_version").fetchone()[0]
            if version > SCHEMA_VERSION:
                raise StoreError(f"{self.path}: written by schema version {version}; this hcviz reads up "
                                 f"to {SCHEMA_VERSION}; upgrade hcviz")
            if check:
                rows = self._conn.execute("PRAGMA quick_check").fetchall()
                if rows != [("ok",)]:
                    raise StoreError(f"{self.path}: corrupt memory store (quick_check: {rows[0][0]}); "
                                     "left untouched")
            has_meta = self._conn.execute(
                "SELECT 1 FROM sqlite_master WHERE type='table' AND name='meta'").fetchone()
            fmt = has_meta and self._conn.execute("SELECT value FROM meta WHERE key='format'").fetchone()
            if not fmt or fmt[0] != FORMAT:
                raise StoreError(f"{self.path}: not an hcviz memory store (no hcviz meta); left untouched")
            if version < SCHEMA_VERSION:
                if self.readonly:
                    raise StoreError(f"{self.path}: schema version {version} must be migrated to "
                                     f"{SCHEMA_VERSION}; open it once writable")
                self._migrate(self._conn, version, self.path)
        except sqlite3.OperationalError as exc:  # cannot open, locked, ...
            raise StoreError(f"{self.path}: cannot open the memory store ({exc})") from exc
        except sqlite3.DatabaseError as exc:  # corrupt, not a database
            raise StoreError(f"{self.path}: corrupt memory store ({exc}); left untouched") from exc

    @staticmethod
    def _migrate(conn: sqlite3.Connection, from_version: int, path: Path) -> None:
        conn.execute("BEGIN IMMEDIATE")
        try:
            # Re-read under the write lock: another process may have migrated meanwhile.
            current = conn.execute("PRAGMA user_version").fetchone()[0]
            for v in range(max(current, from_version) + 1, SCHEMA_VERSION + 1):
                for stmt in _MIGRATIONS[v]:
                    conn.execute(stmt)
                conn.execute(f"PRAGMA user_version={v}")
            conn.execute("COMMIT")
        except BaseException as exc:
            conn.execute("ROLLBACK")
            if isinstance(exc, sqlite3.Error):
                raise StoreError(f"{path}: migrating the memory store failed ({exc}); nothing changed") from exc
            raise

    # ------------------------------------------------------------------ helpers

    def __enter__(self) -> SQLiteStore:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"SQLiteStore({str(self.path)!r}, readonly={self.readonly})"

    @property
    def coverage_res(self) -> float:
        return self._coverage_res

    def close(self) -> None:
        with self._lock:
            conn = getattr(self, "_conn", None)
            if conn is not None:
                conn.close()
                self._conn = None  # type: ignore[assignment]

    def _c(self) -> sqlite3.Connection:
        if self._conn is None:
            raise StoreError(f"{self.path}: the memory store is closed")
        return self._conn

    def _meta(self, key: str) -> str | None:
        row = self._c().execute("SELECT value FROM meta WHERE key=?", (key,)).fetchone()
        return None if row is None else row[0]

    def _reload_names(self) -> None:
        c = self._c()
        kinds = c.execute("SELECT kind_id, name FROM kinds").fetchall()
        wps = c.execute("SELECT waypoint_id, name FROM waypoints").fetchall()
        self._kind_ids = {name: kid for kid, name in kinds}
        self._wp_ids = {name: wid for wid, name in wps}
        self._kind_names = _lookup(kinds)
        self._wp_names = _lookup(wps)

    def _ensure_t_ref(self) -> float | None:
        if self._t_ref is None:
            v = self._meta("t_ref")
            self._t_ref = None if v is None else float(v)
        return self._t_ref

    @contextmanager
    def _write(self) -> Iterator[sqlite3.Connection]:
        if self.readonly:
            raise StoreError(f"{self.path}: the memory store was opened read-only")
        with self._lock:
            c = self._c()
            try:
                c.execute("BEGIN IMMEDIATE")
            except sqlite3.OperationalError as exc:
                raise StoreError(f"{self.path}: cannot write the memory store ({exc})") from exc
            try:
                yield c
                c.execute("COMMIT")
            except BaseException:
                c.execute("ROLLBACK")
                self._reload_names()
                raise

    @staticmethod
    def _name_id(c: sqlite3.Connection, table: str, id_col: str, name: str) -> int:
        row = c.execute(f"SELECT {id_col} FROM {table} WHERE name=?", (name,)).fetchone()
        if row is not None:
            return int(row[0])
        return int(c.execute(f"INSERT INTO {table}(name) VALUES (?)", (name,)).lastrowid)

    # ------------------------------------------------------------------ writing

    def write_sweep(self, sweep: SweepRecord, observations: Sequence[Observation],
                    coverage_cells: np.ndarray | None = None) -> None:
        """Store one sweep in one transaction, replacing its previous rows and coverage.

        ``coverage_cells``: (K, 2) integer floor cells on this store's lattice
        (:attr:`coverage_res`), e.g. from :func:`hcviz.memory.floor_cells`. The sweep's rows get
        contiguous ids (grouped by kind and index tile, so not in the input order).
        """
        rows = _prepare(self.path, sweep, observations, self._index_tile)
        cov = None
        if coverage_cells is not None:
            cells = np.asarray(coverage_cells)
            if cells.size and (cells.ndim != 2 or cells.shape[1] != 2 or not np.issubdtype(cells.dtype, np.integer)):
                raise ValueError(f"{self.path}: coverage cells of sweep {sweep.sweep_id} must be (K, 2) integers, "
                                 f"got {cells.dtype} {cells.shape}")
            cov = (int(sweep.sweep_id), *_encode_cells(self.path, sweep.sweep_id, cells))
        sid = int(sweep.sweep_id)
        with self._write() as c:
            # kinds and waypoints are never deleted, so their ids are cached once committed
            wp = self._wp_ids.get(sweep.waypoint)
            if wp is None:
                wp = self._name_id(c, "waypoints", "waypoint_id", sweep.waypoint)
            kid_of = np.array([self._kind_ids.get(k) or self._name_id(c, "kinds", "kind_id", k)
                               for k in rows.kinds], np.int64)
            next_id = int(c.execute("SELECT value FROM meta WHERE key='next_id'").fetchone()[0])
            t_ref_v = self._ensure_t_ref()
            if t_ref_v is None:
                t_first = float(rows.t.min()) if rows.n else float(sweep.start_t)
                t_ref_v = float(np.floor(t_first / 86400.0) * 86400.0)
                c.execute("INSERT OR IGNORE INTO meta VALUES ('t_ref', ?)", (repr(t_ref_v),))
                t_ref_v = float(c.execute("SELECT value FROM meta WHERE key='t_ref'").fetchone()[0])
            if c.execute("SELECT 1 FROM sweeps WHERE sweep_id=?", (sid,)).fetchone() is not None:
                self._delete_sweeps(c, [sid])
            c.execute("INSERT INTO sweeps VALUES (?,?,?,?,?,?,?,?,?,?)",
                      (sid, wp, float(sweep.start_t), float(sweep.end_t), sweep.params_hash, sweep.status,
                       rows.n, next_id, next_id + rows.n - 1, time.time()))
            if rows.n:
                kid = kid_of[rows.kind_idx]
                ids = range(next_id, next_id + rows.n)
                rec = rows.rec
                rec[:, 0] = ids
                rec[:, 1] = kid
                rec[:, 2] = sid
                rec[:, 3] = wp
                rb = rec.astype("<f8", copy=False).tobytes()
                w = 8 * _REC
                c.executemany(
                    "INSERT INTO observations VALUES (?,?,?,?,?,?,?,?,?,?,?)",
                    zip(ids, kid.tolist(), repeat(sid), repeat(wp), rows.t.tolist(),
                        *(b.tolist() for b in rows.bbox), [rb[i:i + w] for i in range(0, len(rb), w)], rows.blobs))
                g = rows.groups
                gk = (kid[g.start] * _K_SCALE).tolist()
                c.executemany("INSERT INTO obs_rtree VALUES (?,?,?,?,?,?,?,?,?,?)",
                              zip((g.start + next_id).tolist(), g.minx.tolist(), g.maxx.tolist(), g.miny.tolist(),
                                  g.maxy.tolist(), ((g.mint - t_ref_v) * _T_SCALE).tolist(),
                                  ((g.maxt - t_ref_v) * _T_SCALE).tolist(), gk, gk,
                                  (g.end - 1 + next_id).tolist()))
                kinds_n = np.bincount(rows.kind_idx, minlength=len(rows.kinds))
                c.executemany("INSERT INTO sweep_kinds VALUES (?,?,?)",
                              zip(repeat(sid), kid_of.tolist(), kinds_n.tolist()))
                if rows.meta_json is not None:
                    c.execute("INSERT INTO sweep_meta VALUES (?,?)", (sid, rows.meta_json))
                c.execute("UPDATE meta SET value=? WHERE key='next_id'", (str(next_id + rows.n),))
            if cov is not None:
                c.execute("INSERT INTO coverage VALUES (?,?,?)", cov)
        self._t_ref = t_ref_v
        if any(k not in self._kind_ids for k in rows.kinds) or sweep.waypoint not in self._wp_ids:
            self._reload_names()

    @staticmethod
    def _delete_sweeps(c: sqlite3.Connection, sweep_ids: Sequence[int]) -> int:
        """Delete sweeps with everything they produced (inside a write transaction)."""
        if not sweep_ids:
            return 0
        arg = (json.dumps([int(s) for s in sweep_ids]),)
        ranges = c.execute("SELECT first_id, last_id FROM sweeps WHERE sweep_id IN "
                           "(SELECT value FROM json_each(?)) AND last_id >= first_id", arg).fetchall()
        if ranges:
            # index groups are keyed by their first observation id: probe every id of the range
            c.executemany("DELETE FROM obs_rtree WHERE id IN (SELECT id FROM observations "
                          "WHERE id BETWEEN ? AND ?)", ranges)
            c.executemany("DELETE FROM observations WHERE id BETWEEN ? AND ?", ranges)
        sub = "SELECT value FROM json_each(?)"
        for table in ("sweep_kinds", "sweep_meta", "coverage"):
            c.execute(f"DELETE FROM {table} WHERE sweep_id IN ({sub})", arg)
        return c.execute(f"DELETE FROM sweeps WHERE sweep_id IN ({sub})", arg).rowcount

    def delete_sweep(self, sweep_id: int) -> bool:
        """Remove one sweep (its rows and coverage); True if it was stored."""
        with self._write() as c:
            return self._delete_sweeps(c, [int(sweep_id)]) > 0

    def check_writable(self) -> None:
        """Raise StoreError (one line naming the file) unless a write transaction can be started
        and committed here (a read-only file or folder, a WAL that cannot be created); writes nothing."""
        try:
            with self._write() as c:
                # a write that changes nothing, so that SQLite really needs the WAL and the lock
                c.execute("UPDATE meta SET value = value WHERE key = 'next_id'")
        except sqlite3.Error as exc:
            raise StoreError(f"{self.path}: cannot write the memory store ({exc})") from None

    def invalidate(self, keep_params_hash: str) -> int:
        """Delete every sweep produced by other perception parameters; returns how many.

        ``hcviz.pipeline.process_recording`` does not call this: it replaces a sweep's rows only
        when the new run writes that sweep (:meth:`write_sweep`)."""
        with self._write() as c:
            ids = [r[0] for r in c.execute("SELECT sweep_id FROM sweeps WHERE params_hash != ?",
                                           (keep_params_hash,)).fetchall()]
            return self._delete_sweeps(c, ids)

    # ------------------------------------------------------------------ sweeps

    def sweeps(self, params_hash: str | None = None) -> list[SweepRecord]:
        sql = ("SELECT s.sweep_id, w.name, s.start_t, s.end_t, s.params_hash, s.status FROM sweeps s "
               "JOIN waypoints w ON w.waypoint_id = s.waypoint_id")
        args: tuple[Any, ...] = ()
        if params_hash is not None:
            sql += " WHERE s.params_hash=?"
            args = (params_hash,)
        with self._lock:
            rows = self._c().execute(sql + " ORDER BY s.start_t, s.sweep_id", args).fetchall()
        return [SweepRecord(*r) for r in rows]

    def sweep(self, sweep_id: int) -> SweepRecord | None:
        """One stored sweep, or None."""
        with self._lock:
            r = self._c().execute(
                "SELECT s.sweep_id, w.name, s.start_t, s.end_t, s.params_hash, s.status FROM sweeps s "
                "JOIN waypoints w ON w.waypoint_id = s.waypoint_id WHERE s.sweep_id=?", (int(sweep_id),)).fetchone()
        return None if r is None else SweepRecord(*r)

    def done_sweep_ids(self, params_hash: str) -> set[int]:
        with self._lock:
            rows = self._c().execute("SELECT sweep_id FROM sweeps WHERE params_hash=? AND status=?",
                                     (params_hash, STATUS_DONE)).fetchall()
        return {r[0] for r in rows}

    def sweep_counts(self) -> dict[int, int]:
        """Observations stored per sweep, counted from the rows themselves (not the bookkeeping)."""
        with self._lock:
            rows = self._c().execute(
                "SELECT s.sweep_id, (SELECT COUNT(*) FROM observations o WHERE o.id BETWEEN s.first_id "
                "AND s.last_id AND o.sweep_id = s.sweep_id) FROM sweeps s").fetchall()
            total = self._c().execute("SELECT COUNT(*) FROM observations").fetchone()[0]
        counts = dict(rows)
        if sum(counts.values()) != total:
            raise StoreError(f"{self.path}: {total - sum(counts.values())} observation rows belong to no sweep")
        return counts

    # ------------------------------------------------------------------ queries

    def count(self, kind: str | None = None) -> int:
        with self._lock:
            c = self._c()
            if kind is None:
                return int(c.execute("SELECT COALESCE(SUM(n_obs), 0) FROM sweeps").fetchone()[0])
            kid = self._kind_id(kind)
            if kid is None:
                return 0
            return int(c.execute("SELECT COALESCE(SUM(n), 0) FROM sweep_kinds WHERE kind_id=?",
                                 (kid,)).fetchone()[0])

    def _kind_id(self, kind: str) -> int | None:
        if kind not in self._kind_ids:
            self._reload_names()
        return self._kind_ids.get(kind)

    def query(self, kind: str | Sequence[str] | None = None, *, t0: float | None = None,
              t1: float | None = None, bbox: tuple[float, float, float, float] | None = None,
              polygon: Any = None, waypoint: str | None = None, sweep_ids: Sequence[int] | None = None,
              where: SpatialMode = "intersects") -> ObservationBatch:
        """Observations matching every given filter, as numpy columns ordered by (t, id).

        The R*Tree (or the sweeps' id ranges) pre-selects, exact tests follow: time, kind and
        bbox in SQL on the float64 columns, footprint/polygon tests with shapely (vectorised).
        See :mod:`hcviz.memory.store` for the semantics; every bound is closed.
        """
        if where not in ("intersects", "centroid"):
            raise ValueError(f"where must be 'intersects' or 'centroid', got {where!r}")
        qgeom = None
        region = None
        if bbox is not None:
            xmin, ymin, xmax, ymax = (float(v) for v in bbox)
            if not (xmin <= xmax and ymin <= ymax):
                raise ValueError(f"bbox must be (xmin, ymin, xmax, ymax), got {tuple(bbox)}")
            region = (xmin, ymin, xmax, ymax)
        box = region
        if polygon is not None:
            qgeom = _as_geometry(polygon)
            if qgeom.is_empty:
                return ObservationBatch.empty()
            b = qgeom.bounds
            if region is None:
                region = b
            else:  # pre-select with the overlap of both boxes (Helly: a footprint box meeting both
                # boxes meets their overlap); when they are disjoint, with the bbox alone
                both = (max(region[0], b[0]), max(region[1], b[1]), min(region[2], b[2]), min(region[3], b[3]))
                if both[0] <= both[2] and both[1] <= both[3]:
                    region = both
        if t0 is not None and t1 is not None and t0 > t1:
            return ObservationBatch.empty()
        conds: list[str] = []
        args: list[Any] = []
        with self._lock:
            c = self._c()
            kind_ids: list[int] | None = None
            if kind is not None:
                names = [kind] if isinstance(kind, str) else list(kind)
                kind_ids = sorted({k for k in (self._kind_id(n) for n in names) if k is not None})
                if not kind_ids:
                    return ObservationBatch.empty()
            sweep_list = None
            if sweep_ids is not None:
                sweep_list = json.dumps([int(s) for s in np.asarray(sweep_ids).ravel().tolist()])
            if region is not None or t0 is not None or t1 is not None or (kind_ids is not None and sweep_list is None
                                                                         and waypoint is None):
                t_ref = self._ensure_t_ref()
                if t_ref is None:  # nothing written yet
                    return ObservationBatch.empty()
                sql = (f"SELECT {_COLUMNS} FROM obs_rtree r CROSS JOIN observations o "
                       "ON o.id BETWEEN r.id AND r.last_id")
                if region is not None:
                    conds += ["r.maxx >= ?", "r.minx <= ?", "r.maxy >= ?", "r.miny <= ?",
                              "o.maxx >= ?", "o.minx <= ?", "o.maxy >= ?", "o.miny <= ?"]
                    args += [region[0], region[2], region[1], region[3]] * 2
                if t0 is not None:
                    conds.append("r.maxt >= ?")
                    args.append((float(t0) - t_ref) * _T_SCALE - 1e-3)  # slack; exact test on o.t below
                if t1 is not None:
                    conds.append("r.mint <= ?")
                    args.append((float(t1) - t_ref) * _T_SCALE + 1e-3)
                if kind_ids is not None:
                    conds += ["r.maxk >= ?", "r.mink <= ?"]
                    args += [kind_ids[0] * _K_SCALE, kind_ids[-1] * _K_SCALE]
                if sweep_list is not None:
                    conds.append("o.sweep_id IN (SELECT value FROM json_each(?))")
                    args.append(sweep_list)
                if waypoint is not None:
                    conds.append("o.waypoint_id = (SELECT waypoint_id FROM waypoints WHERE name = ?)")
                    args.append(waypoint)
            elif sweep_list is not None or waypoint is not None:
                sql = f"SELECT {_COLUMNS} FROM sweeps s CROSS JOIN observations o ON o.id BETWEEN s.first_id AND s.last_id"
                if sweep_list is not None:
                    conds.append("s.sweep_id IN (SELECT value FROM json_each(?))")
                    args.append(sweep_list)
                if waypoint is not None:
                    conds.append("s.waypoint_id = (SELECT waypoint_id FROM waypoints WHERE name = ?)")
                    args.append(waypoint)
            else:
                sql = f"SELECT {_COLUMNS} FROM observations o"
            if kind_ids is not None:
                conds.append(f"o.kind_id IN ({','.join(map(str, kind_ids))})")
            if t0 is not None:
                conds.append("o.t >= ?")
                args.append(float(t0))
            if t1 is not None:
                conds.append("o.t <= ?")
                args.append(float(t1))
            if conds:
                sql += " WHERE " + " AND ".join(conds)
            cols = self._fetch(c, sql, args)
            if cols is None:
                return ObservationBatch.empty()
            if int(cols.kind_id.max()) >= len(self._kind_names) or int(cols.wp_id.max()) >= len(self._wp_names):
                self._reload_names()
            kind_names, wp_names = self._kind_names, self._wp_names
        keep = cols.spatial_mask(box, qgeom, where)
        return cols.batch(keep, kind_names, wp_names)

    @staticmethod
    def _fetch(c: sqlite3.Connection, sql: str, args: list[Any]) -> _Columns | None:
        """Run a query built on ``_COLUMNS``: the matching records, concatenated by SQLite."""
        n, poly_len, rec, poly = c.execute(sql, args).fetchone()
        if not n:
            return None
        rec, poly = rec or b"", poly or b""
        if len(rec) != n * 8 * _REC or len(poly) != (poly_len or 0):  # cannot happen; but never guess
            rows = c.execute(sql.replace(_COLUMNS, _COLUMNS_ROWS, 1), args).fetchall()
            rec, poly = b"".join([r[0] for r in rows]), b"".join([r[1] for r in rows])
        return _Columns(rec, poly)

    def meta(self, ids: Sequence[int] | np.ndarray) -> list[dict[str, Any]]:
        """The ``meta`` dicts of observations (same order as ``ids``; {} when none or unknown)."""
        ids_arr = np.asarray(ids, dtype=np.int64).ravel()
        if len(ids_arr) == 0:
            return []
        with self._lock:
            rows = self._c().execute(
                "SELECT s.first_id, s.last_id, m.meta FROM sweeps s JOIN sweep_meta m ON m.sweep_id = s.sweep_id "
                "WHERE s.sweep_id IN (SELECT DISTINCT sweep_id FROM observations WHERE id IN "
                "(SELECT value FROM json_each(?)))", (json.dumps(ids_arr.tolist()),)).fetchall()
        out: list[dict[str, Any]] = [{} for _ in range(len(ids_arr))]
        for first, last, text in rows:
            lst = json.loads(text)
            for j in np.flatnonzero((ids_arr >= first) & (ids_arr <= last)).tolist():
                out[j] = lst[int(ids_arr[j]) - first] or {}
        return out

    # ------------------------------------------------------------------ coverage

    def coverage(self, sweep_ids: Sequence[int] | None = None, t0: float | None = None,
                 t1: float | None = None) -> tuple[np.ndarray, float]:
        """Unique observed floor cells (K, 2) int32 of the chosen sweeps, and the resolution.

        Sweeps are chosen by id and/or by overlapping the closed window: end_t >= t0, start_t <= t1.
        """
        conds, args = [], []
        if sweep_ids is not None:
            conds.append("c.sweep_id IN (SELECT value FROM json_each(?))")
            args.append(json.dumps([int(s) for s in np.asarray(sweep_ids).ravel().tolist()]))
        if t0 is not None:
            conds.append("s.end_t >= ?")
            args.append(float(t0))
        if t1 is not None:
            conds.append("s.start_t <= ?")
            args.append(float(t1))
        sql = "SELECT c.cells FROM coverage c JOIN sweeps s ON s.sweep_id = c.sweep_id"
        if conds:
            sql += " WHERE " + " AND ".join(conds)
        with self._lock:
            blobs = [r[0] for r in self._c().execute(sql, args).fetchall()]
        return _union_cells(blobs), self._coverage_res

    # ------------------------------------------------------------------ reference regions

    def save_reference_regions(self, geojson: dict[str, Any], note: str = "") -> int:
        """Save a new version of the reference regions; returns its version number."""
        if not isinstance(geojson, dict) or geojson.get("type") != "FeatureCollection":
            raise GeoJSONError(f"{self.path}: reference regions must be a GeoJSON FeatureCollection")
        text = json.dumps(geojson, default=_json_default)
        with self._write() as c:
            return int(c.execute("INSERT INTO reference_regions(saved_t, note, geojson) VALUES (?,?,?)",
                                 (time.time(), note, text)).lastrowid)

    def reference_regions(self, version: int | None = None) -> dict[str, Any] | None:
        """The latest (or the given version of the) reference regions, or None."""
        with self._lock:
            if version is None:
                row = self._c().execute(
                    "SELECT geojson FROM reference_regions ORDER BY version DESC LIMIT 1").fetchone()
            else:
                row = self._c().execute("SELECT geojson FROM reference_regions WHERE version=?",
                                        (int(version),)).fetchone()
        return None if row is None else json.loads(row[0])

    def reference_history(self) -> list[tuple[int, float, str]]:
        with self._lock:
            rows = self._c().execute(
                "SELECT version, saved_t, note FROM reference_regions ORDER BY version").fetchall()
        return [(int(v), float(t), str(n)) for v, t, n in rows]


# ---------------------------------------------------------------------- coverage blobs
# A sweep's cells as a bitmap over their bounding box: int32 header (ix0, iy0, w, h), then
# np.packbits of the (w, h) boolean array (ix major). ~50x smaller than the cell list.

_MAX_BITMAP = 1 << 28


def _encode_cells(path: Path, sweep_id: int, cells: np.ndarray) -> tuple[int, bytes]:
    cells = np.asarray(cells).reshape(-1, 2)
    if len(cells) == 0:
        return 0, np.zeros(4, "<i4").tobytes()
    cx, cy = cells[:, 0].astype(np.int64), cells[:, 1].astype(np.int64)
    x0, y0 = int(cx.min()), int(cy.min())
    w, h = int(cx.max()) - x0 + 1, int(cy.max()) - y0 + 1
    if w * h > _MAX_BITMAP or max(abs(x0), abs(y0), abs(x0 + w), abs(y0 + h)) >= 2**31:
        raise ValueError(f"{path}: coverage cells of sweep {sweep_id} span {w} x {h} cells; not a floor patch")
    bm = np.zeros(w * h, bool)
    bm[(cx - x0) * h + (cy - y0)] = True
    head = np.array([x0, y0, w, h], "<i4").tobytes()
    return int(np.count_nonzero(bm)), head + np.packbits(bm).tobytes()


def _union_cells(blobs: list[bytes]) -> np.ndarray:
    """Unique cells (K, 2) int32, sorted by (ix, iy), of the union of encoded bitmaps."""
    heads = np.array([np.frombuffer(b, "<i4", 4) for b in blobs], np.int64).reshape(-1, 4)
    heads = heads[(heads[:, 2] > 0) & (heads[:, 3] > 0)] if len(heads) else heads
    if len(heads) == 0:
        return np.zeros((0, 2), np.int32)
    lo = heads[:, :2].min(axis=0)
    hi = (heads[:, :2] + heads[:, 2:]).max(axis=0)
    out = np.zeros((hi - lo).tolist(), bool)
    for b in blobs:  # one loop per sweep, not per cell
        ix0, iy0, w, h = np.frombuffer(b, "<i4", 4).tolist()
        if w and h:
            bm = np.unpackbits(np.frombuffer(b, np.uint8, offset=16), count=w * h).reshape(w, h).astype(bool)
            out[ix0 - lo[0]:ix0 - lo[0] + w, iy0 - lo[1]:iy0 - lo[1] + h] |= bm
    ix, iy = np.nonzero(out)
    return np.stack([ix + lo[0], iy + lo[1]], axis=1).astype(np.int32)


# ---------------------------------------------------------------------- row preparation


def _lookup(pairs: list[tuple[int, str]]) -> np.ndarray:
    out = np.full(max((i for i, _ in pairs), default=0) + 1, None, dtype=object)
    for i, name in pairs:
        out[i] = name
    return out


class _Groups:
    """Index groups of a sweep: rows start[i]..end[i]-1 (in write order) and their bounds."""

    def __init__(self, start: np.ndarray, n: int, lo: np.ndarray, hi: np.ndarray, t: np.ndarray) -> None:
        self.start = start
        self.end = np.append(start[1:], n)
        mins = np.minimum.reduceat(np.column_stack([lo, t]), start, axis=0)
        maxs = np.maximum.reduceat(np.column_stack([hi, t]), start, axis=0)
        self.minx, self.miny, self.mint = mins.T
        self.maxx, self.maxy, self.maxt = maxs.T


class _Rows:
    """One sweep's observations as the columns written (validated, in write order)."""

    def __init__(self, n: int) -> None:
        self.n = n
        self.kinds: list[str] = []
        self.kind_idx = np.zeros(0, np.int64)
        self.rec = np.zeros((0, _REC))
        self.t = np.zeros(0)
        self.blobs: list[bytes] = []
        self.meta_json: str | None = None
        self.bbox: tuple[np.ndarray, ...] = ()
        self.groups: _Groups


_FIELDS = attrgetter("t", "x", "y", "z", "score", "area", "angle_deg", "n_points", "sweep_id")


def _polygons(obs: list[Observation]) -> tuple[np.ndarray, np.ndarray]:
    """All polygons concatenated (M, 2) float64 and their lengths — one numpy call when they
    are already (N, 2) float arrays (perception's output), else one conversion per polygon."""
    raw = [o.polygon for o in obs]
    try:
        lengths = np.fromiter(map(len, raw), np.int64, len(raw))
        coords = np.concatenate(raw, axis=0, dtype=np.float64) if lengths.sum() else np.zeros((0, 2))
        if coords.ndim == 2 and coords.shape == (int(lengths.sum()), 2):
            return coords, lengths
    except (TypeError, ValueError):
        pass
    polys = [np.asarray(p, dtype=np.float64).reshape(-1, 2) for p in raw]
    lengths = np.fromiter(map(len, polys), np.int64, len(polys))
    return (np.concatenate(polys) if lengths.sum() else np.zeros((0, 2))), lengths


def _prepare(path: Path, sweep: SweepRecord, observations: Sequence[Observation], tile: float) -> _Rows:
    """Validate a sweep's observations and lay them out: sorted by (kind, tile, t), grouped."""
    obs = observations if isinstance(observations, list) else list(observations)
    n = len(obs)
    rows = _Rows(n)
    if not n:
        return rows
    sid = int(sweep.sweep_id)
    allnum = np.array(list(map(_FIELDS, obs)), dtype=np.float64)
    wps = {o.waypoint for o in obs} - {"", sweep.waypoint}
    if wps or (allnum[:, 8] != sid).any():
        i = int(np.flatnonzero((allnum[:, 8] != sid) | np.array([o.waypoint in wps for o in obs]))[0])
        raise ValueError(f"{path}: observation {i} of sweep {sid} says sweep {obs[i].sweep_id} at "
                         f"waypoint {obs[i].waypoint!r} (sweep is at {sweep.waypoint!r})")
    coords0, npts0 = _polygons(obs)
    num = allnum[:, :7]
    if not np.isfinite(num).all() or not np.isfinite(coords0).all():
        ok = np.isfinite(num).all(axis=1)
        if len(coords0):
            bad_pt = ~np.isfinite(coords0).all(axis=1)
            ok &= np.add.reduceat(np.append(bad_pt, False), np.cumsum(npts0) - npts0)[: n] * (npts0 > 0) == 0
        raise ValueError(f"{path}: observation {int(np.flatnonzero(~ok)[0])} of sweep {sid} has a "
                         "non-finite value (NaN or inf)")
    kind_list = [o.kind for o in obs]
    rows.kinds = sorted(set(kind_list))
    kmap = {k: i for i, k in enumerate(rows.kinds)}
    kind_idx = np.array([kmap[k] for k in kind_list], np.int64)
    tx, ty = np.floor(num[:, 1] / tile), np.floor(num[:, 2] / tile)
    order = np.lexsort((num[:, 0], ty, tx, kind_idx))
    num, tx, ty = num[order], tx[order], ty[order]
    rows.t, rows.kind_idx = num[:, 0], kind_idx[order]
    rows.rec = np.empty((n, _REC), np.float64)
    rows.rec[:, 4:11] = num
    rows.rec[:, 11] = allnum[order, 7]
    off0 = np.zeros(n + 1, np.int64)
    np.cumsum(npts0, out=off0[1:])
    gather, off = _ragged_take(off0, order)
    coords = coords0[gather]
    npts = npts0[order]
    rows.rec[:, 12] = npts
    buf = coords.astype("<f8", copy=False).tobytes()
    b16 = (off * 16).tolist()
    rows.blobs = [buf[a:b] for a, b in zip(b16[:-1], b16[1:])]
    if any(o.meta for o in obs):
        ol = order.tolist()
        rows.meta_json = json.dumps([obs[i].meta or None for i in ol], default=_json_default)
    xy = num[:, 1:3]
    lo, hi = xy.copy(), xy.copy()
    has = npts > 0
    if has.all():
        np.minimum(lo, np.minimum.reduceat(coords, off[:-1], axis=0), out=lo)
        np.maximum(hi, np.maximum.reduceat(coords, off[:-1], axis=0), out=hi)
    elif has.any():
        starts = off[:-1][has]
        lo[has] = np.minimum(lo[has], np.minimum.reduceat(coords, starts, axis=0))
        hi[has] = np.maximum(hi[has], np.maximum.reduceat(coords, starts, axis=0))
    rows.bbox = (lo[:, 0], lo[:, 1], hi[:, 0], hi[:, 1])
    # groups: a new one where kind or tile changes, and at most _GROUP_MAX rows each
    new = np.empty(n, bool)
    new[0] = True
    new[1:] = (rows.kind_idx[1:] != rows.kind_idx[:-1]) | (tx[1:] != tx[:-1]) | (ty[1:] != ty[:-1])
    if n > _GROUP_MAX:
        heads = np.flatnonzero(new)
        pos = np.arange(n) - heads[np.cumsum(new) - 1]
        new |= pos % _GROUP_MAX == 0
    start = np.flatnonzero(new)
    rows.groups = _Groups(start, n, lo, hi, rows.t)
    return rows


# ---------------------------------------------------------------------- query results


def _as_geometry(polygon: Any) -> shapely.Geometry:
    if isinstance(polygon, shapely.Geometry):
        geom = polygon
    else:
        arr = np.asarray(polygon, dtype=np.float64)
        if arr.ndim != 2 or arr.shape[1] != 2 or len(arr) < 3:
            raise ValueError(f"polygon must be a shapely geometry or an (N >= 3, 2) ring, got shape {arr.shape}")
        geom = shapely.Polygon(arr)
    shapely.prepare(geom)
    return geom


def _ragged_take(offsets: np.ndarray, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Gather index into the flat coords and the new offsets for rows ``idx`` (vectorised)."""
    starts = offsets[idx]
    lengths = offsets[idx + 1] - starts
    new_off = np.zeros(len(idx) + 1, np.int64)
    np.cumsum(lengths, out=new_off[1:])
    gather = np.repeat(starts - new_off[:-1], lengths) + np.arange(new_off[-1], dtype=np.int64)
    return gather, new_off


class _Columns:
    """Fetched records as numpy columns, split from the concatenated blobs (no loop over rows)."""

    def __init__(self, rec: bytes, poly: bytes) -> None:
        r = np.frombuffer(rec, dtype="<f8").reshape(-1, _REC)
        n = len(r)
        self.id = r[:, 0].astype(np.int64)
        self.kind_id = r[:, 1].astype(np.int64)
        self.sweep_id = r[:, 2].astype(np.int64)
        self.wp_id = r[:, 3].astype(np.int64)
        self.t = r[:, 4].copy()
        self.xyz = r[:, 5:8].copy()
        self.score = r[:, 8].copy()
        self.area = r[:, 9].copy()
        self.angle = r[:, 10].copy()
        self.n_points = r[:, 11].astype(np.int64)
        self.offsets = np.zeros(n + 1, np.int64)
        np.cumsum(r[:, 12].astype(np.int64), out=self.offsets[1:])
        self.coords = np.frombuffer(poly, dtype="<f8").reshape(-1, 2)
        if len(self.coords) != self.offsets[-1]:
            raise StoreError(f"memory store: polygon data of {n} rows is inconsistent")

    def geometries(self, idx: np.ndarray) -> np.ndarray:
        """Shapely geometries of rows ``idx``: the polygon (>= 3 points), else the point (x, y)."""
        out = np.empty(len(idx), dtype=object)
        npts = self.offsets[idx + 1] - self.offsets[idx]
        poly = npts >= 3
        if poly.any():
            pidx = idx[poly]
            gather, off = _ragged_take(self.offsets, pidx)
            ring_of = np.repeat(np.arange(len(pidx)), np.diff(off))
            out[poly] = shapely.polygons(shapely.linearrings(self.coords[gather], indices=ring_of))
        if (~poly).any():
            out[~poly] = shapely.points(self.xyz[idx[~poly], :2])
        return out

    def spatial_mask(self, box: tuple[float, float, float, float] | None, qgeom: Any,
                     where: SpatialMode) -> np.ndarray:
        n = len(self.id)
        keep = np.ones(n, bool)
        if box is None and qgeom is None:
            return keep
        x, y = self.xyz[:, 0], self.xyz[:, 1]
        if where == "centroid":
            if box is not None:
                keep &= (x >= box[0]) & (x <= box[2]) & (y >= box[1]) & (y <= box[3])
            if qgeom is not None and keep.any():
                idx = np.flatnonzero(keep)
                keep[idx] = shapely.intersects_xy(qgeom, x[idx], y[idx])
            return keep
        if box is not None:
            npts = np.diff(self.offsets)
            has = npts >= 3
            minx, maxx, miny, maxy = x.copy(), x.copy(), y.copy(), y.copy()
            if has.any():
                # rows with < 3 points are tested as their point; drop their coords from the reduce
                gather, _ = _ragged_take(self.offsets, np.flatnonzero(has))
                cx, cy = self.coords[gather, 0], self.coords[gather, 1]
                st = np.zeros(int(has.sum()), np.int64)
                np.cumsum(npts[has][:-1], out=st[1:])
                minx[has] = np.minimum.reduceat(cx, st)
                maxx[has] = np.maximum.reduceat(cx, st)
                miny[has] = np.minimum.reduceat(cy, st)
                maxy[has] = np.maximum.reduceat(cy, st)
            inside = (minx >= box[0]) & (maxx <= box[2]) & (miny >= box[1]) & (maxy <= box[3])
            overlap = (maxx >= box[0]) & (minx <= box[2]) & (maxy >= box[1]) & (miny <= box[3])
            partial = np.flatnonzero(overlap & ~inside)
            keep &= inside
            if len(partial):
                boxg = shapely.box(*box)
                shapely.prepare(boxg)
                keep[partial] = shapely.intersects(boxg, self.geometries(partial))
        if qgeom is not None and keep.any():
            idx = np.flatnonzero(keep)
            keep[idx] = shapely.intersects(qgeom, self.geometries(idx))
        return keep

    def batch(self, keep: np.ndarray, kind_names: np.ndarray, wp_names: np.ndarray) -> ObservationBatch:
        idx = np.flatnonzero(keep)
        idx = idx[np.lexsort((self.id[idx], self.t[idx]))]
        gather, off = _ragged_take(self.offsets, idx)
        return ObservationBatch(
            id=self.id[idx], kind=kind_names[self.kind_id[idx]], sweep_id=self.sweep_id[idx], t=self.t[idx],
            xyz=self.xyz[idx], score=self.score[idx], area=self.area[idx], angle_deg=self.angle[idx],
            n_points=self.n_points[idx], poly_coords=self.coords[gather].reshape(-1, 2), poly_offsets=off,
            waypoint=wp_names[self.wp_id[idx]],
        )
