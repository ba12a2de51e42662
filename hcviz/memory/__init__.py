"""The spatio-temporal memory: every observation with its time, place and meta-information.

``open_store(path)`` / ``SQLiteStore.beside(recording)`` give a :class:`Store`; callers depend on
the protocol only, so that a server backend (PostgreSQL/PostGIS) can be added beside SQLite.
"""

from hcviz.memory.open import open_store
from hcviz.memory.schema import APPLICATION_ID, DEFAULT_COVERAGE_RES, SCHEMA_VERSION
from hcviz.memory.sqlite import SQLiteStore
from hcviz.memory.store import (
    STATUS_DONE,
    SpatialMode,
    Store,
    SweepRecord,
    lattice_cells,
    unique_cells,
)

__all__ = [
    "APPLICATION_ID",
    "DEFAULT_COVERAGE_RES",
    "SCHEMA_VERSION",
    "STATUS_DONE",
    "SQLiteStore",
    "SpatialMode",
    "Store",
    "SweepRecord",
    "lattice_cells",
    "open_store",
    "unique_cells",
]
