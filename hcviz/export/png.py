"""A top-down PNG of a run: the recording's occupancy map, the people density, the regions (labelled),
the tracked tables and the chair clusters (matplotlib, Agg)."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from hcviz.export.scene import Scene, ring
from hcviz.outputs import PNG_METADATA


def _extent(
    origin: tuple[float, float], resolution: float, shape: tuple[int, int]
) -> tuple[float, float, float, float]:
    return (origin[0], origin[0] + shape[1] * resolution, origin[1], origin[1] + shape[0] * resolution)


def _loop(xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    closed = np.vstack([xy, xy[:1]])
    return closed[:, 0], closed[:, 1]


def write_png(scene: Scene, out: Path, dpi: int = 110) -> dict[str, Any]:
    """Write the figure at ``out`` (temp file + rename)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    r = scene.final.reasoning
    dm = scene.final.density
    fig, ax = plt.subplots(figsize=(10, 8))
    if scene.occupancy is not None:
        occ = np.asarray(scene.occupancy.data, dtype=np.float64)
        shade = np.where(occ < 0, 0.75, 1.0 - np.clip(occ, 0, 100) / 100.0 * 0.85)
        ax.imshow(
            shade,
            origin="lower",
            cmap="gray",
            vmin=0,
            vmax=1,
            interpolation="nearest",
            extent=_extent(scene.occupancy.origin_xy, scene.occupancy.resolution, occ.shape),
        )
    g = dm.grid
    vals = np.where(dm.observed, dm.values, np.nan)
    if np.isfinite(vals).any():
        im = ax.imshow(
            vals,
            origin="lower",
            cmap="inferno",
            alpha=0.6,
            interpolation="nearest",
            extent=_extent(g.origin, g.resolution, g.shape),
        )
        fig.colorbar(im, ax=ax, label="people density (detections / m²)", shrink=0.8)
    for t in r.tables:
        x, y = _loop(ring(t.polygon))
        ax.fill(x, y, color="tab:green", alpha=0.55, lw=0)
    for cl in r.clusters:
        if getattr(cl.footprint, "geom_type", "") == "Polygon":
            x, y = _loop(ring(cl.footprint))
            ax.plot(x, y, color="tab:red", lw=0.8)
        ax.plot(*cl.centroid, marker="o", ms=5, color="tab:red", mec="k", mew=0.5)
    for reg in r.regions:
        x, y = _loop(ring(reg.polygon))
        ax.fill(x, y, color="c", alpha=0.25, lw=0)
        ax.plot(x, y, color="c", lw=1.5)
        c = reg.polygon.centroid
        ax.annotate(
            f"{reg.id}",
            (c.x, c.y),
            ha="center",
            va="center",
            fontsize=9,
            color="k",
            bbox={"boxstyle": "round,pad=0.2", "fc": "white", "alpha": 0.8, "lw": 0},
        )
    ax.set_aspect("equal")
    ax.set_xlabel("x (m, map)")
    ax.set_ylabel("y (m, map)")
    ax.set_title(
        f"{Path(scene.recording).name}: {len(r.regions)} regions (cyan), {len(r.tables)} tables "
        f"(green), {len(r.clusters)} chair clusters (red)",
        fontsize=10,
    )
    fig.tight_layout()
    out = Path(out)
    tmp = out.with_name(f".{out.name}.tmp{os.getpid()}.png")
    try:
        fig.savefig(tmp, dpi=dpi, metadata=PNG_METADATA)
        os.replace(tmp, out)
    finally:
        plt.close(fig)
        tmp.unlink(missing_ok=True)
    return {"path": str(out), "regions": len(r.regions)}
