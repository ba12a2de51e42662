"""Beyond the paper: the walls of the occupancy map that cut regions, and the usage evidence that
prunes regions nobody uses (observed in many sweeps, no person ever seen, no chair cluster)."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING

import numpy as np
import shapely
from shapely.geometry import Polygon
from shapely.geometry.base import BaseGeometry

if TYPE_CHECKING:
    from hcviz.reasoning import ReasoningResult, Region
    from hcviz.recording.types import OccupancyMap

WALL_MIN_AREA = 2.0
"""An occupied blob of the map (tables taken out) of at least this area (m²) is a wall: the walls
of a floor are connected and large; a cabinet, a safebox or what is left of a table are not."""


def walls_from_occupancy(
    occupancy: OccupancyMap | None, tables: Sequence[Polygon] = (), min_area: float = WALL_MIN_AREA
) -> BaseGeometry | None:
    """The walls of an occupancy map (``data``, ``resolution``, ``origin_xy``; row 0 at the origin's
    y) as one shapely geometry: the occupied cells (≥ 50) less those within a cell of ``tables``,
    in 8-connected blobs of at least ``min_area``. None for no map."""
    from scipy import ndimage

    if occupancy is None:
        return None
    data = np.asarray(occupancy.data)
    res = float(occupancy.resolution)
    ox, oy = (float(v) for v in occupancy.origin_xy)
    occupied = data >= 50
    for t in tables:  # each table's cells, from its bounding box only
        if t is None or t.is_empty:
            continue
        grown = t.buffer(1.5 * res)
        x0, y0, x1, y1 = grown.bounds
        c0, c1 = max(0, int((x0 - ox) / res)), min(data.shape[1], int((x1 - ox) / res) + 1)
        r0, r1 = max(0, int((y0 - oy) / res)), min(data.shape[0], int((y1 - oy) / res) + 1)
        if c0 >= c1 or r0 >= r1:
            continue
        rr, cc = np.mgrid[r0:r1, c0:c1]
        under = shapely.contains_xy(grown, ox + (cc + 0.5) * res, oy + (rr + 0.5) * res)
        occupied[rr[under], cc[under]] = False
    blobs, n = ndimage.label(occupied, structure=np.ones((3, 3), bool))
    if n == 0:
        return Polygon()
    size = np.bincount(blobs.ravel(), minlength=n + 1) * res * res
    keep = size >= min_area
    keep[0] = False
    wall = keep[blobs]
    boxes = []
    for r in np.flatnonzero(wall.any(axis=1)):  # one box per run of wall cells in a row
        row = np.concatenate([[False], wall[r], [False]])
        edges = np.flatnonzero(row[1:] != row[:-1])
        for c0, c1 in zip(edges[::2], edges[1::2]):
            boxes.append((ox + c0 * res, oy + r * res, ox + c1 * res, oy + (r + 1) * res))
    if not boxes:
        return Polygon()
    b = np.array(boxes)
    return shapely.coverage_union_all(shapely.box(b[:, 0], b[:, 1], b[:, 2], b[:, 3]))  # boxes tile: fast


def walls_without_tables(
    walls: BaseGeometry | None, tables: Sequence[Polygon], resolution: float, min_area: float = WALL_MIN_AREA
) -> BaseGeometry | None:
    """``walls`` (:func:`walls_from_occupancy` of the map alone, computed once) less the tracked
    ``tables`` grown by 1.5 cells (a desk against a wall is one blob with it), and less the pieces
    left under ``min_area``: what :func:`walls_from_occupancy` with the tables gives, without
    labelling the map again for every change of the table rules."""
    if walls is None or walls.is_empty or not tables:
        return walls
    grown = shapely.union_all(
        [t.buffer(1.5 * resolution) for t in tables if t is not None and not t.is_empty]
    )
    rest = walls.difference(grown)
    parts = [g for g in getattr(rest, "geoms", [rest]) if g.area >= min_area]
    return shapely.union_all(parts) if parts else Polygon()


@dataclasses.dataclass(frozen=True)
class Usage:
    """Usage evidence of the regions of one analysis."""

    observed_sweeps: dict[int, int]
    """Region id → sweeps that observed its area."""
    people_seen: dict[int, int]
    """Region id → person detections in it."""
    min_sweeps: int
    sweeps: int
    """Sweeps weighed."""
    unused: tuple[int, ...]
    note: str
    """Why nothing (or what) was pruned, for the app and the summary."""

    def summary(self) -> dict[str, int | str]:
        return {
            "min_sweeps": self.min_sweeps,
            "sweeps": self.sweeps,
            "unused": len(self.unused),
            "note": self.note,
        }


def seen_matrix(
    sweep_ids: Sequence[int], cells_of_sweep: Callable[[int], np.ndarray]
) -> tuple[np.ndarray, np.ndarray]:
    """(sorted cell keys K, (K, S) bool: cell k observed by sweep s) of the sweeps' observed floor."""
    from hcviz.analysis.profiles import cell_keys

    per = [cell_keys(cells_of_sweep(int(s))) for s in sweep_ids]
    cells = np.unique(np.concatenate(per)) if per else np.zeros(0, np.int64)
    seen = np.zeros((len(cells), len(per)), bool)
    for i, k in enumerate(per):
        seen[np.searchsorted(cells, k), i] = True
    return cells, seen


