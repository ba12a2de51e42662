"""`hcviz experiment paper`: the paper's Section V on the replica office, as a Markdown report.

Runs the 16-sweep subset and the whole recording, puts the paper's numbers (DESIGN §2) and ours
side by side, draws per-room figures (initial regions: tables green, chairs red; final regions;
reference regions), the density map with its peaks, and compares subset and month regions.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from shapely.geometry import Polygon

from hcviz.io_util import atomic_write_text, dumps_json
from hcviz.outputs import PNG_METADATA
from hcviz.params import Params

PAPER = {
    "sweeps_used": 16,
    "chair_detections": 34,
    "chair_clusters": 11,
    "real_chairs": 17,
    "tabletops": 16,
    "expanded_regions": 7,
    "regions": 16,
    "reference_regions": 14,
    "reference_covered": 14,
    "month_chair_clusters": 13,
    "month_tabletops": 16,
    "month_expanded_regions": 9,
    "month_person_detections": 1161,
    "peaks": 9,
    "peaks_within": 6,
    "peaks_near": 2,
}

DEFAULT_RECORDING = Path("recordings/replica.mcap")


def region_set_iou(a: list[Polygon], b: list[Polygon]) -> float:
    """IoU of the union of two region sets (how much the two partitions agree)."""
    from shapely.ops import unary_union

    if not a and not b:
        return 1.0
    ua, ub = unary_union(a), unary_union(b)
    union = ua.union(ub).area
    return float(ua.intersection(ub).area / union) if union > 0 else 0.0


def _plot_polys(
    ax: Any, polys: list[Polygon], color: str, alpha: float, label: str | None = None, fill: bool = True
) -> None:
    for i, p in enumerate(polys):
        if p.is_empty:
            continue
        x, y = p.exterior.xy
        if fill:
            ax.fill(x, y, color=color, alpha=alpha, label=label if i == 0 else None)
        ax.plot(x, y, color=color, lw=1.2, label=None if fill or i else label)


def _figures(out: Path, name: str, analysis: Any, truth: dict[str, Any]) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    files = []
    r = analysis.reasoning
    refs = [Polygon(x["polygon"]) for x in truth.get("reference_regions", [])]
    rooms = truth.get("rooms", [])
    walls = truth.get("walls", [])

    def background(ax: Any) -> None:
        for room in rooms:
            poly = Polygon(room["polygon"])
            x, y = poly.exterior.xy
            ax.plot(x, y, color="0.6", lw=0.8)
        for w in walls:
            ax.plot([w["x0"], w["x1"]], [w["y0"], w["y1"]], color="0.3", lw=1.5)
        ax.set_aspect("equal")

    # Per-room panels: initial regions, final regions, reference regions.
    n = max(len(rooms), 1)
    fig, axes = plt.subplots(n, 3, figsize=(12, 3.6 * n), squeeze=False)
    for row, room in enumerate(rooms or [{"name": "all", "polygon": None}]):
        for col, title in enumerate(("initial regions", "final regions", "reference regions")):
            ax = axes[row][col]
            background(ax)
            if col == 0:
                _plot_polys(ax, list(r.table_regions_initial), "tab:green", 0.45, "tables")
                _plot_polys(ax, list(r.chair_regions_initial), "tab:red", 0.45, "chairs")
            elif col == 1:
                _plot_polys(ax, [g.polygon for g in r.regions], "c", 0.4, "regions")
            else:
                _plot_polys(ax, refs, "tab:purple", 0.35, "reference")
            if room.get("polygon"):
                x0, y0, x1, y1 = Polygon(room["polygon"]).bounds
                ax.set_xlim(x0 - 0.3, x1 + 0.3)
                ax.set_ylim(y0 - 0.3, y1 + 0.3)
            ax.set_title(f"{room['name']}: {title}", fontsize=9)
    fig.tight_layout()
    path = out / f"{name}_rooms.png"
    fig.savefig(path, dpi=80, metadata=PNG_METADATA)
    plt.close(fig)
    files.append(path.name)

    # Density map with peaks.
    dm = analysis.density
    fig, ax = plt.subplots(figsize=(9, 7))
    vals = np.where(dm.observed, dm.values, np.nan)
    g = dm.grid
    extent = (
        g.origin[0],
        g.origin[0] + g.shape[1] * g.resolution,
        g.origin[1],
        g.origin[1] + g.shape[0] * g.resolution,
    )
    ax.imshow(np.where(dm.observed, 0.0, 0.5), origin="lower", extent=extent, cmap="gray_r", vmin=0, vmax=1)
    im = ax.imshow(vals, origin="lower", extent=extent, cmap="inferno", alpha=0.85)
    background(ax)
    _plot_polys(ax, [g2.polygon for g2 in r.regions], "c", 0.0, "regions", fill=False)
    labels = analysis.peak_classes.labels
    colors = {"within": "lime", "near": "yellow", "outside": "red"}
    for (x, y), lab in zip(analysis.peaks, labels):
        ax.plot(x, y, marker="*", ms=14, color=colors.get(lab, "white"), mec="k")
    fig.colorbar(im, ax=ax, label="people density")
    ax.set_title(f"{name}: density (σ² = 1 m²), peaks within (green) / near (yellow) / outside (red)")
    path = out / f"{name}_density.png"
    fig.savefig(path, dpi=80, metadata=PNG_METADATA)
    plt.close(fig)
    files.append(path.name)
    return files


def paper_experiment(
    out: Path,
    *,
    days: int = 30,
    recording: Path | None = None,
    progress: bool = True,
    subset_size: int = 16,
    params: Params | None = None,
    pattern: str = "complete",
) -> dict[str, Any]:
    """Run the paper's experiment and write ``out/report.md`` with figures; returns the numbers."""
    from hcviz.workflows.evaluate import evaluate_recording, load_truth

    params = params or Params()
    rec = Path(recording) if recording is not None else DEFAULT_RECORDING
    if not rec.exists():
        from hcviz.sim.simulate import simulate

        simulate("replica", days, rec, seed=0, pattern=pattern, progress=progress)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    truth = load_truth(rec.with_suffix(".truth.json"), complete=True)
    runs: dict[str, Any] = {}
    figures: dict[str, list[str]] = {}
    for name in ("subset", "month"):
        evaluation = evaluate_recording(
            rec, params, sweeps=subset_size if name == "subset" else None, progress=progress
        )
        runs[name] = evaluation.numbers
        analysis = evaluation.run.analysis
        runs[name]["_polygons"] = [g.polygon for g in analysis.reasoning.regions]
        figures[name] = _figures(out, name, analysis, truth)
    iou = region_set_iou(runs["subset"].pop("_polygons"), runs["month"].pop("_polygons"))
    numbers = _table(runs, iou)
    report = _markdown(numbers, figures, runs, rec)
    atomic_write_text(out / "report.md", report)
    atomic_write_text(out / "report.json", dumps_json({"numbers": numbers, "runs": runs}, indent=2))
    return {"numbers": numbers, "subset_month_iou": iou, "runs": runs}


