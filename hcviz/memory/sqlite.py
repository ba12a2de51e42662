"""The embedded memory store: one SQLite file (``PATH.hcdb`` beside ``PATH.mcap``).

:class:`SQLiteStore` reads and writes; the file's layout, migrations and validation are
:mod:`hcviz.memory.schema`, the packing of observations into blobs and R*Tree groups
:mod:`hcviz.memory.codec`.

Concurrency: WAL mode, ``busy_timeout``, one short ``BEGIN IMMEDIATE`` transaction per sweep; a
reader (the app) queries while a writer (perception) appends. A process killed at any point leaves
every committed sweep and nothing of the one in flight (SQLite's atomic commit; ``synchronous =
NORMAL`` keeps that against process crashes, a power cut may lose the last sweeps, never the file).
"""

from __future__ import annotations

import json
import os
import sqlite3
import threading
import time
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from itertools import repeat
from pathlib import Path
from typing import Any, TypedDict, Unpack, cast

import numpy as np

from hcviz.errors import GeoJSONError, StoreError
from hcviz.memory import schema
from hcviz.memory.codec import (
    COLUMNS,
    COLUMNS_ROWS,
    K_SCALE,
    REC_WIDTH,
    T_SCALE,
    Columns,
    SpatialFilter,
    coverage_blob,
    json_default,
    name_lookup,
    prepare_rows,
    union_cells,
)
from hcviz.memory.schema import (
    APPLICATION_ID,
    DEFAULT_COVERAGE_RES,
    DEFAULT_INDEX_TILE,
    FORMAT,
    SCHEMA_VERSION,
)
from hcviz.memory.store import STATUS_DONE, PolygonLike, SpatialMode, SweepRecord
from hcviz.observations import Observation, ObservationBatch

__all__ = [
    "APPLICATION_ID",
    "DEFAULT_COVERAGE_RES",
    "DEFAULT_INDEX_TILE",
    "FORMAT",
    "SCHEMA_VERSION",
    "SQLiteStore",
]


class SQLiteOptions(TypedDict, total=False):
    """The keyword arguments of :class:`SQLiteStore` after ``path``."""

    readonly: bool
    create: bool
    coverage_res: float
    index_tile: float
    check: bool
    busy_timeout_s: float


