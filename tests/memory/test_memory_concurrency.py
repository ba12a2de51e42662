"""One process writes sweeps while another queries the same store (WAL, busy_timeout)."""

from __future__ import annotations

import multiprocessing as mp
from pathlib import Path

from hcviz.memory import SQLiteStore
from hcviz_testkit.memory_data import expected_count, read_worker, write_worker

PER_SWEEP = 80


def test_writer_and_reader_run_together(tmp_path: Path) -> None:
    p = tmp_path / "shared.hcdb"
    SQLiteStore(p).close()
    ctx = mp.get_context("spawn")
    errors, stats, stop = ctx.Queue(), ctx.Queue(), ctx.Event()
    n_sweeps = 150
    writer = ctx.Process(target=write_worker, args=(str(p), 0, n_sweeps, PER_SWEEP, errors))
    reader = ctx.Process(target=read_worker, args=(str(p), PER_SWEEP, stop, errors, stats))
    reader.start()
    writer.start()
    writer.join(timeout=60)
    stop.set()
    reader.join(timeout=60)
    assert writer.exitcode == 0 and reader.exitcode == 0
    errs = []
    while not errors.empty():
        errs.append(errors.get())
    assert errs == []
    n_queries, last_rows = stats.get(timeout=5)
    assert n_queries >= 3  # the reader really ran while the writer wrote
    total = sum(expected_count(s, PER_SWEEP) for s in range(n_sweeps))
    assert last_rows == total  # its last query (after the writer finished) saw everything
    with SQLiteStore(p) as s:
        assert s.count() == total and len(s.sweeps()) == n_sweeps