def _table(runs: dict[str, Any], iou: float) -> list[tuple[str, Any, Any]]:
    s, m = runs["subset"], runs["month"]
    return [
        ("sweeps used (subset)", PAPER["sweeps_used"], s["sweeps"]["selected"]),
        ("chair detections (subset)", PAPER["chair_detections"], s["perception"]["chairs"]["detections"]),
        ("chair clusters (subset)", PAPER["chair_clusters"], s["perception"]["chairs"]["clusters"]),
        (
            "real chairs found (subset)",
            f"11 of {PAPER['real_chairs']}",
            f"{s['perception']['chairs']['matched']} of {s['perception']['chairs']['true']}",
        ),
        ("tabletops (subset)", PAPER["tabletops"], s["perception"]["tables"]["detected"]),
        ("expanded regions (subset)", PAPER["expanded_regions"], s["regions"]["expanded"]),
        (
            "regions vs reference (subset)",
            f"{PAPER['regions']} vs {PAPER['reference_regions']}",
            f"{s['regions']['generated']} vs {s['regions']['reference']}",
        ),
        ("reference regions covered (subset)", PAPER["reference_covered"], s["regions"]["reference_covered"]),
        ("mean IoU (subset)", "—", round(s["regions"]["mean_iou"], 3)),
        ("chair clusters (month)", PAPER["month_chair_clusters"], m["perception"]["chairs"]["clusters"]),
        ("tabletops (month)", PAPER["month_tabletops"], m["perception"]["tables"]["detected"]),
        ("expanded regions (month)", PAPER["month_expanded_regions"], m["regions"]["expanded"]),
        ("person detections (month)", PAPER["month_person_detections"], m["density"]["person_detections"]),
        ("density peaks (month)", PAPER["peaks"], m["density"]["peaks"]),
        (
            "peaks within / near (month)",
            f"{PAPER['peaks_within']} / {PAPER['peaks_near']}",
            f"{m['density']['within']} / {m['density']['near']}",
        ),
        ("subset vs month region IoU", "—", round(iou, 3)),
    ]


