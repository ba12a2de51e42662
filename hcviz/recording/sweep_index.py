"""The sweep index of a recording: sweeps from the marker topic's messages, or from time gaps
between frames when a recording has no marker topic."""

from __future__ import annotations

from collections.abc import Iterable

from hcviz.recording.types import SweepInfo
from hcviz.recording.writer import SWEEP_STATUS_NAME


def marker_info(msg: object) -> SweepInfo | None:
    """The sweep a decoded sweep-marker message (diagnostic_msgs/DiagnosticArray) announces, or None."""
    for st in getattr(msg, "status", []) or []:
        vals = {kv.key: kv.value for kv in (st.values or [])}
        if st.name == SWEEP_STATUS_NAME or "sweep_id" in vals:
            return SweepInfo(
                int(vals["sweep_id"]),
                str(vals.get("waypoint", "")),
                int(vals["start_ns"]),
                int(vals["end_ns"]),
                str(vals.get("pattern", "unknown")),
            )
    return None


def pattern_of(n: int) -> str:
    """The scan pattern a sweep of ``n`` frames was taken with (51: complete, 17: medium)."""
    return {51: "complete", 17: "medium"}.get(n, "unknown")


def gap_sweeps(stamps: Iterable[int], gap_ns: int) -> list[SweepInfo]:
    """Frame stamps grouped into sweeps by time gaps longer than ``gap_ns`` (ids 0.., no waypoint)."""
    out: list[SweepInfo] = []
    group: list[int] = []
    for s in sorted(stamps):
        if group and s - group[-1] > gap_ns:
            out.append(SweepInfo(len(out), "", group[0], group[-1], pattern_of(len(group))))
            group = []
        group.append(s)
    if group:
        out.append(SweepInfo(len(out), "", group[0], group[-1], pattern_of(len(group))))
    return out
