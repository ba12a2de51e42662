"""The server memory: one PostgreSQL + PostGIS database that several robots, recordings and
processes share (``--store postgresql://…``).

Layout (schema ``hcviz``; version :data:`SCHEMA_VERSION` in ``meta``, migrated by
:data:`MIGRATIONS` like the SQLite store, a newer one refused):

* ``recordings``: one row per recording (its name — the resolved path —, ``robot``, ``floor``,
  ``fingerprint``: its file's as its rows were made, :mod:`hcviz.recording.fingerprint`).
* ``sweeps``: key ``sweep_key`` = ``recording_id`` · 2³² + the recording's sweep id; robot, floor,
  recording as columns; waypoint, start/end (float seconds and ``timestamptz``), parameter hash,
  status.
* ``observations``: robot, floor, recording, sweep key, kind, waypoint as key columns; ``ts``
  (``timestamptz``, BRIN: rows arrive in time order) beside the exact float ``t``;
  ``position geometry(PointZ, 0)`` and ``footprint geometry(Polygon, 0)`` (NULL for fewer than 3
  points) for QGIS and other clients; ``bbox`` (a native ``box`` over the footprint and the
  point, the SQLite store's minx..maxy) and one GiST over (kind, t, bbox) (``btree_gist``: the
  R*Tree of the SQLite store; schema 2 had four GiSTs per row, a quarter of the insert rate); the
  plain numbers (score, area, …); ``meta`` (jsonb); and the same float64 ``rec`` / ``poly`` blobs
  as the SQLite store (:mod:`hcviz.memory.codec`), which a query concatenates in the server
  (``string_agg``) and numpy splits. A new sweep is written by one statement (one round trip):
  its rows as binary arrays built by numpy (:mod:`hcviz.memory.pgcopy`) unnested in the server;
  a sweep written again by one binary ``COPY`` in a transaction of four round trips.
* ``coverage`` (a bitmap per sweep, as in SQLite), ``reference_regions`` (versions per floor),
  ``shelf`` (rows of earlier perception parameters), ``sweep_kinds`` (counts).
* The view ``observation_features`` (names joined in) is what QGIS or any PostGIS client reads.

Query semantics are :class:`~hcviz.memory.sqlite.SQLiteStore`'s: PostGIS pre-selects (kind,
``t`` and ``bbox &&`` on the GiST, keys), then the exact tests run on the float64 values with the
same code (:class:`hcviz.memory.codec.Columns`), so both backends return the same rows. Queries
are prepared statements, planned per call (``plan_cache_mode``).

Scope: a store opened with ``recording=`` reads and writes that recording (sweep ids are the
recording's own); opened without one it reads every recording of ``floor`` (and ``robot``, when
given) and sweep ids are the memory-wide ``sweep_key`` (two robots' sweep 0 stay apart). Each
``write_sweep`` is one transaction (an advisory lock on the sweep key serialises two writers of
one sweep), so a killed worker loses nothing it finished and leaves nothing half-written.
"""

from __future__ import annotations

import json
import re
import threading
import time
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any, TypedDict, Unpack

import numpy as np

from hcviz.errors import GeoJSONError, StoreError
from hcviz.memory import pgcopy
from hcviz.memory.codec import (
    REC_WIDTH,
    Columns,
    SpatialFilter,
    coverage_blob,
    json_default,
    name_lookup,
    prepare_rows,
    union_cells,
)
from hcviz.memory.schema import DEFAULT_COVERAGE_RES, DEFAULT_INDEX_TILE, SHELF_DEPTH
from hcviz.memory.store import STATUS_DONE, PolygonLike, QueryArgs, SpatialMode, SweepRecord
from hcviz.observations import Observation, ObservationBatch

__all__ = ["DEFAULT_FLOOR", "DEFAULT_ROBOT", "FORMAT", "SCHEMA_VERSION", "PostGISStore", "is_postgres_url"]

FORMAT = "hcviz-memory-postgis"
SCHEMA_VERSION = 3
SCHEMA = "hcviz"
DEFAULT_ROBOT = "robot"
DEFAULT_FLOOR = "map"
SWEEP_SHIFT = 32
"""``sweep_key = recording_id << SWEEP_SHIFT | sweep_id`` (exact in the float64 ``rec`` up to 2²¹ recordings)."""
_LOCK_SCHEMA = 0x68637664  # advisory lock of schema creation / migration

# Each entry brings the memory from version (key - 1) to key; applied in one transaction.
MIGRATIONS: dict[int, tuple[str, ...]] = {
    1: (
        "CREATE TABLE meta(key text PRIMARY KEY, value text NOT NULL)",
        "CREATE TABLE kinds(kind_id serial PRIMARY KEY, name text NOT NULL UNIQUE)",
        "CREATE TABLE waypoints(waypoint_id serial PRIMARY KEY, name text NOT NULL UNIQUE)",
        """CREATE TABLE recordings(
            recording_id serial PRIMARY KEY, name text NOT NULL UNIQUE, robot text NOT NULL,
            floor text NOT NULL, added timestamptz NOT NULL DEFAULT now())""",
        """CREATE TABLE sweeps(
            sweep_key bigint PRIMARY KEY, recording_id int NOT NULL REFERENCES recordings,
            sweep_id bigint NOT NULL, robot text NOT NULL, floor text NOT NULL,
            waypoint_id int NOT NULL REFERENCES waypoints, start_t float8 NOT NULL, end_t float8 NOT NULL,
            start_ts timestamptz GENERATED ALWAYS AS (to_timestamp(start_t)) STORED,
            params_hash text NOT NULL, status text NOT NULL, n_obs int NOT NULL,
            written timestamptz NOT NULL DEFAULT now())""",
        "CREATE INDEX sweeps_scope ON sweeps(floor, robot, recording_id)",
        "CREATE INDEX sweeps_params ON sweeps(params_hash)",
        """CREATE TABLE sweep_kinds(
            sweep_key bigint NOT NULL, kind_id int NOT NULL, n int NOT NULL,
            PRIMARY KEY (sweep_key, kind_id))""",
        "CREATE SEQUENCE observation_ids",
        """CREATE TABLE observations(
            id bigint PRIMARY KEY, sweep_key bigint NOT NULL, recording_id int NOT NULL,
            robot text NOT NULL, floor text NOT NULL, kind_id int NOT NULL, waypoint_id int NOT NULL,
            t float8 NOT NULL, ts timestamptz GENERATED ALWAYS AS (to_timestamp(t)) STORED,
            x float8 NOT NULL, y float8 NOT NULL, z float8 NOT NULL, score float8 NOT NULL,
            area float8 NOT NULL, angle_deg float8 NOT NULL, n_points int NOT NULL,
            position geometry(PointZ, 0) NOT NULL, footprint geometry(Polygon, 0),
            rec bytea NOT NULL, poly bytea NOT NULL, meta jsonb)""",
        "CREATE INDEX observations_sweep ON observations(sweep_key)",
        "CREATE INDEX observations_ts ON observations(ts)",
        "CREATE INDEX observations_floor ON observations(floor, kind_id)",
        "CREATE INDEX observations_position ON observations USING gist(position)",
        "CREATE INDEX observations_footprint ON observations USING gist(footprint)",
        # kind + time + place in one GiST (btree_gist), what the R*Tree is in SQLite: a room over a
        # few days is one index scan, not the AND of a place and a time bitmap; the rows without a
        # footprint (tested as their point) have their own, partial one (GiST finds NULLs slowly)
        "CREATE EXTENSION IF NOT EXISTS btree_gist SCHEMA public",
        "CREATE INDEX observations_kind_ts_footprint ON observations USING gist(kind_id, ts, footprint)",
        """CREATE INDEX observations_kind_ts_pointlike ON observations USING gist(kind_id, ts, position)
            WHERE footprint IS NULL""",
        "CREATE TABLE coverage(sweep_key bigint PRIMARY KEY, n int NOT NULL, cells bytea NOT NULL)",
        """CREATE TABLE reference_regions(
            version serial PRIMARY KEY, floor text NOT NULL, saved_t float8 NOT NULL,
            note text NOT NULL, geojson text NOT NULL)""",
        """CREATE TABLE shelf(
            sweep_key bigint NOT NULL, params_hash text NOT NULL, shelved_t float8 NOT NULL,
            waypoint text NOT NULL, start_t float8 NOT NULL, end_t float8 NOT NULL,
            status text NOT NULL, n_obs int NOT NULL, rec bytea NOT NULL, poly bytea NOT NULL,
            meta text, cells bytea, PRIMARY KEY (sweep_key, params_hash))""",
        """CREATE VIEW observation_features AS
            SELECT o.id, k.name AS kind, o.robot, o.floor, r.name AS recording, s.sweep_id,
                   w.name AS waypoint, o.ts, o.t, o.score, o.area, o.angle_deg, o.n_points, o.x, o.y,
                   o.z, s.params_hash, o.position, o.footprint
            FROM observations o JOIN kinds k USING (kind_id) JOIN waypoints w USING (waypoint_id)
            JOIN recordings r USING (recording_id) JOIN sweeps s USING (sweep_key)""",
        f"INSERT INTO meta VALUES ('format', '{FORMAT}')",
    ),
    # the fingerprint of each recording's file as its rows were made (hcviz.recording.fingerprint)
    2: ("ALTER TABLE recordings ADD COLUMN fingerprint text",),
    # one GiST per row instead of four (issue 26: insert rate): (kind, t, bbox) with the bbox a
    # native box over the footprint and the point (the SQLite store's minx..maxy), which serves
    # both spatial modes; a BRIN on ts (rows arrive in time order) for clients filtering on time.
    # Boxes of rows stored before are widened by 1 mm (PostGIS bounds may be float32-rounded):
    # the box only pre-selects, the exact tests follow.
    3: (
        "ALTER TABLE observations ADD COLUMN bbox box",
        """UPDATE observations SET bbox = box(
            point(LEAST(ST_XMin(footprint), x) - 1e-3, LEAST(ST_YMin(footprint), y) - 1e-3),
            point(GREATEST(ST_XMax(footprint), x) + 1e-3, GREATEST(ST_YMax(footprint), y) + 1e-3))""",
        "ALTER TABLE observations ALTER COLUMN bbox SET NOT NULL",
        "DROP INDEX observations_ts, observations_floor, observations_position, observations_footprint, "
        "observations_kind_ts_footprint, observations_kind_ts_pointlike",
        "CREATE INDEX observations_kind_t_bbox ON observations USING gist(kind_id, t, bbox)",
        "CREATE INDEX observations_ts_brin ON observations USING brin(ts)",
    ),
}
LEGACY_INDEXES = (
    "DROP INDEX observations_kind_t_bbox, observations_ts_brin",
    "CREATE INDEX observations_ts ON observations(ts)",
    "CREATE INDEX observations_floor ON observations(floor, kind_id)",
    "CREATE INDEX observations_position ON observations USING gist(position)",
    "CREATE INDEX observations_footprint ON observations USING gist(footprint)",
    "CREATE INDEX observations_kind_ts_footprint ON observations USING gist(kind_id, ts, footprint)",
    "CREATE INDEX observations_kind_ts_pointlike ON observations USING gist(kind_id, ts, position) "
    "WHERE footprint IS NULL",
)
"""Schema 2's indexes in place of schema 3's (the insert benchmark's baseline layout; such a
memory is read and written as before, only slower)."""
assert max(MIGRATIONS) == SCHEMA_VERSION

