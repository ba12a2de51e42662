"""A real PostgreSQL + PostGIS server for the tests, started and stopped by the tests themselves.

``initdb`` into a temporary folder, ``pg_ctl start`` on a free TCP port (127.0.0.1) with the unix
socket in that folder, ``CREATE EXTENSION postgis`` in a template database; every test gets a
fresh database made from the template (``CREATE DATABASE … TEMPLATE``, ~0.1 s). The binaries are
the Debian packages' (``postgresql``, ``postgresql-15-postgis-3``, installed by ``make setup``),
found under ``/usr/lib/postgresql/*/bin``.

PostgreSQL refuses to run as root: when the tests run as root, the server runs as the
unprivileged user :data:`PG_USER` (created with ``useradd --system`` when missing) through
``runuser -u``; the data folder is made in ``/tmp`` and given to that user.
"""

from __future__ import annotations

import glob
import itertools
import os
import shutil
import socket
import subprocess
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

PG_USER = "hcviz-pg"
SUPERUSER = "hcviz"
TEMPLATE = "hcviz_template"


def pg_bin_dir() -> Path | None:
    """The newest ``/usr/lib/postgresql/*/bin`` that has ``initdb`` and PostGIS installed."""
    for d in sorted(
        glob.glob("/usr/lib/postgresql/*/bin"), key=lambda p: int(p.split("/")[-2]), reverse=True
    ):
        version = d.split("/")[-2]
        if (Path(d) / "initdb").exists() and glob.glob(
            f"/usr/share/postgresql/{version}/extension/postgis.control"
        ):
            return Path(d)
    return None


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class PostgresServer:
    """One throw-away server; :meth:`new_database` gives a fresh PostGIS database's URL."""

    def __init__(self, bin_dir: Path) -> None:
        self.bin = bin_dir
        self.root = Path(tempfile.mkdtemp(prefix="hcviz-pg-"))
        self.data = self.root / "data"
        self.port = free_port()
        self._as_user: list[str] = []
        if os.geteuid() == 0:
            if subprocess.run(["id", "-u", PG_USER], capture_output=True).returncode != 0:
                subprocess.run(["useradd", "--system", "--no-create-home", PG_USER], check=True)
            shutil.chown(self.root, PG_USER)
            self.root.chmod(0o755)
            self._as_user = ["runuser", "-u", PG_USER, "--"]
        self._counter = itertools.count()

    def _run(self, *args: str) -> None:
        r = subprocess.run([*self._as_user, *args], capture_output=True, text=True, timeout=120)
        if r.returncode != 0:
            raise RuntimeError(f"{args[0]} failed: {r.stdout}{r.stderr}")

    def start(self) -> None:
        self._run(
            str(self.bin / "initdb"), "-D", str(self.data), "-U", SUPERUSER, "--auth=trust",
            "--no-sync", "-E", "UTF8", "--locale=C.UTF-8",
        )  # fmt: skip
        opts = (
            f"-p {self.port} -c listen_addresses=127.0.0.1 -c unix_socket_directories={self.root} "
            "-c fsync=off -c synchronous_commit=off -c full_page_writes=off -c max_connections=60 "
            "-c shared_buffers=64MB"
        )
        self._run(
            str(self.bin / "pg_ctl"), "-D", str(self.data), "-l", str(self.root / "log"),
            "-o", opts, "-w", "-t", "60", "start",
        )  # fmt: skip
        import psycopg

        with psycopg.connect(self.url("postgres"), autocommit=True) as c:
            c.execute(f"CREATE DATABASE {TEMPLATE}")
        with psycopg.connect(self.url(TEMPLATE), autocommit=True) as c:
            c.execute("CREATE EXTENSION postgis")

    def url(self, database: str) -> str:
        return f"postgresql://{SUPERUSER}@127.0.0.1:{self.port}/{database}"

    def new_database(self) -> str:
        """A fresh database with PostGIS installed; its URL."""
        import psycopg

        name = f"t{os.getpid()}_{next(self._counter)}"
        with psycopg.connect(self.url("postgres"), autocommit=True) as c:
            c.execute(f"CREATE DATABASE {name} TEMPLATE {TEMPLATE}")
        return self.url(name)

    def stop(self) -> None:
        try:
            self._run(str(self.bin / "pg_ctl"), "-D", str(self.data), "-m", "immediate", "-w", "stop")
        finally:
            shutil.rmtree(self.root, ignore_errors=True)


