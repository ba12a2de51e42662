"""One printed row per target of the performance issue, so that ``make bench`` can gather them.

Every benchmark that measures a row of issue 26's table calls :func:`target_row`; it prints one
line that starts with ``TARGET |`` and holds the figure, the value measured, the target, the
baseline measured beside it in the same run (when the row has one) and the ratio between them,
plus whether the target was met or by how much it was missed. ``make bench`` prints those lines
again, as one table, after every benchmark has run.
"""

from __future__ import annotations

import os


def load_average() -> str:
    """The 1/5/15-minute load averages, as printed beside every figure."""
    one, five, fifteen = os.getloadavg()
    return f"{one:.2f} {five:.2f} {fifteen:.2f}"


def target_row(
    figure: str,
    measured: float,
    target: float,
    unit: str,
    *,
    baseline: float | None = None,
    baseline_name: str = "",
    higher_is_better: bool = False,
) -> str:
    """Print (and return) the ``TARGET |`` row for one figure.

    ``ratio`` is baseline / measured for times (how many times faster than the baseline) and
    measured / baseline for rates (``higher_is_better``); a missed target says by how much.
    """
    if higher_is_better:
        met = measured >= target
        miss = (
            ""
            if met
            else f"missed by {target - measured:.3g} {unit} ({target / max(measured, 1e-12):.2f}x short)"
        )
        ratio = None if baseline is None else measured / max(baseline, 1e-12)
    else:
        met = measured <= target
        miss = (
            ""
            if met
            else f"missed by {measured - target:.3g} {unit} ({measured / max(target, 1e-12):.2f}x the target)"
        )
        ratio = None if baseline is None else baseline / max(measured, 1e-12)
    base = "—" if baseline is None else f"{baseline:.4g} {unit} ({baseline_name or 'baseline'})"
    ratio_text = "—" if ratio is None else f"{ratio:.2f}x"
    verdict = "met" if met else miss
    sign = "≥" if higher_is_better else "≤"
    row = (
        f"TARGET | {figure} | {measured:.4g} {unit} | {sign} {target:g} {unit} | {base} | "
        f"{ratio_text} | {verdict} | load {load_average()}"
    )
    print(row, flush=True)
    return row