_OBS_COLUMNS = (
    "id, sweep_key, recording_id, robot, floor, kind_id, waypoint_id, t, x, y, z, score, area, "
    "angle_deg, n_points, position, footprint, rec, poly, meta, bbox"
)
_OBS_COLUMNS_BINARY = (
    "id, sweep_key, recording_id, robot, floor, kind_id, waypoint_id, t, x, y, z, score, area, "
    "angle_deg, n_points, position, rec, bbox, footprint, poly, meta"
)
"""The binary COPY's order: fixed-width columns first (one block per row), then the varying."""
_WKB_POINT_Z = np.dtype([("order", "u1"), ("type", "<u4"), ("xyz", "<f8", 3)])
"""EWKB of a 3D point (29 bytes: byte order, type with the Z flag, x y z)."""
_OBS_FIXED: list[tuple[str, Any]] = [
    ("id", ">i8"), ("sweep_key", ">i8"), ("recording_id", ">i4"),  # robot, floor go here
    ("kind_id", ">i4"), ("waypoint_id", ">i4"),
    *((name, ">f8") for name in ("t", "x", "y", "z", "score", "area", "angle_deg")),
    ("n_points", ">i4"), ("position", _WKB_POINT_Z),
    ("rec", np.dtype(("<f8", (REC_WIDTH,)))), ("bbox", np.dtype((">f8", (4,)))),
]  # fmt: skip
"""The fixed-width columns of ``_OBS_COLUMNS_BINARY``, in order, as binary COPY values."""


def _polygon_wkb(poly: bytes, offsets: np.ndarray, has: np.ndarray) -> tuple[bytes, np.ndarray]:
    """WKB polygons (one ring, closed as shapely closes it: the first point again unless the ring
    ends on it) of the rows ``has``, concatenated, and their offsets; other rows get no bytes."""
    n = len(has)
    coords = np.frombuffer(poly, "<f8").reshape(-1, 2)
    rows = np.flatnonzero(has)
    k = offsets[rows + 1] - offsets[rows]
    first, last = coords[offsets[rows]], coords[offsets[rows + 1] - 1]
    close = ~(first == last).all(axis=1)
    m = k + close  # points of each ring as written
    lens = np.zeros(n, np.int64)
    lens[rows] = 13 + 16 * m
    off = np.zeros(n + 1, np.int64)
    np.cumsum(lens, out=off[1:])
    out = np.empty(int(off[-1]), np.uint8)
    head = np.zeros(
        len(rows), np.dtype([("order", "u1"), ("type", "<u4"), ("rings", "<u4"), ("points", "<u4")])
    )
    head["order"], head["type"], head["rings"], head["points"] = 1, 3, 1, m
    start = off[rows]
    out[(start[:, None] + np.arange(13)).ravel()] = head.view(np.uint8)
    # the ring's points: each row's own, then (where needed) its first point again
    src = np.repeat(offsets[rows] - np.cumsum(m) + m, m) + np.arange(int(m.sum()))
    src = np.where(np.repeat(close, m) & (np.arange(int(m.sum())) == np.repeat(np.cumsum(m) - 1, m)),
                   np.repeat(offsets[rows], m), src)  # fmt: skip
    pts = coords[src].astype("<f8", copy=False).view(np.uint8).reshape(-1, 16)
    dst = np.repeat(start + 13 - 16 * (np.cumsum(m) - m), m) + 16 * np.arange(int(m.sum()))
    out[(dst[:, None] + np.arange(16)).ravel()] = pts.ravel()
    return out.tobytes(), off


_JSON = json.JSONEncoder(default=json_default)
"""``json.dumps(m, default=json_default)`` without making an encoder per call."""
_FETCH = (
    "SELECT count(*), COALESCE(sum(length(o.poly)), 0), string_agg(o.rec, ''::bytea), "
    "string_agg(o.poly, ''::bytea) FROM observations o"
)
"""The query's rows as two blobs, in the scan's order (both aggregates take the rows in the same
order; :meth:`Columns.batch` sorts by (t, id)): no sort in the server."""
FETCH_BY_ID = (
    "SELECT count(*), COALESCE(sum(length(o.poly)), 0), string_agg(o.rec, ''::bytea ORDER BY o.id), "
    "string_agg(o.poly, ''::bytea ORDER BY o.id) FROM observations o"
)
"""The fetch before (each blob sorted by id in the server: two sorts of the rows; the
benchmark's baseline, set as a store's ``fetch_sql``)."""


