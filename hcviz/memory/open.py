"""Opening a memory store by path: the one place that picks the backend (SQLite today)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from hcviz.memory.sqlite import SQLiteStore
from hcviz.memory.store import Store


def open_store(path: Any, **kw: Any) -> Store:
    """Open (or create) the store at ``path``; ``*.mcap`` paths open the store beside it."""
    p = Path(path)
    if p.suffix == ".mcap":
        return SQLiteStore.beside(p, **kw)
    return SQLiteStore(p, **kw)