def skip_reason() -> str | None:
    """Why a PostgreSQL test cannot run here (None when it can)."""
    try:
        import psycopg  # noqa: F401
    except ImportError:
        return "psycopg is not installed (pip install -e '.[postgis]')"
    if pg_bin_dir() is None:
        return (
            "PostgreSQL + PostGIS are not installed (make setup installs postgresql, postgresql-15-postgis-3)"
        )
    if os.geteuid() == 0 and shutil.which("runuser") is None:
        return "running as root without runuser: PostgreSQL cannot be started as root"
    return None


@pytest.fixture(scope="session")
def postgres_server() -> Iterator[PostgresServer]:
    reason = skip_reason()
    if reason is not None:
        pytest.skip(reason)
    bin_dir = pg_bin_dir()
    assert bin_dir is not None
    server = PostgresServer(bin_dir)
    try:
        server.start()
        yield server
    finally:
        server.stop()


@pytest.fixture
def postgis_url(postgres_server: PostgresServer) -> str:
    """The URL of a fresh, empty PostGIS database on the tests' own server."""
    return postgres_server.new_database()


def pg_write_worker(url: str, recording: str, robot: str, n_sweeps: int, per_sweep: int, errors: Any) -> None:
    """Process target: one recording's synthetic sweeps into the PostGIS memory, one per transaction."""
    from hcviz.memory.postgis import PostGISStore
    from hcviz_testkit.memory_data import write_synthetic_sweeps

    try:
        with PostGISStore(url, recording=recording, robot=robot, floor="f1") as store:
            write_synthetic_sweeps(store, range(n_sweeps), per_sweep)
    except BaseException as exc:  # reported to the parent test
        errors.put(f"writer {recording}: {type(exc).__name__}: {exc}")


def pg_read_worker(url: str, per_sweep: int, stop: Any, errors: Any, stats: Any) -> None:
    """Process target: query the floor while writers append; every sweep seen must be complete."""
    import numpy as np

    from hcviz.memory.postgis import SWEEP_SHIFT, PostGISStore
    from hcviz_testkit.memory_data import DAY, T0, expected_count

    n_queries, last = 0, -1
    try:
        with PostGISStore(url, floor="f1", readonly=True) as store:
            while True:
                done = stop.is_set()
                b = store.query(None, t0=T0, t1=T0 + 40 * DAY)
                if len(b) < last:
                    raise AssertionError(f"rows went from {last} to {len(b)}")
                last = len(b)
                keys, counts = np.unique(b.sweep_id, return_counts=True)
                for key, n in zip(keys.tolist(), counts.tolist()):
                    sid = key & ((1 << SWEEP_SHIFT) - 1)
                    if n != expected_count(sid, per_sweep):
                        raise AssertionError(f"sweep {key} seen with {n} rows (half-written?)")
                store.query("chair", bbox=(0.0, 0.0, 20.0, 20.0), t0=T0, t1=T0 + 5 * DAY)
                store.coverage()
                n_queries += 1
                if done:
                    break
    except BaseException as exc:
        errors.put(f"reader: {type(exc).__name__}: {exc}")
    stats.put((n_queries, last))


def _main(argv: list[str] | None = None) -> int:
    """``python -m hcviz_testkit.postgres write URL RECORDING N PER``: write sweeps 0..N-1, printing
    ``committed SID`` after each commit (the kill test's writer)."""
    import sys

    from hcviz.memory.postgis import PostGISStore
    from hcviz_testkit.memory_data import expected_count, synthetic_sweep

    _, url, recording, n, per = argv if argv is not None else sys.argv[1:]
    with PostGISStore(url, recording=recording, floor="f1") as store:
        for sid in range(int(n)):
            rec, obs, cells = synthetic_sweep(sid, expected_count(sid, int(per)))
            store.write_sweep(rec, obs, cells)
            print(f"committed {sid}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(_main())