ID_BLOCK = 4096
"""Observation ids a connection reserves at a time (one round trip per block)."""
_WRITE_NEW_SWEEP = """
WITH s AS (
    INSERT INTO sweeps(sweep_key, recording_id, sweep_id, robot, floor, waypoint_id, start_t, end_t,
                       params_hash, status, n_obs)
    VALUES (%b::int8, %b::int4, %b::int8, %b::text, %b::text, %b::int4, %b::float8, %b::float8,
            %b::text, %b::text, %b::int4)
    ON CONFLICT (sweep_key) DO NOTHING RETURNING sweep_key),
o AS (
    INSERT INTO observations(id, sweep_key, recording_id, robot, floor, kind_id, waypoint_id, t, x, y, z,
                             score, area, angle_deg, n_points, position, rec, poly, footprint, meta, bbox)
    SELECT u.id, s.sweep_key, %b::int4, %b::text, %b::text, u.kind_id, %b::int4, u.t, u.x, u.y, u.z,
           u.score, u.area, u.angle_deg, u.n_points, ST_MakePoint(u.x, u.y, u.z), u.rec, u.poly,
           ST_GeomFromWKB(u.footprint), NULLIF(u.meta, 'null'::jsonb), box(point(u.x1, u.y1), point(u.x0, u.y0))
    FROM s, ROWS FROM (
        unnest(%b::int8[]),
        unnest(%b::int4[]),
        unnest(%b::float8[]),
        unnest(%b::float8[]),
        unnest(%b::float8[]),
        unnest(%b::float8[]),
        unnest(%b::float8[]),
        unnest(%b::float8[]),
        unnest(%b::float8[]),
        unnest(%b::float8[]),
        unnest(%b::bytea[]),
        unnest(%b::bytea[]),
        unnest(%b::bytea[]),
        unnest(%b::float8[]),
        unnest(%b::float8[]),
        unnest(%b::float8[]),
        unnest(%b::float8[]),
        jsonb_array_elements(%b::text::jsonb))
        AS u(id, kind_id, t, x, y, z, score, area, angle_deg, n_points, rec, poly, footprint,
             x1, y1, x0, y0, meta)),
k AS (
    INSERT INTO sweep_kinds SELECT s.sweep_key, u.kind_id, u.n
    FROM s, unnest(%b::int4[], %b::int4[]) AS u(kind_id, n)),
c AS (
    INSERT INTO coverage SELECT s.sweep_key, v.n, v.cells FROM s, (VALUES (%b::int4, %b::bytea)) AS v(n, cells)
    WHERE v.n IS NOT NULL),
d AS (DELETE FROM shelf h USING s WHERE h.sweep_key = s.sweep_key AND h.params_hash = %b::text)
SELECT count(*) FROM s
"""
"""The one statement of :meth:`PostGISStore.write_sweep` for a new sweep: the sweep's row, and only
when it was not there its observations (from binary arrays), kind counts and coverage."""


def is_postgres_url(spec: object) -> bool:
    """Whether a ``--store`` value names a PostgreSQL database (``postgresql://`` / ``postgres://``)."""
    return isinstance(spec, str) and spec.startswith(("postgresql://", "postgres://"))


def redact(url: str) -> str:
    """The URL without its password (for messages)."""
    return re.sub(r"(://[^:/@]+):[^@]*@", r"\1:***@", url)


class PostGISOptions(TypedDict, total=False):
    """The keyword arguments of :class:`PostGISStore` after ``url``."""

    recording: str | None
    robot: str | None
    floor: str | None
    readonly: bool
    create: bool
    coverage_res: float
    connect_timeout_s: float


