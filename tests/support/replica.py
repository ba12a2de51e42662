"""Small replica recordings made by the real simulator through the real CLI (``hcviz simulate``)."""

from __future__ import annotations

from pathlib import Path


def simulate_small_replica(
    out: Path,
    *,
    sweeps: int,
    width: int = 320,
    height: int = 240,
    workers: int | None = None,
    pattern: str = "medium",
) -> Path:
    """``hcviz simulate --world replica --days 1 --pattern medium`` (or ``pattern``: ``complete``
    also looks up, at the ceiling) at a small size; returns ``out`` (with ``out.truth.json``
    beside it)."""
    from hcviz.cli import main

    args = [
        "simulate",
        "--world",
        "replica",
        "--days",
        "1",
        "--out",
        str(out),
        "--pattern",
        pattern,
        "--width",
        str(width),
        "--height",
        str(height),
        "--max-sweeps",
        str(sweeps),
    ]
    if workers is not None:
        args += ["--workers", str(workers)]
    assert main(args) == 0, f"hcviz simulate failed for {out}"
    return out
