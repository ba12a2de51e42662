"""Small replica recordings made by the real simulator through the real CLI (``hcviz simulate``)."""

from __future__ import annotations

from pathlib import Path
from typing import Any


def small_replica_args(
    out: Path,
    *,
    sweeps: int,
    width: int = 320,
    height: int = 240,
    workers: int | None = None,
    pattern: str = "medium",
) -> list[str]:
    """The ``hcviz simulate`` arguments of :func:`simulate_small_replica` (for a subprocess too)."""
    args = ["simulate", "--world", "replica", "--days", "1", "--out", str(out), "--pattern", pattern]
    args += ["--width", str(width), "--height", str(height), "--max-sweeps", str(sweeps)]
    return args if workers is None else [*args, "--workers", str(workers)]


def simulate_small_replica(out: Path, **options: Any) -> Path:
    """``hcviz simulate --world replica --days 1 --pattern medium`` (or ``pattern``: ``complete``
    also looks up, at the ceiling) at a small size — ``options`` as :func:`small_replica_args` —;
    returns ``out`` (with ``out.truth.json`` beside it)."""
    from hcviz.cli import main

    assert main(small_replica_args(out, **options)) == 0, f"hcviz simulate failed for {out}"
    return out