class PostGISStore:
    """The PostGIS implementation of :class:`hcviz.memory.store.Store` (see the module docstring).

    ``recording``: the recording this store writes and reads (its rows get ``robot`` and
    ``floor``; a recording stored before keeps the robot and floor it has, a different one given
    is refused). Without ``recording`` the store is a read-only view of ``floor`` (all floors when
    None), of one ``robot`` when given. ``create=False`` refuses a database without an hcviz memory.
    """

    def __init__(
        self,
        url: str,
        *,
        recording: str | None = None,
        robot: str | None = None,
        floor: str | None = None,
        readonly: bool = False,
        create: bool = True,
        coverage_res: float = DEFAULT_COVERAGE_RES,
        connect_timeout_s: float = 10.0,
    ) -> None:
        try:
            import psycopg
        except ImportError:  # pragma: no cover - the extra is not installed
            raise StoreError("--store postgresql://…: install the 'postgis' extra (psycopg)") from None
        self.url = url
        self.label = redact(url)
        self.readonly = readonly or recording is None
        self._readonly_asked = readonly
        self.recording = recording
        self._lock = threading.RLock()
        self._kind_ids: dict[str, int] = {}
        self._wp_ids: dict[str, int] = {}
        self._kind_names: np.ndarray = np.zeros(0, dtype=object)
        self._wp_names: np.ndarray = np.zeros(0, dtype=object)
        self._psycopg = psycopg
        self._ids = np.zeros(0, np.int64)
        self.fetch_sql = _FETCH
        """The SELECT … FROM of :meth:`query` (``FETCH_BY_ID``: the benchmark's baseline)."""
        self._array_types: dict[str, type[bytes]] = {}
        try:
            self._conn: Any = psycopg.connect(url, autocommit=True, connect_timeout=int(connect_timeout_s))
        except psycopg.Error as exc:
            msg = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            raise StoreError(f"{self.label}: cannot connect to the PostGIS memory ({msg})") from None
        try:
            self._conn.execute(f"SET search_path TO {SCHEMA}, public")
            self._register_array_dumpers()
            # prepared queries are planned for their values: a generic plan of the box query
            # (planned without knowing the box or the window) measured 10x slower
            self._conn.execute("SET plan_cache_mode TO force_custom_plan")
            self._open_schema(create and not readonly, coverage_res)
            self._coverage_res = float(self._meta("coverage_res") or DEFAULT_COVERAGE_RES)
            self._rid: int | None = None
            self.robot, self.floor = robot, floor
            if recording is not None:
                self._rid, self.robot, self.floor = self._recording_row(recording, robot, floor)
            self._reload_names()
        except BaseException:
            self._conn.close()
            raise

    # ------------------------------------------------------------------ opening

    def _register_array_dumpers(self) -> None:
        """Parameters that are arrays already in their binary form (:func:`pgcopy.encode_array`,
        built by numpy): psycopg sends their bytes as they are, with the array type's OID."""
        from psycopg.adapt import Dumper
        from psycopg.pq import Format

        for name, (_elem, array_oid) in pgcopy.ARRAY_OID.items():
            cls = type(f"_{name}_array", (bytes,), {})
            dumper = type(
                f"_{name}_array_dumper",
                (Dumper,),
                {"format": Format.BINARY, "oid": array_oid, "dump": lambda self, obj: obj},
            )
            self._conn.adapters.register_dumper(cls, dumper)
            self._array_types[name] = cls

    def _array(self, column: pgcopy.Fixed | pgcopy.Varying, element: str) -> bytes:
        """A query parameter: the column as a binary ``element[]`` (a key of ``pgcopy.ARRAY_OID``)."""
        return self._array_types[element](pgcopy.encode_array(column, element))

    def _error(self, what: str, exc: Exception) -> StoreError:
        msg = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        return StoreError(f"{self.label}: {what} ({msg})")

    def _open_schema(self, create: bool, coverage_res: float) -> None:
        """Create (``create``), migrate or refuse the memory's schema, under an advisory lock."""
        c = self._conn
        try:
            version = self._version()
            if version == SCHEMA_VERSION:
                return
            if version is not None and version > SCHEMA_VERSION:
                raise StoreError(
                    f"{self.label}: written by schema version {version}; this hcviz reads up to "
                    f"{SCHEMA_VERSION}; upgrade hcviz"
                )
            if version is None and not create:
                raise StoreError(f"{self.label}: no hcviz memory in this database")
            if version is not None and self._readonly_asked:
                raise StoreError(
                    f"{self.label}: schema version {version} must be migrated to {SCHEMA_VERSION}; "
                    "open it once writable"
                )
            if not (coverage_res > 0 and np.isfinite(coverage_res)):
                raise StoreError(f"{self.label}: coverage resolution must be > 0, got {coverage_res}")
            with c.transaction():
                c.execute("SELECT pg_advisory_xact_lock(%s)", (_LOCK_SCHEMA,))
                version = self._version()  # re-read under the lock: another process may have made it
                if version is None:
                    if c.execute("SELECT 1 FROM pg_extension WHERE extname='postgis'").fetchone() is None:
                        c.execute("CREATE EXTENSION IF NOT EXISTS postgis")
                    c.execute(f"CREATE SCHEMA IF NOT EXISTS {SCHEMA}")
                    start = 0
                else:
                    start = version
                for v in range(start + 1, SCHEMA_VERSION + 1):
                    for stmt in MIGRATIONS[v]:
                        c.execute(stmt)
                    c.execute(
                        "INSERT INTO meta VALUES ('schema_version', %s) "
                        "ON CONFLICT (key) DO UPDATE SET value = excluded.value",
                        (str(v),),
                    )
                if start == 0:
                    c.execute(
                        "INSERT INTO meta VALUES ('coverage_res', %s), ('created_t', %s)",
                        (repr(float(coverage_res)), repr(time.time())),
                    )
        except self._psycopg.Error as exc:
            raise self._error("cannot open the PostGIS memory", exc) from None

    def _version(self) -> int | None:
        """The schema version in ``meta`` (None: no hcviz memory here); refuses a foreign ``meta``."""
        c = self._conn
        if c.execute("SELECT to_regclass(%s)", (f"{SCHEMA}.meta",)).fetchone()[0] is None:
            return None
        rows = dict(
            c.execute("SELECT key, value FROM meta WHERE key IN ('format', 'schema_version')").fetchall()
        )
        if rows.get("format") != FORMAT:
            raise StoreError(f"{self.label}: schema {SCHEMA!r} is not an hcviz memory; left untouched")
        return int(rows.get("schema_version", 0))

    def _recording_row(self, name: str, robot: str | None, floor: str | None) -> tuple[int, str, str]:
        c = self._conn
        try:
            row = c.execute(
                "SELECT recording_id, robot, floor FROM recordings WHERE name=%s", (name,)
            ).fetchone()
            if row is None:
                if self._readonly_asked:
                    raise StoreError(f"{self.label}: recording {name!r} is not in this memory")
                c.execute(
                    "INSERT INTO recordings(name, robot, floor) VALUES (%s, %s, %s) ON CONFLICT (name) DO NOTHING",
                    (name, robot or DEFAULT_ROBOT, floor or DEFAULT_FLOOR),
                )
                row = c.execute(
                    "SELECT recording_id, robot, floor FROM recordings WHERE name=%s", (name,)
                ).fetchone()
        except self._psycopg.Error as exc:
            raise self._error("cannot open the PostGIS memory", exc) from None
        rid, have_robot, have_floor = row
        for what, given, have in (("robot", robot, have_robot), ("floor", floor, have_floor)):
            if given is not None and given != have:
                raise StoreError(
                    f"{self.label}: recording {name!r} is stored as {what} {have!r}, not {given!r}"
                )
        return int(rid), str(have_robot), str(have_floor)

    def __enter__(self) -> PostGISStore:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"PostGISStore({self.label!r}, recording={self.recording!r}, floor={self.floor!r})"

    @property
    def coverage_res(self) -> float:
        return self._coverage_res

    @property
    def recording_id(self) -> int | None:
        """The recording's id in the memory (None for a memory-wide view): its sweeps' keys are
        ``recording_id << SWEEP_SHIFT | sweep_id``."""
        return self._rid

    @property
    def schema_version(self) -> int | None:
        with self._lock:
            return self._version()

    def close(self) -> None:
        with self._lock:
            conn = getattr(self, "_conn", None)
            if conn is not None:
                conn.close()
                self._conn = None

    def _c(self) -> Any:
        if self._conn is None:
            raise StoreError(f"{self.label}: the memory store is closed")
        return self._conn

    def _meta(self, key: str) -> str | None:
        row = self._c().execute("SELECT value FROM meta WHERE key=%s", (key,)).fetchone()
        return None if row is None else str(row[0])

    def _reload_names(self) -> None:
        c = self._c()
        kinds = [(int(i), str(n)) for i, n in c.execute("SELECT kind_id, name FROM kinds").fetchall()]
        wps = [(int(i), str(n)) for i, n in c.execute("SELECT waypoint_id, name FROM waypoints").fetchall()]
        self._kind_ids = {name: kid for kid, name in kinds}
        self._wp_ids = {name: wid for wid, name in wps}
        self._kind_names = name_lookup(kinds)
        self._wp_names = name_lookup(wps)

    # ------------------------------------------------------------------ scope

    @property
    def _base(self) -> int:
        """What is added to a sweep id to get its key (0: ids are keys, a memory-wide view)."""
        return 0 if self._rid is None else self._rid << SWEEP_SHIFT

    def _sid_col(self, alias: str) -> str:
        return f"{alias}.sweep_id" if self._rid is not None else f"{alias}.sweep_key"

    def _scope(self, alias: str) -> tuple[list[str], list[Any]]:
        """SQL conditions restricting table ``alias`` (has recording_id, robot, floor) to the scope."""
        if self._rid is not None:
            return [f"{alias}.recording_id = %s::int"], [self._rid]
        conds, args = [], []
        if self.floor is not None:
            conds.append(f"{alias}.floor = %s")
            args.append(self.floor)
        if self.robot is not None:
            conds.append(f"{alias}.robot = %s")
            args.append(self.robot)
        return conds, args

    def _keys(self, sweep_ids: Sequence[int] | np.ndarray) -> list[int]:
        return [int(s) + self._base for s in np.asarray(sweep_ids, dtype=np.int64).ravel().tolist()]

    def _floor_key(self) -> str:
        return self.floor or ""

    # ------------------------------------------------------------------ writing

    @contextmanager
    def _write(self) -> Iterator[Any]:
        if self._readonly_asked:
            raise StoreError(f"{self.label}: the memory store was opened read-only")
        with self._lock:
            c = self._c()
            try:
                with c.transaction():
                    yield c
            except self._psycopg.Error as exc:
                self._reload_names()
                raise self._error("cannot write the memory store", exc) from None
            except BaseException:
                self._reload_names()
                raise

    def _need_recording(self) -> int:
        if self._rid is None:
            raise StoreError(f"{self.label}: open the memory with a recording to write sweeps")
        return self._rid

    @staticmethod
    def _name_id(c: Any, table: str, id_col: str, name: str) -> int:
        c.execute(f"INSERT INTO {table}(name) VALUES (%s) ON CONFLICT (name) DO NOTHING", (name,))
        return int(c.execute(f"SELECT {id_col} FROM {table} WHERE name=%s", (name,)).fetchone()[0])

    def write_sweep(
        self,
        sweep: SweepRecord,
        observations: Sequence[Observation],
        coverage_cells: np.ndarray | None = None,
    ) -> None:
        """Store one sweep in one transaction, replacing its previous rows and coverage (the
        previous rows of other parameters go on the shelf, as in the SQLite store).

        One round trip when the sweep is new: one statement, its own transaction, that inserts the
        sweep's row (``ON CONFLICT DO NOTHING``) and, only when it did, the observations from
        ``unnest`` of binary arrays (built by numpy, :func:`pgcopy.encode_array`) and the sweep's
        other rows; ids come from a block reserved ahead (one more round trip per
        :data:`ID_BLOCK` observations). A sweep stored before makes that transaction write nothing
        and is then written by :meth:`write_sweep_copy`'s transaction (shelf, delete, binary
        COPY). Any failure rolls the whole sweep back."""
        self._write_sweep_with(sweep, observations, coverage_cells, one_round_trip=True)

    def write_sweep_copy(
        self,
        sweep: SweepRecord,
        observations: Sequence[Observation],
        coverage_cells: np.ndarray | None = None,
    ) -> None:
        """The write path before the one-round-trip one (the benchmark's baseline, same rows
        stored): four round trips per sweep — ``BEGIN``, the advisory lock and the sweep's previous
        row and ids (one pipeline); the rows as one binary ``COPY`` (:mod:`hcviz.memory.pgcopy`,
        built with numpy); the sweep's other rows and ``COMMIT`` (one pipeline)."""
        self._write_sweep_with(sweep, observations, coverage_cells, one_round_trip=False)

    def _write_sweep_with(
        self,
        sweep: SweepRecord,
        observations: Sequence[Observation],
        coverage_cells: np.ndarray | None,
        *,
        one_round_trip: bool,
    ) -> None:
        rid = self._need_recording()
        if self._readonly_asked:
            raise StoreError(f"{self.label}: the memory store was opened read-only")
        rows = prepare_rows(Path(self.label), sweep, observations, DEFAULT_INDEX_TILE)
        cov = coverage_blob(self.label, sweep.sweep_id, coverage_cells)
        sid = int(sweep.sweep_id)
        key = self._base + sid
        with self._lock:
            c = self._c()
            try:
                if not (one_round_trip and self._write_new_sweep(c, rid, key, sid, sweep, rows, cov)):
                    self._write_sweep_tx(c, rid, key, sid, sweep, rows, cov)
            except BaseException as exc:
                self._rollback(c)
                self._reload_names()
                if isinstance(exc, self._psycopg.Error):
                    raise self._error("cannot write the memory store", exc) from None
                raise
            if any(k not in self._kind_ids for k in rows.kinds) or sweep.waypoint not in self._wp_ids:
                self._reload_names()

    def _reserve_ids(self, c: Any, n: int) -> np.ndarray:
        """``n`` new observation ids from the block this connection reserved (a new block of
        ``max(n, ID_BLOCK)`` from the sequence when it runs short; ids left unused are a gap)."""
        if len(self._ids) < n:
            got = c.execute(
                "SELECT array_agg(nextval('observation_ids')) FROM generate_series(1, %s)",
                (max(n, ID_BLOCK),),
            ).fetchone()[0]
            self._ids = np.concatenate([self._ids, np.asarray(got, np.int64)])
        out, self._ids = self._ids[:n], self._ids[n:]
        return out

    def _write_new_sweep(
        self, c: Any, rid: int, key: int, sid: int, sweep: SweepRecord, rows: Any, cov: Any
    ) -> bool:
        """The one-round-trip transaction of :meth:`write_sweep`: one statement in its own
        (autocommit) transaction; False, and nothing written, when the sweep is already stored (or
        being written by another connection: the sweep's row waits for that one to end)."""
        args = self._new_sweep_args(c, rid, key, sid, sweep, rows, cov)
        return bool(c.execute(_WRITE_NEW_SWEEP, args, prepare=True).fetchone()[0])

    def _new_sweep_args(
        self, c: Any, rid: int, key: int, sid: int, sweep: SweepRecord, rows: Any, cov: Any
    ) -> tuple[Any, ...]:
        """The parameters of ``_WRITE_NEW_SWEEP``: the rows' columns as binary arrays."""
        # kinds and waypoints are never deleted: ids known once committed are cached
        wp = self._wp_ids.get(sweep.waypoint) or self._name_id(c, "waypoints", "waypoint_id", sweep.waypoint)
        kid_of = np.array(
            [self._kind_ids.get(k) or self._name_id(c, "kinds", "kind_id", k) for k in rows.kinds], np.int64
        )
        n = rows.n
        ids = self._reserve_ids(c, n) if n else np.zeros(0, np.int64)
        rec = rows.rec
        if n:
            kid = kid_of[rows.kind_idx]
            rec[:, 0], rec[:, 1], rec[:, 2], rec[:, 3] = ids, kid, key, wp
        else:
            kid = np.zeros(0, np.int64)
        rec_le = np.ascontiguousarray(rec, "<f8")
        foot_null = rec[:, 12] < 3
        foot_bytes, foot_off = _polygon_wkb(rows.poly, rows.poly_offsets // 16, ~foot_null)
        kinds_n = np.bincount(rows.kind_idx, minlength=len(rows.kinds)) if n else np.zeros(0, np.int64)
        arr = self._array
        box = (rows.bbox[2], rows.bbox[3], rows.bbox[0], rows.bbox[1]) if n else (np.zeros(0),) * 4
        args = (
            key, rid, sid, self.robot, self.floor, wp, float(sweep.start_t), float(sweep.end_t),
            sweep.params_hash, sweep.status, n,
            rid, self.robot, self.floor, wp,
            arr(pgcopy.Fixed(ids, ">i8"), "int8"), arr(pgcopy.Fixed(kid, ">i4"), "int4"),
            *(arr(pgcopy.Fixed(rec_le[:, j], ">f8"), "float8") for j in range(4, 12)),
            arr(pgcopy.Fixed(rec_le.view(np.uint8).reshape(n, 8 * REC_WIDTH)), "bytea"),
            arr(pgcopy.Varying(rows.poly, rows.poly_offsets), "bytea"),
            arr(pgcopy.Varying(foot_bytes, foot_off, foot_null), "bytea"),
            *(arr(pgcopy.Fixed(v, ">f8"), "float8") for v in box),
            rows.meta_json,  # one JSON array (null: no meta), split in the server
            arr(pgcopy.Fixed(kid_of, ">i4"), "int4"), arr(pgcopy.Fixed(kinds_n, ">i4"), "int4"),
            None if cov is None else int(cov[0]), None if cov is None else cov[1],
            sweep.params_hash,
        )  # fmt: skip
        return args

    def explain_write_sweep(
        self,
        sweep: SweepRecord,
        observations: Sequence[Observation],
        coverage_cells: np.ndarray | None = None,
    ) -> list[str]:
        """``EXPLAIN (ANALYZE, BUFFERS, WAL)`` of :meth:`write_sweep`'s statement for a new sweep,
        rolled back (nothing stays but the ids it took; the benchmark prints it)."""
        rid = self._need_recording()
        rows = prepare_rows(Path(self.label), sweep, observations, DEFAULT_INDEX_TILE)
        cov = coverage_blob(self.label, sweep.sweep_id, coverage_cells)
        key = self._base + int(sweep.sweep_id)
        with self._lock:
            c = self._c()
            args = self._new_sweep_args(c, rid, key, int(sweep.sweep_id), sweep, rows, cov)
            try:
                c.execute("BEGIN")
                out = [
                    str(r[0]) for r in c.execute("EXPLAIN (ANALYZE, BUFFERS, WAL) " + _WRITE_NEW_SWEEP, args)
                ]
            finally:
                self._rollback(c)
            return out

    def _rollback(self, c: Any) -> None:
        """End a failed manual transaction (nothing of it stays); a broken connection is left as is."""
        from psycopg.pq import TransactionStatus

        try:
            if c.info.transaction_status in (TransactionStatus.INTRANS, TransactionStatus.INERROR):
                c.execute("ROLLBACK")
        except self._psycopg.Error:
            pass

    def _write_sweep_tx(
        self, c: Any, rid: int, key: int, sid: int, sweep: SweepRecord, rows: Any, cov: Any
    ) -> None:
        """The transaction of :meth:`write_sweep_copy` (BEGIN … COMMIT; the caller rolls back on
        failure), also :meth:`write_sweep`'s for a sweep stored before."""
        with c.pipeline():
            c.execute("BEGIN")
            c.execute("SELECT pg_advisory_xact_lock(%s)", (key,))  # one writer per sweep at a time
            # a statement of its own after the lock: its snapshot sees a sweep committed meanwhile
            cur = c.execute(
                "SELECT (SELECT ARRAY[params_hash, status] FROM sweeps WHERE sweep_key=%s), "
                "ARRAY(SELECT nextval('observation_ids') FROM generate_series(1, %s))",
                (key, rows.n),
            )
        old, ids = cur.fetchone()
        # kinds and waypoints are never deleted: ids known once committed are cached
        wp = self._wp_ids.get(sweep.waypoint) or self._name_id(c, "waypoints", "waypoint_id", sweep.waypoint)
        kid_of = np.array(
            [self._kind_ids.get(k) or self._name_id(c, "kinds", "kind_id", k) for k in rows.kinds], np.int64
        )
        if old is not None:
            if old[0] != sweep.params_hash and old[1] == STATUS_DONE:
                self._shelve(c, key)
            self._delete_sweeps(c, [key])
        if rows.n:
            payload = self._copy_payload(rows, np.asarray(ids, np.int64), key, rid, wp, kid_of)
            with c.cursor().copy(
                f"COPY observations ({_OBS_COLUMNS_BINARY}) FROM STDIN (FORMAT BINARY)"
            ) as cp:
                cp.write(payload)
        with c.pipeline():
            c.execute("DELETE FROM shelf WHERE sweep_key=%s AND params_hash=%s", (key, sweep.params_hash))
            c.execute(
                "INSERT INTO sweeps(sweep_key, recording_id, sweep_id, robot, floor, waypoint_id, start_t, "
                "end_t, params_hash, status, n_obs) VALUES (%s,%s,%s,%s,%s,%s,%s,%s,%s,%s,%s)",
                (
                    key, rid, sid, self.robot, self.floor, wp, float(sweep.start_t), float(sweep.end_t),
                    sweep.params_hash, sweep.status, rows.n,
                ),
            )  # fmt: skip
            if rows.n:
                kinds_n = np.bincount(rows.kind_idx, minlength=len(rows.kinds))
                c.execute(
                    "INSERT INTO sweep_kinds SELECT %s, * FROM unnest(%s::int[], %s::int[])",
                    (key, kid_of.tolist(), kinds_n.tolist()),
                )
            if cov is not None:
                c.execute("INSERT INTO coverage VALUES (%s,%s,%s)", (key, cov[0], cov[1]))
            c.execute("COMMIT")

    def _copy_payload(
        self, rows: Any, ids: np.ndarray, key: int, rid: int, wp: int, kid_of: np.ndarray
    ) -> bytes:
        """The binary COPY stream of one sweep's rows (the columns of ``_OBS_COLUMNS``)."""

        n = rows.n
        kid = kid_of[rows.kind_idx]
        rec = rows.rec
        rec[:, 0] = ids
        rec[:, 1] = kid
        rec[:, 2] = key
        rec[:, 3] = wp
        rec_le = np.ascontiguousarray(rec, "<f8")
        npts = rows.rec[:, 12].astype(np.int64)
        foot_null = npts < 3
        foot_bytes, foot_off = _polygon_wkb(rows.poly, rows.poly_offsets // 16, ~foot_null)
        meta_null = np.ones(n, bool)
        meta_texts: list[bytes] = []
        if rows.meta_json is not None:
            enc = _JSON.encode
            for i, m in enumerate(json.loads(rows.meta_json)):
                if m:
                    meta_null[i] = False
                    meta_texts.append(b"\x01" + enc(m).encode())  # jsonb's binary form: version 1
                else:
                    meta_texts.append(b"")
        else:
            meta_texts = [b""] * n
        meta_off = np.zeros(n + 1, np.int64)
        np.cumsum(np.fromiter(map(len, meta_texts), np.int64, n), out=meta_off[1:])
        robot, floor = str(self.robot).encode(), str(self.floor).encode()
        fixed = pgcopy.Record(
            n, [*_OBS_FIXED[:3], ("robot", f"V{len(robot)}"), ("floor", f"V{len(floor)}"), *_OBS_FIXED[3:]]
        )
        fixed["id"], fixed["sweep_key"], fixed["recording_id"] = ids, key, rid
        fixed["robot"] = np.frombuffer(robot, f"V{len(robot)}") if robot else np.zeros(n, "V0")
        fixed["floor"] = np.frombuffer(floor, f"V{len(floor)}") if floor else np.zeros(n, "V0")
        fixed["kind_id"], fixed["waypoint_id"] = kid, wp
        for j, name in enumerate(("t", "x", "y", "z", "score", "area", "angle_deg")):
            fixed[name] = rec_le[:, 4 + j]
        fixed["n_points"] = rec_le[:, 11]
        point = fixed["position"]  # EWKB PointZ, little-endian
        point["order"], point["type"], point["xyz"] = 1, 0x80000001, rec_le[:, 5:8]
        fixed["rec"] = rec_le
        minx, miny, maxx, maxy = rows.bbox
        fixed["bbox"] = np.column_stack([maxx, maxy, minx, miny])  # box_recv: high, low corner
        columns: list[pgcopy.Fixed | pgcopy.Record | pgcopy.Varying] = [
            fixed,
            pgcopy.Varying(foot_bytes, foot_off, foot_null),
            pgcopy.Varying(rows.poly, rows.poly_offsets),
            pgcopy.Varying(b"".join(meta_texts), meta_off, meta_null),
        ]
        return pgcopy.encode_rows(columns)

    def write_sweep_text_copy(
        self,
        sweep: SweepRecord,
        observations: Sequence[Observation],
        coverage_cells: np.ndarray | None = None,
    ) -> None:
        """The write path before the binary COPY (the benchmark's baseline, same rows stored):
        one round trip per statement, the rows as text COPY of one ``write_row`` each."""
        rid = self._need_recording()
        rows = prepare_rows(Path(self.label), sweep, observations, DEFAULT_INDEX_TILE)
        cov = coverage_blob(self.label, sweep.sweep_id, coverage_cells)
        sid = int(sweep.sweep_id)
        key = self._base + sid
        with self._write() as c:
            c.execute("SELECT pg_advisory_xact_lock(%s)", (key,))  # one writer per sweep at a time
            # kinds and waypoints are never deleted: ids known once committed are cached
            wp = self._wp_ids.get(sweep.waypoint) or self._name_id(
                c, "waypoints", "waypoint_id", sweep.waypoint
            )
            kid_of = np.array(
                [self._kind_ids.get(k) or self._name_id(c, "kinds", "kind_id", k) for k in rows.kinds],
                np.int64,
            )
            old = c.execute("SELECT params_hash, status FROM sweeps WHERE sweep_key=%s", (key,)).fetchone()
            if old is not None:
                if old[0] != sweep.params_hash and old[1] == STATUS_DONE:
                    self._shelve(c, key)
                self._delete_sweeps(c, [key])
            c.execute("DELETE FROM shelf WHERE sweep_key=%s AND params_hash=%s", (key, sweep.params_hash))
            c.execute(
                "INSERT INTO sweeps(sweep_key, recording_id, sweep_id, robot, floor, waypoint_id, start_t, "
                "end_t, params_hash, status, n_obs) VALUES (%s,%s,%s,%s,%s,%s,%s,%s,%s,%s,%s)",
                (
                    key, rid, sid, self.robot, self.floor, wp, float(sweep.start_t), float(sweep.end_t),
                    sweep.params_hash, sweep.status, rows.n,
                ),
            )  # fmt: skip
            if rows.n:
                self._copy_rows(c, rows, key, rid, wp, kid_of)
                kinds_n = np.bincount(rows.kind_idx, minlength=len(rows.kinds))
                c.cursor().executemany(
                    "INSERT INTO sweep_kinds VALUES (%s,%s,%s)",
                    [(key, int(k), int(n)) for k, n in zip(kid_of.tolist(), kinds_n.tolist())],
                )
            if cov is not None:
                c.execute("INSERT INTO coverage VALUES (%s,%s,%s)", (key, cov[0], cov[1]))
        if any(k not in self._kind_ids for k in rows.kinds) or sweep.waypoint not in self._wp_ids:
            with self._lock:
                self._reload_names()

    def _copy_rows(self, c: Any, rows: Any, key: int, rid: int, wp: int, kid_of: np.ndarray) -> None:
        """The rows of one sweep (laid out by ``prepare_rows``) into ``observations`` with COPY."""
        import shapely

        n = rows.n
        ids = [r[0] for r in c.execute("SELECT nextval('observation_ids') FROM generate_series(1, %s)", (n,))]
        kid = kid_of[rows.kind_idx]
        rec = rows.rec
        rec[:, 0] = ids
        rec[:, 1] = kid
        rec[:, 2] = key
        rec[:, 3] = wp
        rb = rec.astype("<f8", copy=False).tobytes()
        w = 8 * REC_WIDTH
        cols = Columns(rb, b"".join(rows.blobs))
        position = shapely.to_wkb(shapely.points(cols.xyz), hex=True, output_dimension=3)
        footprint = np.full(n, None, dtype=object)
        has = np.flatnonzero(np.diff(cols.offsets) >= 3)
        if len(has):
            footprint[has] = shapely.to_wkb(cols.geometries(has), hex=True)
        metas: list[Any] = json.loads(rows.meta_json) if rows.meta_json is not None else [None] * n
        num = rec[:, 4:12].tolist()
        boxes = [f"({a!r},{b!r}),({c!r},{d!r})" for a, b, c, d in zip(*(v.tolist() for v in rows.bbox))]
        robot, floor = self.robot, self.floor
        with c.cursor().copy(f"COPY observations ({_OBS_COLUMNS}) FROM STDIN") as cp:
            for i in range(n):
                t, x, y, z, score, area, angle, npts = num[i]
                m = metas[i]
                cp.write_row(
                    (
                        ids[i], key, rid, robot, floor, int(kid[i]), wp, t, x, y, z, score, area, angle,
                        int(npts), position[i], footprint[i], rb[i * w : (i + 1) * w], rows.blobs[i],
                        None if not m else json.dumps(m, default=json_default), boxes[i],
                    )
                )  # fmt: skip

    def _shelve(self, c: Any, key: int, tag: str = "") -> None:
        """Copy a stored sweep's rows onto the shelf (inside a write transaction) under their
        parameters' hash (+ ``tag``), keeping the ``SHELF_DEPTH`` most recently shelved sets."""
        row = c.execute(
            "SELECT w.name, s.start_t, s.end_t, s.params_hash, s.status FROM sweeps s "
            "JOIN waypoints w USING (waypoint_id) WHERE s.sweep_key=%s",
            (key,),
        ).fetchone()
        if row is None:
            return
        wp, start_t, end_t, phash, status = row
        n, rec, poly = c.execute(
            "SELECT count(*), string_agg(rec, ''::bytea ORDER BY id), string_agg(poly, ''::bytea ORDER BY id) "
            "FROM observations WHERE sweep_key=%s",
            (key,),
        ).fetchone()
        metas = [
            r[0] for r in c.execute("SELECT meta FROM observations WHERE sweep_key=%s ORDER BY id", (key,))
        ]
        cells = c.execute("SELECT cells FROM coverage WHERE sweep_key=%s", (key,)).fetchone()
        c.execute(
            "INSERT INTO shelf VALUES (%s,%s,%s,%s,%s,%s,%s,%s,%s,%s,%s,%s) ON CONFLICT (sweep_key, params_hash) "
            "DO UPDATE SET shelved_t=excluded.shelved_t, waypoint=excluded.waypoint, start_t=excluded.start_t, "
            "end_t=excluded.end_t, status=excluded.status, n_obs=excluded.n_obs, rec=excluded.rec, "
            "poly=excluded.poly, meta=excluded.meta, cells=excluded.cells",
            (
                key, phash + tag, time.time(), wp, start_t, end_t, status, int(n), rec or b"", poly or b"",
                json.dumps(metas) if any(metas) else None, None if cells is None else cells[0],
            ),
        )  # fmt: skip
        c.execute(
            "DELETE FROM shelf WHERE sweep_key=%s AND params_hash NOT IN (SELECT params_hash FROM shelf "
            "WHERE sweep_key=%s ORDER BY shelved_t DESC LIMIT %s)",
            (key, key, SHELF_DEPTH),
        )

    def shelved(self, params_hash: str) -> set[int]:
        """Sweeps (of the scope) whose rows under ``params_hash`` are on the shelf."""
        conds, args = self._scope("s")
        where = "".join(f" AND {x}" for x in conds)
        with self._lock:
            rows = (
                self._c()
                .execute(
                    f"SELECT {self._sid_col('s')} FROM shelf h JOIN sweeps s USING (sweep_key) "
                    f"WHERE h.params_hash=%s{where}",
                    (params_hash, *args),
                )
                .fetchall()
            )
        return {int(r[0]) for r in rows}

    def restore(self, sweep_id: int, params_hash: str) -> bool:
        """Bring a sweep's shelved rows of ``params_hash`` back (the current ones go on the shelf)."""
        self._need_recording()
        key = self._base + int(sweep_id)
        with self._lock:
            row = (
                self._c()
                .execute(
                    "SELECT waypoint, start_t, end_t, status, rec, poly, meta, cells FROM shelf "
                    "WHERE sweep_key=%s AND params_hash=%s",
                    (key, params_hash),
                )
                .fetchone()
            )
            if row is None:
                return False
            wp, start_t, end_t, status, rec, poly, meta_json, cells = row
            cols = Columns(bytes(rec), bytes(poly))
            if len(cols.id) and int(cols.kind_id.max()) >= len(self._kind_names):
                self._reload_names()
            metas = json.loads(meta_json) if meta_json else None
            obs = cols.observations(self._kind_names, int(sweep_id), wp, metas)
            record = SweepRecord(int(sweep_id), wp, float(start_t), float(end_t), params_hash, status)
            self.write_sweep(record, obs, None if cells is None else union_cells([bytes(cells)]))
        return True

    @staticmethod
    def _delete_sweeps(c: Any, keys: Sequence[int]) -> int:
        """Delete sweeps with everything they produced (inside a write transaction)."""
        if not keys:
            return 0
        arg = (list(keys),)
        for table in ("observations", "sweep_kinds", "coverage"):
            c.execute(f"DELETE FROM {table} WHERE sweep_key = ANY(%s)", arg)
        return int(c.execute("DELETE FROM sweeps WHERE sweep_key = ANY(%s)", arg).rowcount)

    def delete_sweep(self, sweep_id: int) -> bool:
        """Remove one sweep of the recording (its rows, coverage and shelf); True if it was stored."""
        self._need_recording()
        key = self._base + int(sweep_id)
        with self._write() as c:
            c.execute("DELETE FROM shelf WHERE sweep_key=%s", (key,))
            return self._delete_sweeps(c, [key]) > 0

    def recording_fingerprint(self) -> str | None:
        """The recording's fingerprint as recorded in ``recordings`` (None: none yet)."""
        rid = self._need_recording()
        with self._lock:
            row = (
                self._c()
                .execute("SELECT fingerprint FROM recordings WHERE recording_id=%s", (rid,))
                .fetchone()
            )
        return None if row is None or row[0] is None else str(row[0])

    def record_fingerprint(
        self, text: str, *, expect: str | None, shelve_as: str | None = None, unshelve: str | None = None
    ) -> int | None:
        """Record the recording's fingerprint (see :meth:`hcviz.memory.store.Store.record_fingerprint`);
        only this recording's sweeps and shelf entries are touched."""
        rid = self._need_recording()
        lo, hi = self._base, self._base + (1 << SWEEP_SHIFT) - 1
        with self._write() as c:
            row = c.execute(
                "SELECT fingerprint FROM recordings WHERE recording_id=%s FOR UPDATE", (rid,)
            ).fetchone()
            if row is None or row[0] != expect:
                return None
            n = 0
            mine = "sweep_key BETWEEN %s AND %s"
            if shelve_as is not None:
                tag = f"@{shelve_as}"
                c.execute(
                    f"DELETE FROM shelf WHERE {mine} AND right(params_hash, %s) = %s", (lo, hi, len(tag), tag)
                )
                c.execute(
                    f"UPDATE shelf SET params_hash = params_hash || %s WHERE {mine} AND strpos(params_hash, '@') = 0",
                    (tag, lo, hi),
                )
                keys = [
                    int(r[0]) for r in c.execute("SELECT sweep_key FROM sweeps WHERE recording_id=%s", (rid,))
                ]
                done = {
                    int(r[0])
                    for r in c.execute(
                        "SELECT sweep_key FROM sweeps WHERE recording_id=%s AND status=%s", (rid, STATUS_DONE)
                    )
                }
                for key in sorted(done):
                    c.execute("SELECT pg_advisory_xact_lock(%s)", (key,))
                    self._shelve(c, key, tag)
                n = len(done)
                self._delete_sweeps(c, keys)
            if unshelve is not None:
                tag = f"@{unshelve}"
                c.execute(
                    f"DELETE FROM shelf h WHERE {mine} AND EXISTS (SELECT 1 FROM shelf t WHERE t.sweep_key = "
                    "h.sweep_key AND t.params_hash = h.params_hash || %s)",
                    (lo, hi, tag),
                )
                c.execute(
                    f"UPDATE shelf SET params_hash = left(params_hash, -%s) WHERE {mine} AND right(params_hash, %s) = %s",
                    (len(tag), lo, hi, len(tag), tag),
                )
            c.execute("UPDATE recordings SET fingerprint=%s WHERE recording_id=%s", (text, rid))
        return n

    def check_writable(self) -> None:
        """Raise StoreError (one line) unless sweeps can be written here; writes nothing."""
        self._need_recording()
        with self._write() as c:
            c.execute("UPDATE meta SET value = value WHERE key = 'format'")

    def invalidate(self, keep_params_hash: str) -> int:
        """Delete every sweep of the recording produced by other perception parameters."""
        rid = self._need_recording()
        with self._write() as c:
            keys = [
                int(r[0])
                for r in c.execute(
                    "SELECT sweep_key FROM sweeps WHERE recording_id=%s AND params_hash != %s",
                    (rid, keep_params_hash),
                ).fetchall()
            ]
            return self._delete_sweeps(c, keys)

    # ------------------------------------------------------------------ sweeps

    def _sweep_rows(self, extra: list[str], extra_args: list[Any]) -> list[SweepRecord]:
        conds, args = self._scope("s")
        conds, args = conds + extra, args + extra_args
        sid = self._sid_col("s")
        sql = (
            f"SELECT {sid}, w.name, s.start_t, s.end_t, s.params_hash, s.status FROM sweeps s "
            "JOIN waypoints w USING (waypoint_id)"
        )
        if conds:
            sql += " WHERE " + " AND ".join(conds)
        with self._lock:
            rows = self._c().execute(sql + f" ORDER BY s.start_t, {sid}", args).fetchall()
        return [SweepRecord(int(a), str(b), float(c), float(d), str(e), str(f)) for a, b, c, d, e, f in rows]

    def sweeps(self, params_hash: str | None = None) -> list[SweepRecord]:
        if params_hash is None:
            return self._sweep_rows([], [])
        return self._sweep_rows(["s.params_hash = %s"], [params_hash])

    def sweep(self, sweep_id: int) -> SweepRecord | None:
        """One stored sweep of the scope, or None."""
        rows = self._sweep_rows(["s.sweep_key = %s"], [self._base + int(sweep_id)])
        return rows[0] if rows else None

    def done_sweep_ids(self, params_hash: str) -> set[int]:
        return {
            s.sweep_id
            for s in self._sweep_rows(["s.params_hash = %s", "s.status = %s"], [params_hash, STATUS_DONE])
        }

    def recordings(self) -> list[tuple[str, str, str]]:
        """(name, robot, floor) of every recording in the memory (of the scope's floor/robot)."""
        conds, args = [], []
        for col, v in (("floor", self.floor), ("robot", self.robot)):
            if v is not None:
                conds.append(f"{col} = %s")
                args.append(v)
        sql = "SELECT name, robot, floor FROM recordings" + (" WHERE " + " AND ".join(conds) if conds else "")
        with self._lock:
            return [(str(a), str(b), str(c)) for a, b, c in self._c().execute(sql + " ORDER BY name", args)]

    def floors(self) -> list[str]:
        """Every floor the memory has recordings of, sorted."""
        with self._lock:
            return [
                str(f) for (f,) in self._c().execute("SELECT DISTINCT floor FROM recordings ORDER BY floor")
            ]

    def recordings_by_id(self) -> dict[int, tuple[str, str, str]]:
        """``recording_id → (name, robot, floor)`` of every recording of the scope's floor/robot."""
        conds, args = [], []
        for col, v in (("floor", self.floor), ("robot", self.robot)):
            if v is not None:
                conds.append(f"{col} = %s")
                args.append(v)
        sql = "SELECT recording_id, name, robot, floor FROM recordings"
        sql += " WHERE " + " AND ".join(conds) if conds else ""
        with self._lock:
            rows = self._c().execute(sql, args).fetchall()
        return {int(i): (str(n), str(r), str(f)) for i, n, r, f in rows}

    # ------------------------------------------------------------------ queries

    def count(self, kind: str | None = None) -> int:
        conds, args = self._scope("s")
        with self._lock:
            c = self._c()
            if kind is None:
                sql = "SELECT COALESCE(SUM(s.n_obs), 0) FROM sweeps s"
            else:
                kid = self._kind_id(kind)
                if kid is None:
                    return 0
                sql = "SELECT COALESCE(SUM(k.n), 0) FROM sweep_kinds k JOIN sweeps s USING (sweep_key)"
                conds, args = [*conds, "k.kind_id = %s"], [*args, kid]
            if conds:
                sql += " WHERE " + " AND ".join(conds)
            return int(c.execute(sql, args).fetchone()[0])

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
        """Observations matching every filter, ordered by (t, id); semantics of
        :mod:`hcviz.memory.store`. PostGIS pre-selects on its indexes; the exact tests are the
        SQLite store's (float64 time, shapely footprints)."""
        spatial = SpatialFilter(bbox, polygon, where)
        if spatial.empty or (t0 is not None and t1 is not None and t0 > t1):
            return ObservationBatch.empty()
        with self._lock:
            c = self._c()
            select = self._select(kind, t0, t1, spatial, waypoint, sweep_ids)
            if select is None:
                return ObservationBatch.empty()
            sql, args = select
            try:  # prepared once per shape of query and connection, planned per call (__init__)
                n, _poly_len, rec, poly = c.execute(sql, args, prepare=True).fetchone()
            except self._psycopg.Error as exc:
                raise self._error("query failed", exc) from None
            if not n:
                return ObservationBatch.empty()
            cols = Columns(bytes(rec), bytes(poly))
            if int(cols.kind_id.max()) >= len(self._kind_names) or int(cols.wp_id.max()) >= len(
                self._wp_names
            ):
                self._reload_names()
            kind_names, wp_names = self._kind_names, self._wp_names
        cols.sweep_id -= self._base
        keep = cols.spatial_mask(spatial.box, spatial.geom, where)
        return cols.batch(keep, kind_names, wp_names)

    def _select(
        self,
        kind: str | Sequence[str] | None,
        t0: float | None,
        t1: float | None,
        spatial: SpatialFilter,
        waypoint: str | None,
        sweep_ids: Sequence[int] | None,
    ) -> tuple[str, list[Any]] | None:
        """The SQL of :meth:`query` and its arguments (None: nothing can match)."""
        conds, args = self._scope("o")
        # every condition is one of the GiST over (kind, t, bbox); the types are the
        # columns' (psycopg would send small ints as smallint, which the index cannot use)
        if kind is not None:
            names = [kind] if isinstance(kind, str) else list(kind)
            kind_ids = sorted({k for k in (self._kind_id(n) for n in names) if k is not None})
            if not kind_ids:
                return None
            if len(kind_ids) == 1:
                conds.append("o.kind_id = %s::int")
                args.append(kind_ids[0])
            else:
                conds.append("o.kind_id = ANY(%s::int[])")
                args.append(kind_ids)
        if spatial.region is not None:
            # the box of the footprint and the point pre-selects for both modes
            conds.append("o.bbox && box(point(%s::float8, %s::float8), point(%s::float8, %s::float8))")
            args += [float(v) for v in spatial.region]
        if t0 is not None:
            conds.append("o.t >= %s::float8")
            args.append(float(t0))
        if t1 is not None:
            conds.append("o.t <= %s::float8")
            args.append(float(t1))
        if sweep_ids is not None:
            conds.append("o.sweep_key = ANY(%s::bigint[])")
            args.append(self._keys(sweep_ids))
        if waypoint is not None:
            conds.append("o.waypoint_id = (SELECT waypoint_id FROM waypoints WHERE name = %s)")
            args.append(waypoint)
        return self.fetch_sql + (" WHERE " + " AND ".join(conds) if conds else ""), args

    def explain_query(self, kind: str | Sequence[str] | None = None, **kw: Unpack[QueryArgs]) -> list[str]:
        """``EXPLAIN (ANALYZE, BUFFERS)`` of the SQL that :meth:`query` runs for these arguments
        (the benchmark prints it); [] when the query needs no SQL."""
        spatial = SpatialFilter(kw.pop("bbox", None), kw.pop("polygon", None), kw.pop("where", "intersects"))
        with self._lock:
            select = self._select(
                kind,
                kw.pop("t0", None),
                kw.pop("t1", None),
                spatial,
                kw.pop("waypoint", None),
                kw.pop("sweep_ids", None),
            )
            if kw:
                raise TypeError(f"unknown query arguments: {sorted(kw)}")
            if select is None:
                return []
            sql, args = select
            return [str(r[0]) for r in self._c().execute("EXPLAIN (ANALYZE, BUFFERS) " + sql, args)]

    def meta(self, ids: Sequence[int] | np.ndarray) -> list[dict[str, object]]:
        """The ``meta`` dicts of observations (same order as ``ids``; {} when none or unknown)."""
        ids_arr = np.asarray(ids, dtype=np.int64).ravel()
        if len(ids_arr) == 0:
            return []
        with self._lock:
            rows = self._c().execute(
                "SELECT id, meta FROM observations WHERE id = ANY(%s) AND meta IS NOT NULL",
                (ids_arr.tolist(),),
            )
            found = {int(i): m for i, m in rows}
        return [dict(found.get(int(i)) or {}) for i in ids_arr.tolist()]

    # ------------------------------------------------------------------ coverage

    def coverage(
        self, sweep_ids: Sequence[int] | None = None, t0: float | None = None, t1: float | None = None
    ) -> tuple[np.ndarray, float]:
        """Unique observed floor cells (K, 2) int32 of the chosen sweeps, and the resolution."""
        conds, args = self._scope("s")
        if sweep_ids is not None:
            conds.append("c.sweep_key = ANY(%s)")
            args.append(self._keys(sweep_ids))
        if t0 is not None:
            conds.append("s.end_t >= %s")
            args.append(float(t0))
        if t1 is not None:
            conds.append("s.start_t <= %s")
            args.append(float(t1))
        sql = "SELECT c.cells FROM coverage c JOIN sweeps s USING (sweep_key)"
        if conds:
            sql += " WHERE " + " AND ".join(conds)
        with self._lock:
            blobs = [bytes(r[0]) for r in self._c().execute(sql, args).fetchall()]
        return union_cells(blobs), self._coverage_res

    # ------------------------------------------------------------------ reference regions (per floor)

    def save_reference_regions(self, geojson: Mapping[str, object], note: str = "") -> int:
        """Save a new version of the floor's reference regions; returns its version number."""
        if not isinstance(geojson, dict) or geojson.get("type") != "FeatureCollection":
            raise GeoJSONError(f"{self.label}: reference regions must be a GeoJSON FeatureCollection")
        text = json.dumps(geojson, default=json_default)
        with self._write() as c:
            row = c.execute(
                "INSERT INTO reference_regions(floor, saved_t, note, geojson) VALUES (%s,%s,%s,%s) RETURNING version",
                (self._floor_key(), time.time(), note, text),
            ).fetchone()
            return int(row[0])

    def reference_regions(self, version: int | None = None) -> dict[str, object] | None:
        """The latest (or the given version of the) floor's reference regions, or None."""
        with self._lock:
            if version is None:
                row = (
                    self._c()
                    .execute(
                        "SELECT geojson FROM reference_regions WHERE floor=%s ORDER BY version DESC LIMIT 1",
                        (self._floor_key(),),
                    )
                    .fetchone()
                )
            else:
                row = (
                    self._c()
                    .execute(
                        "SELECT geojson FROM reference_regions WHERE floor=%s AND version=%s",
                        (self._floor_key(), int(version)),
                    )
                    .fetchone()
                )
        return None if row is None else dict(json.loads(row[0]))

    def reference_history(self) -> list[tuple[int, float, str]]:
        with self._lock:
            rows = (
                self._c()
                .execute(
                    "SELECT version, saved_t, note FROM reference_regions WHERE floor=%s ORDER BY version",
                    (self._floor_key(),),
                )
                .fetchall()
            )
        return [(int(v), float(t), str(n)) for v, t, n in rows]