def _markdown(
    numbers: list[tuple[str, Any, Any]], figures: dict[str, list[str]], runs: dict[str, Any], rec: Path
) -> str:
    lines = [
        "# hcviz — the paper's experiment (Section V) on the replica office",
        "",
        f"Recording: `{rec}`. Produced by `hcviz experiment paper`.",
        "",
        "| quantity | paper | hcviz |",
        "|---|---|---|",
        *[f"| {q} | {p} | {o} |" for q, p, o in numbers],
        "",
    ]
    for name in ("subset", "month"):
        lines += [f"## {name}", ""]
        lines += [f"![{name} {f}]({f})" for f in figures[name]]
        lines += [
            "",
            "```json",
            dumps_json({k: runs[name][k] for k in ("perception", "regions", "density")}, indent=2),
            "```",
            "",
        ]
    return "\n".join(lines)


def random_offices_experiment(
    out: Path,
    *,
    seeds: list[int],
    days: int = 1,
    subset_size: int = 16,
    pattern: str = "complete",
    progress: bool = True,
    params: Params | None = None,
) -> dict[str, Any]:
    """The paper's three properties on random offices: every reference region covered, extra
    regions only at unused tables or table-height surfaces, density peaks within or near a region.

    Simulates ``recordings/random-SEED.mcap`` (if missing) for each seed, evaluates the
    ``subset_size`` sweeps chosen the paper's way and writes ``out/report.md`` and ``report.json``.
    """
    from hcviz.workflows.evaluate import evaluate_recording

    params = params or Params()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for seed in seeds:
        rec = Path("recordings") / f"random-{seed}.mcap"
        if not rec.exists():
            from hcviz.sim.simulate import simulate

            simulate(f"random:{seed}", days, rec, seed=seed, pattern=pattern, progress=progress)
        result = evaluate_recording(rec, params, sweeps=subset_size, progress=progress).numbers
        r, d, p = result["regions"], result["density"], result["perception"]
        rows.append(
            {
                "seed": seed,
                "sweeps": result["sweeps"]["selected"],
                "tables_true": p["tables"]["true"],
                "tables_matched": p["tables"]["matched"],
                "tables_false": p["tables"]["false"],
                "chair_detections": p["chairs"]["detections"],
                "chair_clusters": p["chairs"]["clusters"],
                "chairs_true": p["chairs"]["true"],
                "chairs_matched": p["chairs"]["matched"],
                "chair_recall_per_sweep": p["chairs"]["per_sweep_recall"],
                "reference": r["reference"],
                "reference_covered": r["reference_covered"],
                "generated": r["generated"],
                "extra": r["extra"],
                "extra_at": r.get("extra_at", []),
                "extra_unexplained": r.get("extra_unexplained", 0),
                "mean_iou": r["mean_iou"],
                "person_detections": d["person_detections"],
                "peaks": d["peaks"],
                "within": d["within"],
                "near": d["near"],
                "outside": d["outside"],
                "coverage": d["coverage"],
            }
        )
    lines = [
        "# hcviz on random offices",
        "",
        f"`hcviz experiment random --seeds {','.join(map(str, seeds))}`: each office simulated for {days} day(s)"
        f" ({pattern} pattern), {subset_size} sweeps chosen the paper's way.",
        "",
        "| seed | reference covered | extra (unexplained) | extra at | mean IoU | tables matched / true (false) |"
        " chair clusters (matched / true chairs) | peaks within + near / all |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for x in rows:
        lines.append(
            f"| {x['seed']} | {x['reference_covered']} / {x['reference']} | {x['extra']} ({x['extra_unexplained']})"
            f" | {', '.join(x['extra_at']) or '—'} | {x['mean_iou']:.2f}"
            f" | {x['tables_matched']} / {x['tables_true']} ({x['tables_false']})"
            f" | {x['chair_clusters']} ({x['chairs_matched']} / {x['chairs_true']})"
            f" | {x['within'] + x['near']} / {x['peaks']} |"
        )
    atomic_write_text(out / "report.md", "\n".join(lines) + "\n")
    atomic_write_text(out / "report.json", dumps_json(rows, indent=2))
    return {"seeds": rows}
