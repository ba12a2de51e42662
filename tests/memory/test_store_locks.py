"""Opening the store never drops this process's SQLite locks on it.

A plain ``open()``/``close()`` of the store file (as the header check once did) drops every POSIX
lock the process holds on that file, so another process's last-looking close deleted the WAL under
this process's open connections ("database disk image is malformed" in the app while perception
ran in its own process)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from hcviz.memory.sqlite import SQLiteStore
from hcviz_testkit.memory_data import expected_count, write_synthetic_sweeps

OTHER_PROCESS = """
import sqlite3, sys
c = sqlite3.connect(sys.argv[1])
c.execute("SELECT count(*) FROM sqlite_master").fetchall()
c.close()
"""


def test_a_second_open_keeps_the_first_connections_locks(tmp_path: Path) -> None:
    path = tmp_path / "s.hcdb"
    first = SQLiteStore(path)
    try:
        write_synthetic_sweeps(first, range(3), per_sweep=20)
        rows = len(first.query())
        assert rows == sum(expected_count(s, 20) for s in range(3))
        wal = path.with_name(path.name + "-wal")
        assert wal.exists()
        SQLiteStore(path, readonly=True).close()  # a second open and close in this process
        # another process opens and closes the store: it must see this process's connection
        subprocess.run([sys.executable, "-c", OTHER_PROCESS, str(path)], check=True)
        assert wal.exists(), "the other process took this one's connection for gone and removed the WAL"
        assert len(first.query()) == rows
    finally:
        first.close()