def usage_evidence(
    regions: Sequence[Region],
    sweep_ids: Sequence[int],
    seen: tuple[np.ndarray, np.ndarray],
    coverage_res: float,
    person_xy: np.ndarray,
    min_sweeps: int,
    presence_margin: float,
    min_observed_fraction: float,
) -> Usage:
    """Which of ``regions`` (``id``, ``polygon``, ``chair_clusters``) are unused: observed (at
    least ``min_observed_fraction`` of the cells of the region grown by ``presence_margin`` in the
    sweep's observed floor; ``seen`` is :func:`seen_matrix` of ``sweep_ids``) in at least ``min_sweeps`` sweeps, with no
    person detection (``person_xy``) in the grown region and no chair cluster."""
    from hcviz.analysis.profiles import region_cells

    grown = [r.polygon.buffer(presence_margin) if presence_margin > 0 else r.polygon for r in regions]
    keys = [region_cells(g, coverage_res) for g in grown]
    cells, matrix = seen
    observed = np.zeros(len(regions), np.int64)
    for j, k in enumerate(keys):
        if len(k) == 0 or len(cells) == 0:
            continue
        at = np.minimum(np.searchsorted(cells, k), len(cells) - 1)
        hit = matrix[at] & (cells[at] == k)[:, None]  # (cells of the region, sweeps)
        observed[j] = int((hit.mean(axis=0) >= min_observed_fraction).sum())
    people = np.zeros(len(regions), np.int64)
    if len(person_xy):
        for j, g in enumerate(grown):
            people[j] = int(shapely.contains_xy(g, person_xy[:, 0], person_xy[:, 1]).sum())
    unused = tuple(
        int(r.id)
        for j, r in enumerate(regions)
        if observed[j] >= min_sweeps and people[j] == 0 and not r.chair_clusters
    )
    best = int(observed.max()) if len(observed) else 0
    if unused:
        note = (
            f"{len(unused)} region(s) observed in ≥ {min_sweeps} sweeps with no person and no chair: left out"
        )
    elif len(sweep_ids) < min_sweeps:
        note = f"too little evidence: {len(sweep_ids)} sweeps selected, {min_sweeps} needed: nothing pruned"
    elif best < min_sweeps:
        note = (
            f"too little evidence: no region observed in {min_sweeps} sweeps (at most {best}): nothing pruned"
        )
    else:
        note = "every region observed often enough has a person or a chair cluster: nothing pruned"
    return Usage(
        observed_sweeps={int(r.id): int(observed[j]) for j, r in enumerate(regions)},
        people_seen={int(r.id): int(people[j]) for j, r in enumerate(regions)},
        min_sweeps=int(min_sweeps),
        sweeps=len(sweep_ids),
        unused=unused,
        note=note,
    )


def prune_unused(reasoning: ReasoningResult, usage: Usage) -> ReasoningResult:
    """``reasoning`` with the unused regions moved from ``regions`` to ``unused_regions`` and the
    evidence in ``usage``; ``counts["regions"]`` the final ones, ``counts["unused_regions"]`` the rest."""
    gone = set(usage.unused)
    kept = [r for r in reasoning.regions if r.id not in gone]
    dropped = [r for r in reasoning.regions if r.id in gone]
    ev = {rid: (usage.observed_sweeps[rid], usage.people_seen[rid]) for rid in usage.observed_sweeps}
    counts = {**reasoning.counts, "regions": len(kept), "unused_regions": len(dropped)}
    counts["expanded_regions"] = sum(r.expanded for r in kept)
    return dataclasses.replace(reasoning, regions=kept, unused_regions=dropped, usage=ev, counts=counts)