class SQLiteStore:
    """The SQLite implementation of :class:`hcviz.memory.store.Store` (see the module docstring).

    ``readonly=True`` opens for querying only (the app); ``create=False`` refuses a missing file.
    Opening refuses — and never modifies — a file that is not an hcviz store, a corrupt one
    (``PRAGMA quick_check``, skipped with ``check=False``) and one of a newer schema version;
    an older schema version is migrated (writable opens only).
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        readonly: bool = False,
        create: bool = True,
        coverage_res: float = DEFAULT_COVERAGE_RES,
        index_tile: float = DEFAULT_INDEX_TILE,
        check: bool = True,
        busy_timeout_s: float = 30.0,
    ) -> None:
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
            schema.create_store_file(self.path, coverage_res, index_tile)
        schema.check_header(self.path)
        try:
            self._conn = schema.connect(self.path, readonly, busy_timeout_s)
        except sqlite3.Error as exc:  # e.g. the WAL cannot be created beside it (a read-only folder)
            raise StoreError(
                f"{self.path}: cannot open the memory store ({exc}; is its folder writable?)"
            ) from None
        try:
            schema.validate(self._conn, self.path, readonly, check)
        except BaseException:
            self._conn.close()
            raise
        self._coverage_res = float(self._meta("coverage_res") or DEFAULT_COVERAGE_RES)
        self._index_tile = float(self._meta("index_tile") or DEFAULT_INDEX_TILE)
        self._reload_names()

    # ------------------------------------------------------------------ opening

    @classmethod
    def beside(cls, recording_path: str | os.PathLike[str], **kw: Unpack[SQLiteOptions]) -> SQLiteStore:
        """The store beside a recording: ``PATH.mcap`` (or ``.bag``, ``.db3``) → ``PATH.hcdb``; a
        recording that is a directory (rosbag2, KTH metric rooms) ``DIR/`` → ``DIR.hcdb`` beside it."""
        p = Path(recording_path)
        if p.is_dir():
            p = p.resolve()
            return cls(p.parent / f"{p.name}.hcdb", **kw)
        return cls(p.with_suffix(".hcdb"), **kw)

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
        self._kind_names = name_lookup(kinds)
        self._wp_names = name_lookup(wps)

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
        # an INSERT sets lastrowid
        return int(cast(int, c.execute(f"INSERT INTO {table}(name) VALUES (?)", (name,)).lastrowid))

    # ------------------------------------------------------------------ writing

    def write_sweep(
        self,
        sweep: SweepRecord,
        observations: Sequence[Observation],
        coverage_cells: np.ndarray | None = None,
    ) -> None:
        """Store one sweep in one transaction, replacing its previous rows and coverage.

        ``coverage_cells``: (K, 2) integer floor cells on this store's lattice
        (:attr:`coverage_res`), e.g. from :func:`hcviz.memory.lattice_cells`. The sweep's rows get
        contiguous ids (grouped by kind and index tile, so not in the input order).
        """
        rows = prepare_rows(self.path, sweep, observations, self._index_tile)
        enc = coverage_blob(self.path, sweep.sweep_id, coverage_cells)
        cov = None if enc is None else (int(sweep.sweep_id), *enc)
        sid = int(sweep.sweep_id)
        with self._write() as c:
            # kinds and waypoints are never deleted, so their ids are cached once committed
            wp = self._wp_ids.get(sweep.waypoint)
            if wp is None:
                wp = self._name_id(c, "waypoints", "waypoint_id", sweep.waypoint)
            kid_of = np.array(
                [self._kind_ids.get(k) or self._name_id(c, "kinds", "kind_id", k) for k in rows.kinds],
                np.int64,
            )
            next_id = int(c.execute("SELECT value FROM meta WHERE key='next_id'").fetchone()[0])
            t_ref_v = self._ensure_t_ref()
            if t_ref_v is None:
                t_first = float(rows.t.min()) if rows.n else float(sweep.start_t)
                t_ref_v = float(np.floor(t_first / 86400.0) * 86400.0)
                c.execute("INSERT OR IGNORE INTO meta VALUES ('t_ref', ?)", (repr(t_ref_v),))
                t_ref_v = float(c.execute("SELECT value FROM meta WHERE key='t_ref'").fetchone()[0])
            old = c.execute("SELECT params_hash, status FROM sweeps WHERE sweep_id=?", (sid,)).fetchone()
            if old is not None:
                if old[0] != sweep.params_hash and old[1] == STATUS_DONE:
                    self._shelve(c, sid)
                self._delete_sweeps(c, [sid])
            c.execute("DELETE FROM shelf WHERE sweep_id=? AND params_hash=?", (sid, sweep.params_hash))
            c.execute(
                "INSERT INTO sweeps VALUES (?,?,?,?,?,?,?,?,?,?)",
                (
                    sid,
                    wp,
                    float(sweep.start_t),
                    float(sweep.end_t),
                    sweep.params_hash,
                    sweep.status,
                    rows.n,
                    next_id,
                    next_id + rows.n - 1,
                    time.time(),
                ),
            )
            if rows.n:
                kid = kid_of[rows.kind_idx]
                ids = range(next_id, next_id + rows.n)
                rec = rows.rec
                rec[:, 0] = ids
                rec[:, 1] = kid
                rec[:, 2] = sid
                rec[:, 3] = wp
                rb = rec.astype("<f8", copy=False).tobytes()
                w = 8 * REC_WIDTH
                c.executemany(
                    "INSERT INTO observations VALUES (?,?,?,?,?,?,?,?,?,?,?)",
                    zip(
                        ids,
                        kid.tolist(),
                        repeat(sid),
                        repeat(wp),
                        rows.t.tolist(),
                        *(b.tolist() for b in rows.bbox),
                        [rb[i : i + w] for i in range(0, len(rb), w)],
                        rows.blobs,
                    ),
                )
                g = rows.groups
                gk = (kid[g.start] * K_SCALE).tolist()
                c.executemany(
                    "INSERT INTO obs_rtree VALUES (?,?,?,?,?,?,?,?,?,?)",
                    zip(
                        (g.start + next_id).tolist(),
                        g.minx.tolist(),
                        g.maxx.tolist(),
                        g.miny.tolist(),
                        g.maxy.tolist(),
                        ((g.mint - t_ref_v) * T_SCALE).tolist(),
                        ((g.maxt - t_ref_v) * T_SCALE).tolist(),
                        gk,
                        gk,
                        (g.end - 1 + next_id).tolist(),
                    ),
                )
                kinds_n = np.bincount(rows.kind_idx, minlength=len(rows.kinds))
                c.executemany(
                    "INSERT INTO sweep_kinds VALUES (?,?,?)",
                    zip(repeat(sid), kid_of.tolist(), kinds_n.tolist()),
                )
                if rows.meta_json is not None:
                    c.execute("INSERT INTO sweep_meta VALUES (?,?)", (sid, rows.meta_json))
                c.execute("UPDATE meta SET value=? WHERE key='next_id'", (str(next_id + rows.n),))
            if cov is not None:
                c.execute("INSERT INTO coverage VALUES (?,?,?)", cov)
        self._t_ref = t_ref_v
        if any(k not in self._kind_ids for k in rows.kinds) or sweep.waypoint not in self._wp_ids:
            self._reload_names()

    @staticmethod
    def _shelve(c: sqlite3.Connection, sweep_id: int, tag: str = "") -> None:
        """Copy a stored sweep's rows onto the shelf (inside a write transaction) under their
        parameters' hash (+ ``tag``), keeping at most ``SHELF_DEPTH`` parameter sets per sweep
        (the most recently shelved)."""
        row = c.execute(
            "SELECT w.name, s.start_t, s.end_t, s.params_hash, s.status, s.n_obs, s.first_id, s.last_id "
            "FROM sweeps s JOIN waypoints w ON w.waypoint_id = s.waypoint_id WHERE s.sweep_id=?",
            (sweep_id,),
        ).fetchone()
        if row is None:
            return
        wp, start_t, end_t, phash, status, n_obs, first, last = row
        blobs = c.execute(
            "SELECT rec, poly FROM observations WHERE id BETWEEN ? AND ? ORDER BY id", (first, last)
        ).fetchall()
        meta = c.execute("SELECT meta FROM sweep_meta WHERE sweep_id=?", (sweep_id,)).fetchone()
        cells = c.execute("SELECT cells FROM coverage WHERE sweep_id=?", (sweep_id,)).fetchone()
        c.execute(
            "INSERT OR REPLACE INTO shelf VALUES (?,?,?,?,?,?,?,?,?,?,?,?)",
            (
                sweep_id,
                phash + tag,
                time.time(),
                wp,
                start_t,
                end_t,
                status,
                len(blobs),
                b"".join(r[0] for r in blobs),
                b"".join(r[1] for r in blobs),
                None if meta is None else meta[0],
                None if cells is None else cells[0],
            ),
        )
        c.execute(
            "DELETE FROM shelf WHERE sweep_id=? AND params_hash NOT IN (SELECT params_hash FROM shelf "
            "WHERE sweep_id=? ORDER BY shelved_t DESC LIMIT ?)",
            (sweep_id, sweep_id, schema.SHELF_DEPTH),
        )

    def shelved(self, params_hash: str) -> set[int]:
        """Sweeps whose rows under ``params_hash`` are on the shelf (see :meth:`restore`)."""
        with self._lock:
            rows = (
                self._c().execute("SELECT sweep_id FROM shelf WHERE params_hash=?", (params_hash,)).fetchall()
            )
        return {int(r[0]) for r in rows}

    def restore(self, sweep_id: int, params_hash: str) -> bool:
        """Bring a sweep's shelved rows of ``params_hash`` back (the current ones go on the shelf),
        in one transaction; False when there are none. Costs a write, not a perception run."""
        with self._lock:
            row = (
                self._c()
                .execute(
                    "SELECT waypoint, start_t, end_t, status, rec, poly, meta, cells FROM shelf "
                    "WHERE sweep_id=? AND params_hash=?",
                    (int(sweep_id), params_hash),
                )
                .fetchone()
            )
            if row is None:
                return False
            wp, start_t, end_t, status, rec, poly, meta_json, cells = row
            cols = Columns(rec, poly)
            kinds = self._kind_names
            if len(cols.id) and int(cols.kind_id.max()) >= len(kinds):
                self._reload_names()
                kinds = self._kind_names
            metas = json.loads(meta_json) if meta_json else None
            obs = cols.observations(kinds, int(sweep_id), wp, metas)
            record = SweepRecord(int(sweep_id), wp, float(start_t), float(end_t), params_hash, status)
            self.write_sweep(record, obs, None if cells is None else union_cells([cells]))
        return True

    @staticmethod
    def _delete_sweeps(c: sqlite3.Connection, sweep_ids: Sequence[int]) -> int:
        """Delete sweeps with everything they produced (inside a write transaction)."""
        if not sweep_ids:
            return 0
        arg = (json.dumps([int(s) for s in sweep_ids]),)
        ranges = c.execute(
            "SELECT first_id, last_id FROM sweeps WHERE sweep_id IN "
            "(SELECT value FROM json_each(?)) AND last_id >= first_id",
            arg,
        ).fetchall()
        if ranges:
            # index groups are keyed by their first observation id: probe every id of the range
            c.executemany(
                "DELETE FROM obs_rtree WHERE id IN (SELECT id FROM observations WHERE id BETWEEN ? AND ?)",
                ranges,
            )
            c.executemany("DELETE FROM observations WHERE id BETWEEN ? AND ?", ranges)
        sub = "SELECT value FROM json_each(?)"
        for table in ("sweep_kinds", "sweep_meta", "coverage"):
            c.execute(f"DELETE FROM {table} WHERE sweep_id IN ({sub})", arg)
        return c.execute(f"DELETE FROM sweeps WHERE sweep_id IN ({sub})", arg).rowcount

    def delete_sweep(self, sweep_id: int) -> bool:
        """Remove one sweep (its rows, coverage and shelf); True if it was stored."""
        with self._write() as c:
            c.execute("DELETE FROM shelf WHERE sweep_id=?", (int(sweep_id),))
            return self._delete_sweeps(c, [int(sweep_id)]) > 0

    def recording_fingerprint(self) -> str | None:
        """The recording's fingerprint as recorded in ``meta`` (None: none yet)."""
        with self._lock:
            return self._meta("recording_fingerprint")

    def record_fingerprint(
        self, text: str, *, expect: str | None, shelve_as: str | None = None, unshelve: str | None = None
    ) -> int | None:
        """Record the recording's fingerprint (see :meth:`hcviz.memory.store.Store.record_fingerprint`)."""
        with self._write() as c:
            row = c.execute("SELECT value FROM meta WHERE key='recording_fingerprint'").fetchone()
            if (None if row is None else row[0]) != expect:
                return None
            n = 0
            if shelve_as is not None:
                tag = f"@{shelve_as}"
                c.execute("DELETE FROM shelf WHERE substr(params_hash, -?) = ?", (len(tag), tag))
                c.execute(
                    "UPDATE shelf SET params_hash = params_hash || ? WHERE instr(params_hash, '@') = 0",
                    (tag,),
                )
                ids = [r[0] for r in c.execute("SELECT sweep_id FROM sweeps WHERE status=?", (STATUS_DONE,))]
                for sid in ids:
                    self._shelve(c, sid, tag)
                n = len(ids)
                self._delete_sweeps(c, [r[0] for r in c.execute("SELECT sweep_id FROM sweeps")])
                c.execute("DELETE FROM meta WHERE key='t_ref'")  # no sweep left: the next sets it
            if unshelve is not None:
                tag = f"@{unshelve}"
                c.execute(
                    "UPDATE OR REPLACE shelf SET params_hash = substr(params_hash, 1, length(params_hash) - ?) "
                    "WHERE substr(params_hash, -?) = ?",
                    (len(tag), len(tag), tag),
                )
            c.execute("INSERT OR REPLACE INTO meta VALUES ('recording_fingerprint', ?)", (text,))
        if shelve_as is not None:
            self._t_ref = None
        return n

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

        ``hcviz.workflows.process.process_recording`` does not call this: it replaces a sweep's rows only
        when the new run writes that sweep (:meth:`write_sweep`)."""
        with self._write() as c:
            ids = [
                r[0]
                for r in c.execute(
                    "SELECT sweep_id FROM sweeps WHERE params_hash != ?", (keep_params_hash,)
                ).fetchall()
            ]
            return self._delete_sweeps(c, ids)

    # ------------------------------------------------------------------ sweeps

    def sweeps(self, params_hash: str | None = None) -> list[SweepRecord]:
        sql = (
            "SELECT s.sweep_id, w.name, s.start_t, s.end_t, s.params_hash, s.status FROM sweeps s "
            "JOIN waypoints w ON w.waypoint_id = s.waypoint_id"
        )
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
            r = (
                self._c()
                .execute(
                    "SELECT s.sweep_id, w.name, s.start_t, s.end_t, s.params_hash, s.status FROM sweeps s "
                    "JOIN waypoints w ON w.waypoint_id = s.waypoint_id WHERE s.sweep_id=?",
                    (int(sweep_id),),
                )
                .fetchone()
            )
        return None if r is None else SweepRecord(*r)

    def done_sweep_ids(self, params_hash: str) -> set[int]:
        with self._lock:
            rows = (
                self._c()
                .execute(
                    "SELECT sweep_id FROM sweeps WHERE params_hash=? AND status=?", (params_hash, STATUS_DONE)
                )
                .fetchall()
            )
        return {r[0] for r in rows}

    def sweep_counts(self) -> dict[int, int]:
        """Observations stored per sweep, counted from the rows themselves (not the bookkeeping)."""
        with self._lock:
            rows = (
                self._c()
                .execute(
                    "SELECT s.sweep_id, (SELECT COUNT(*) FROM observations o WHERE o.id BETWEEN s.first_id "
                    "AND s.last_id AND o.sweep_id = s.sweep_id) FROM sweeps s"
                )
                .fetchall()
            )
            total = self._c().execute("SELECT COUNT(*) FROM observations").fetchone()[0]
        counts = dict(rows)
        if sum(counts.values()) != total:
            raise StoreError(
                f"{self.path}: {total - sum(counts.values())} observation rows belong to no sweep"
            )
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
            return int(
                c.execute("SELECT COALESCE(SUM(n), 0) FROM sweep_kinds WHERE kind_id=?", (kid,)).fetchone()[0]
            )

    def _kind_id(self, kind: str) -> int | None:
        if kind not in self._kind_ids:
            self._reload_names()
        return self._kind_ids.get(kind)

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
        """Observations matching every given filter, as numpy columns ordered by (t, id).

        The R*Tree (or the sweeps' id ranges) pre-selects, exact tests follow: time, kind and
        bbox in SQL on the float64 columns, footprint/polygon tests with shapely (vectorised).
        See :mod:`hcviz.memory.store` for the semantics; every bound is closed.
        """
        spatial = SpatialFilter(bbox, polygon, where)
        if spatial.empty:
            return ObservationBatch.empty()
        region, box, qgeom = spatial.region, spatial.box, spatial.geom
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
            if (
                region is not None
                or t0 is not None
                or t1 is not None
                or (kind_ids is not None and sweep_list is None and waypoint is None)
            ):
                t_ref = self._ensure_t_ref()
                if t_ref is None:  # nothing written yet
                    return ObservationBatch.empty()
                sql = (
                    f"SELECT {COLUMNS} FROM obs_rtree r CROSS JOIN observations o "
                    "ON o.id BETWEEN r.id AND r.last_id"
                )
                if region is not None:
                    conds += [
                        "r.maxx >= ?",
                        "r.minx <= ?",
                        "r.maxy >= ?",
                        "r.miny <= ?",
                        "o.maxx >= ?",
                        "o.minx <= ?",
                        "o.maxy >= ?",
                        "o.miny <= ?",
                    ]
                    args += [region[0], region[2], region[1], region[3]] * 2
                if t0 is not None:
                    conds.append("r.maxt >= ?")
                    args.append((float(t0) - t_ref) * T_SCALE - 1e-3)  # slack; exact test on o.t below
                if t1 is not None:
                    conds.append("r.mint <= ?")
                    args.append((float(t1) - t_ref) * T_SCALE + 1e-3)
                if kind_ids is not None:
                    conds += ["r.maxk >= ?", "r.mink <= ?"]
                    args += [kind_ids[0] * K_SCALE, kind_ids[-1] * K_SCALE]
                if sweep_list is not None:
                    conds.append("o.sweep_id IN (SELECT value FROM json_each(?))")
                    args.append(sweep_list)
                if waypoint is not None:
                    conds.append("o.waypoint_id = (SELECT waypoint_id FROM waypoints WHERE name = ?)")
                    args.append(waypoint)
            elif sweep_list is not None or waypoint is not None:
                sql = f"SELECT {COLUMNS} FROM sweeps s CROSS JOIN observations o ON o.id BETWEEN s.first_id AND s.last_id"
                if sweep_list is not None:
                    conds.append("s.sweep_id IN (SELECT value FROM json_each(?))")
                    args.append(sweep_list)
                if waypoint is not None:
                    conds.append("s.waypoint_id = (SELECT waypoint_id FROM waypoints WHERE name = ?)")
                    args.append(waypoint)
            else:
                sql = f"SELECT {COLUMNS} FROM observations o"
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
            if int(cols.kind_id.max()) >= len(self._kind_names) or int(cols.wp_id.max()) >= len(
                self._wp_names
            ):
                self._reload_names()
            kind_names, wp_names = self._kind_names, self._wp_names
        keep = cols.spatial_mask(box, qgeom, where)
        return cols.batch(keep, kind_names, wp_names)

    @staticmethod
    def _fetch(c: sqlite3.Connection, sql: str, args: list[Any]) -> Columns | None:
        """Run a query built on ``COLUMNS``: the matching records, concatenated by SQLite."""
        n, poly_len, rec, poly = c.execute(sql, args).fetchone()
        if not n:
            return None
        rec, poly = rec or b"", poly or b""
        if len(rec) != n * 8 * REC_WIDTH or len(poly) != (poly_len or 0):  # cannot happen; but never guess
            rows = c.execute(sql.replace(COLUMNS, COLUMNS_ROWS, 1), args).fetchall()
            rec, poly = b"".join([r[0] for r in rows]), b"".join([r[1] for r in rows])
        return Columns(rec, poly)

    def meta(self, ids: Sequence[int] | np.ndarray) -> list[dict[str, object]]:
        """The ``meta`` dicts of observations (same order as ``ids``; {} when none or unknown)."""
        ids_arr = np.asarray(ids, dtype=np.int64).ravel()
        if len(ids_arr) == 0:
            return []
        with self._lock:
            rows = (
                self._c()
                .execute(
                    "SELECT s.first_id, s.last_id, m.meta FROM sweeps s JOIN sweep_meta m ON m.sweep_id = s.sweep_id "
                    "WHERE s.sweep_id IN (SELECT DISTINCT sweep_id FROM observations WHERE id IN "
                    "(SELECT value FROM json_each(?)))",
                    (json.dumps(ids_arr.tolist()),),
                )
                .fetchall()
            )
        out: list[dict[str, Any]] = [{} for _ in range(len(ids_arr))]
        for first, last, text in rows:
            lst = json.loads(text)
            for j in np.flatnonzero((ids_arr >= first) & (ids_arr <= last)).tolist():
                out[j] = lst[int(ids_arr[j]) - first] or {}
        return out

    # ------------------------------------------------------------------ coverage

    def coverage(
        self, sweep_ids: Sequence[int] | None = None, t0: float | None = None, t1: float | None = None
    ) -> tuple[np.ndarray, float]:
        """Unique observed floor cells (K, 2) int32 of the chosen sweeps, and the resolution.

        Sweeps are chosen by id and/or by overlapping the closed window: end_t >= t0, start_t <= t1.
        """
        conds: list[str] = []
        args: list[str | float] = []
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
        return union_cells(blobs), self._coverage_res

    # ------------------------------------------------------------------ reference regions

    def save_reference_regions(self, geojson: Mapping[str, object], note: str = "") -> int:
        """Save a new version of the reference regions; returns its version number."""
        if not isinstance(geojson, dict) or geojson.get("type") != "FeatureCollection":
            raise GeoJSONError(f"{self.path}: reference regions must be a GeoJSON FeatureCollection")
        text = json.dumps(geojson, default=json_default)
        with self._write() as c:
            cur = c.execute(
                "INSERT INTO reference_regions(saved_t, note, geojson) VALUES (?,?,?)",
                (time.time(), note, text),
            )
            return int(cast(int, cur.lastrowid))  # an INSERT sets lastrowid

    def reference_regions(self, version: int | None = None) -> dict[str, object] | None:
        """The latest (or the given version of the) reference regions, or None."""
        with self._lock:
            if version is None:
                row = (
                    self._c()
                    .execute("SELECT geojson FROM reference_regions ORDER BY version DESC LIMIT 1")
                    .fetchone()
                )
            else:
                row = (
                    self._c()
                    .execute("SELECT geojson FROM reference_regions WHERE version=?", (int(version),))
                    .fetchone()
                )
        return None if row is None else json.loads(row[0])

    def reference_history(self) -> list[tuple[int, float, str]]:
        with self._lock:
            rows = (
                self._c()
                .execute("SELECT version, saved_t, note FROM reference_regions ORDER BY version")
                .fetchall()
            )
        return [(int(v), float(t), str(n)) for v, t, n in rows]
