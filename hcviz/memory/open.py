"""Opening a memory store: the one place that picks the backend (SQLite beside the recording, or
a shared PostGIS database named by a ``postgresql://`` URL)."""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING, Unpack, cast

from hcviz.errors import StoreError
from hcviz.memory.sqlite import SQLiteOptions, SQLiteStore
from hcviz.memory.store import Store

if TYPE_CHECKING:
    from hcviz.memory.postgis import PostGISOptions


class StoreOptions(SQLiteOptions, total=False):
    """:func:`open_store`'s keyword arguments: :class:`SQLiteStore`'s or :class:`PostGISStore`'s."""

    recording: str | None
    robot: str | None
    floor: str | None
    connect_timeout_s: float


def open_store(path: str | os.PathLike[str], **kw: Unpack[StoreOptions]) -> Store:
    """Open (or create) the store at ``path``; ``*.mcap`` paths open the store beside it; a
    ``postgresql://`` URL opens the PostGIS memory (``kw``: :class:`PostGISStore`'s)."""
    from hcviz.memory.postgis import PostGISStore, is_postgres_url

    if is_postgres_url(path):
        return PostGISStore(str(path), **cast("PostGISOptions", kw))
    p = Path(path)
    if p.suffix == ".mcap":
        return SQLiteStore.beside(p, **cast("SQLiteOptions", kw))
    return SQLiteStore(p, **cast("SQLiteOptions", kw))


def recording_key(recording: str | os.PathLike[str]) -> str:
    """The name a recording has in a shared memory: its resolved path."""
    return str(Path(recording).resolve())


def check_store_spec(spec: str | None) -> str | None:
    """A ``--store`` value checked: None / ``sqlite`` (the file beside the recording) → None, a
    PostgreSQL URL → itself; anything else is refused in one line."""
    from hcviz.memory.postgis import is_postgres_url

    if spec is None or spec == "sqlite":
        return None
    if is_postgres_url(spec):
        return spec
    raise StoreError(f"--store: {spec!r} is neither 'sqlite' nor a postgresql://… URL")


def open_memory(
    spec: str | None,
    recording: str | os.PathLike[str],
    *,
    robot: str | None = None,
    floor: str | None = None,
    readonly: bool = False,
) -> Store:
    """The memory a ``--store`` value names, for ``recording``: the SQLite file beside it, or
    the recording's part of the PostGIS memory (rows keyed by ``robot`` and ``floor``)."""
    url = check_store_spec(spec)
    if url is None:
        return SQLiteStore.beside(Path(recording), readonly=readonly)
    from hcviz.memory.postgis import PostGISStore

    return PostGISStore(url, recording=recording_key(recording), robot=robot, floor=floor, readonly=readonly)


@contextmanager
def shared_part(
    url: str | None, recording: str | os.PathLike[str], *, robot: str | None = None, floor: str | None = None
) -> Iterator[Store | None]:
    """The recording's part of the PostGIS memory at ``url``, closed on leaving; None for no URL
    (the caller's default: the SQLite store beside the recording)."""
    store = None if url is None else open_memory(url, recording, robot=robot, floor=floor)
    try:
        yield store
    finally:
        if store is not None:
            store.close()
