"""The one analysis path: a staged, cached analyser over the memory store (no viser).

``hcviz process``, ``evaluate``, ``experiment``, ``export``, the benchmarks and the app all get
their :class:`Analysis` from :meth:`Analyser.analyse`. The stages, each cached by exactly the
inputs it reads (a stage re-runs only when one of them changed):

========================  ===========================================================  ==========
stage                     reads                                                        cache key
========================  ===========================================================  ==========
``selection``             the sweep ids, the sweeps stored with ``params.perception``  ids, store version, perception hash
``observations``          ``store.query`` of the selected sweeps                       ids, store version
``verification``          the stored 3D numbers, ``params.verification``               observations, verification params
``tables``                tabletop candidates, ``params.table_rules``                  observations, table rules
``chairs``                verified chairs, τd, DBSCAN ε and min samples                verification, τd, ε, min
``regions``               tables, chair clusters, τe (and its reading), τp             tables, chairs, reasoning params
``density``               verified people, the observed floor, density params          verification, density params but near_tolerance
``classes``               peaks, regions, ``near_tolerance``                           density, regions, near_tolerance
``score``                 regions, the reference polygons                              regions, reference polygons
========================  ===========================================================  ==========

With ``incremental`` (the default) a stage that re-runs also keeps what its own change left alone
(:mod:`hcviz.reasoning.incremental`, results equal to the full computation): ``tables`` re-tracks
only the tables a rule move touched, ``chairs`` keeps the de-duplication (by τd) and cuts a cached
spanning forest at the new ε, ``regions`` keeps the initial regions and table–chair distances and
re-draws only the regions whose chairs changed.

Beyond the paper, two more caches (not in :data:`STAGES`: they run only when asked for):
``walls`` (the occupancy map's walls, by the tables and the map, for ``reasoning.clip_walls``) and
``usage`` (each region's observed sweeps and people seen, by the regions, the verified people and
``reasoning.unused_min_sweeps``; the unused regions leave the final ones before ``classes``).

The store version is the caller's count of writes to the store (the app bumps it for every
committed sweep); a one-shot caller leaves it at 0. :attr:`Analyser.runs` counts how often each
stage ran (tests check that a slider re-runs only what it should).
"""

from __future__ import annotations

import dataclasses
import threading
import time
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, NotRequired, TypedDict

import numpy as np
from shapely.geometry import Polygon

from hcviz.memory.store import Store
from hcviz.observations import ObservationBatch
from hcviz.params import Params, perception_hash

if TYPE_CHECKING:
    from hcviz.analysis.density import DensityMap, Grid, PeakClasses
    from hcviz.analysis.scoring import RegionScore
    from hcviz.reasoning.algorithm1 import ReasoningResult
    from hcviz.reasoning.chairs import ChairCluster
    from hcviz.reasoning.tables import TrackedTable
    from hcviz.recording.types import OccupancyMap

STAGES = (
    "selection",
    "observations",
    "verification",
    "tables",
    "chairs",
    "regions",
    "density",
    "classes",
    "score",
)


class RegionsSummary(TypedDict):
    """``summary["regions"]``: the regions made, and (with a reference) their score."""

    generated: int
    expanded: int
    reference: NotRequired[int]
    reference_covered: NotRequired[int]
    extra: NotRequired[int]
    mean_iou: NotRequired[float]
    area_precision: NotRequired[float]
    area_recall: NotRequired[float]


class DensitySummary(TypedDict):
    """``summary["density"]``: the people seen and the density peaks by class."""

    person_detections: int
    peaks: int
    within: int
    near: int
    outside: int
    coverage: float


class AnalysisSummary(TypedDict):
    """:attr:`Analysis.summary`: the ``process`` summary.json keys (the app shows the same)."""

    sweeps: int
    counts: dict[str, int]
    regions: RegionsSummary
    density: DensitySummary
    verification: NotRequired[dict[str, int]]
    usage: NotRequired[dict[str, int | str]]


@dataclass
class Analysis:
    """Reasoning and analysis of one window of stored observations."""

    reasoning: ReasoningResult
    density: DensityMap
    peaks: np.ndarray
    peak_classes: PeakClasses
    score: RegionScore | None
    person_detections: int
    sweep_ids: list[int]
    summary: AnalysisSummary
    observations: ObservationBatch = field(default_factory=ObservationBatch.empty, repr=False)
    """The window's observations, rejected detections relabelled ``<kind>_rejected``."""
    reject_codes: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64), repr=False)
    """Per row of ``observations``: the verification's reason code (``hcviz.perception.relabel.REASONS``; 0 kept)."""
    stage_seconds: dict[str, float] = field(default_factory=dict, repr=False)
    """Seconds spent per stage group in the call that made this analysis (``query_s``, ``verify_s``,
    ``reasoning_s``, ``density_s``; a cached stage costs ~0)."""


def density_grid(
    cells: np.ndarray,
    cell_res: float,
    resolution: float,
    bounds: tuple[float, float, float, float] | None = None,
) -> Grid:
    """A density grid covering the observed floor cells (or ``bounds``) with a 1 m margin."""
    from hcviz.analysis.density import Grid

    if bounds is None:
        if len(cells) == 0:
            bounds = (0.0, 0.0, 1.0, 1.0)
        else:
            lo = cells.min(axis=0) * cell_res
            hi = (cells.max(axis=0) + 1) * cell_res
            bounds = (float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1]))
    x0, y0, x1, y1 = bounds
    x0, y0, x1, y1 = x0 - 1.0, y0 - 1.0, x1 + 1.0, y1 + 1.0
    shape = (int(np.ceil((y1 - y0) / resolution)), int(np.ceil((x1 - x0) / resolution)))
    return Grid(origin=(x0, y0), resolution=resolution, shape=shape)


def analysis_summary(
    reasoning: ReasoningResult,
    person_detections: int,
    peaks: np.ndarray,
    classes: PeakClasses,
    score: RegionScore | None,
    sweep_ids: Sequence[int],
) -> AnalysisSummary:
    """The summary of one analysis (the `process` summary.json keys; the app shows the same)."""
    regions = reasoning.regions
    summary: AnalysisSummary = {
        "sweeps": len(sweep_ids),
        "counts": {
            k: (int(v) if isinstance(v, (int, np.integer)) else v) for k, v in dict(reasoning.counts).items()
        },
        "regions": {"generated": len(regions), "expanded": int(sum(1 for r in regions if r.expanded))},
        "density": {
            "person_detections": int(person_detections),
            "peaks": int(len(peaks)),
            "within": int(classes.within),
            "near": int(classes.near),
            "outside": int(classes.outside),
            "coverage": _fraction(classes.within + classes.near, len(peaks)),
        },
    }
    if score is not None:
        summary["regions"].update(
            {
                "reference": int(score.reference),
                "reference_covered": int(score.reference_covered),
                "extra": int(score.extra),
                "mean_iou": float(score.mean_iou),
                "area_precision": float(score.area_precision),
                "area_recall": float(score.area_recall),
            }
        )
    return summary


def _sorted_unique(a: np.ndarray) -> np.ndarray:
    """``np.unique`` of a 1-D int array, at once when it is already sorted and unique."""
    a = a.reshape(-1)
    if len(a) < 2 or bool((a[1:] > a[:-1]).all()):
        return a
    a = np.sort(a)
    out: np.ndarray = a[np.concatenate([[True], a[1:] != a[:-1]])]
    return out


def _fraction(num: float, den: float) -> float:
    return float(num) / float(den) if den else 0.0


class _Cache:
    """One stage's last key and value."""

    __slots__ = ("key", "value")

    def __init__(self) -> None:
        self.key: Any = _UNSET
        self.value: Any = None


_UNSET = object()


class Analyser:
    """Algorithm 1 + density + scoring over a memory store, stage by stage, with caches.

    ``store``: the memory store (``query``, ``coverage``, ``meta``, ``done_sweep_ids``); it may be
    replaced (``analyse(..., store=...)``: the app opens one connection per thread) as long as it
    is the same database. Thread-safe: calls are serialised.
    """

    def __init__(self, store: Store | None = None, *, incremental: bool = True) -> None:
        self.store = store
        self.incremental = incremental
        """Slider moves re-run only what changed inside a stage too (:mod:`hcviz.reasoning.incremental`:
        the same results); False: each stage that runs computes from scratch (the baseline)."""
        from hcviz.reasoning.incremental import RegionBuilder

        self._regions_builder = RegionBuilder()
        self.store_version = 0
        self.runs: Counter[str] = Counter()
        """How often each stage of :data:`STAGES` ran."""
        self._lock = threading.RLock()
        self.occupancy: OccupancyMap | None = None
        """The recording's occupancy map (its walls cut regions under ``reasoning.clip_walls``)."""
        self._c: dict[str, _Cache] = {
            name: _Cache()
            for name in (
                *STAGES,
                "split",
                "stats",
                "persons",
                "walls_base",
                "walls",
                "sweep_cells",
                "usage",
                "table_tracking",
                "dedupe",
            )
        }

    def _stage(self, name: str, key: Any, compute: Any) -> Any:
        c = self._c[name]
        if c.key is _UNSET or c.key != key:
            c.value = compute()
            c.key = key
            if name in STAGES:
                self.runs[name] += 1
        return c.value

    def analyse(
        self,
        params: Params,
        sweep_ids: Sequence[int] | None = None,
        reference: Sequence[Polygon] | None = None,
        *,
        store: Store | None = None,
        store_version: int | None = None,
        occupancy: OccupancyMap | None = None,
    ) -> Analysis:
        """The analysis of the stored observations of ``sweep_ids`` (all when None) made with
        ``params.perception``: sweeps stored with other perception parameters (not yet
        reprocessed) are left out, so that two parameter sets are never mixed. ``reference``:
        polygons to score against (no score when None). ``occupancy``: the recording's map, whose
        walls cut the regions when ``params.reasoning.clip_walls`` (kept for later calls)."""
        with self._lock:
            if store is not None:
                self.store = store
            if store_version is not None:
                self.store_version = int(store_version)
            if occupancy is not None:
                self.occupancy = occupancy
            return self._analyse(params, sweep_ids, reference)

    def _analyse(
        self, params: Params, sweep_ids: Sequence[int] | None, reference: Sequence[Polygon] | None
    ) -> Analysis:
        from hcviz.analysis.density import classify_peaks, density_map, find_peaks, observed_mask_from_cells
        from hcviz.analysis.scoring import score_regions
        from hcviz.analysis.usage import (
            prune_unused,
            seen_matrix,
            usage_evidence,
            walls_from_occupancy,
            walls_without_tables,
        )
        from hcviz.perception.relabel import apply_verification, stats_for_batch, verification_counts
        from hcviz.reasoning.algorithm1 import assemble_result
        from hcviz.reasoning.chairs import cluster_chairs, dedupe_chairs
        from hcviz.reasoning.incremental import ChairClustering, TableTracking
        from hcviz.reasoning.tables import filter_tabletops, track_tables

        store, version = self.store, self.store_version
        if store is None:
            raise ValueError("Analyser.analyse needs a store: pass store= here or to Analyser(store)")
        seconds: dict[str, float] = {}
        t = time.perf_counter()
        # selection: the asked sweeps that are stored with the current perception parameters
        phash = perception_hash(params.perception)
        # the ids as one sorted array, keyed by its bytes (a fleet's year asks for ~10^5 sweeps)
        asked_arr = None if sweep_ids is None else _sorted_unique(np.asarray(sweep_ids, dtype=np.int64))
        asked = None if asked_arr is None else asked_arr.tobytes()

        def select() -> tuple[tuple[int, ...], bytes]:
            done = np.fromiter((int(s) for s in store.done_sweep_ids(phash)), np.int64)
            sel = np.unique(done) if asked_arr is None else asked_arr[np.isin(asked_arr, done)]
            return tuple(sel.tolist()), sel.tobytes()

        ids, ids_key = self._stage("selection", (asked, version, phash), select)
        qkey = (ids_key, version)
        batch: ObservationBatch = self._stage(
            "observations",
            qkey,
            lambda: store.query(None, sweep_ids=list(ids)) if ids else ObservationBatch.empty(),
        )
        seconds["query_s"] = time.perf_counter() - t

        t = time.perf_counter()
        vp = params.verification
        vkey = (qkey, vp)

        def stats() -> np.ndarray:  # read once per batch, only when verification is on
            return stats_for_batch(store, batch) if len(batch) else np.zeros((0, 0))

        def verify() -> tuple[ObservationBatch, np.ndarray, dict[str, int]]:
            if vp.enabled and len(batch):
                vb, codes = apply_verification(batch, self._stage("stats", qkey, stats), vp)
            else:
                vb, codes = batch, np.zeros(len(batch), np.int64)
            return vb, codes, verification_counts(vb)

        verified, codes, v_counts = self._stage("verification", vkey, verify)
        seconds["verify_s"] = time.perf_counter() - t

        t = time.perf_counter()

        def split() -> tuple[ObservationBatch, ObservationBatch, ObservationBatch]:
            kinds = verified.kind.astype(str) if len(verified) else np.zeros(0, str)
            return (
                verified.select(kinds == "tabletop"),
                verified.select(kinds == "chair"),
                verified.select(kinds == "person") if len(verified) else ObservationBatch.empty(),
            )

        # verification relabels only chairs and people: the tabletop rows are the query's
        candidates, raw_chairs, persons = self._stage("split", vkey, split)
        rp = params.reasoning
        tkey = (qkey, params.table_rules)

        def tables() -> tuple[ObservationBatch, list[TrackedTable], list[str]]:
            if self.incremental:  # re-tracks only what the rule move touched
                tracking: TableTracking = self._stage(
                    "table_tracking", qkey, lambda: TableTracking(candidates)
                )
                return tracking.update(params.table_rules)
            warn: list[str] = []
            tops = filter_tabletops(candidates, params.table_rules)
            return tops, track_tables(tops, warnings=warn), warn

        tops, tracked, t_warn = self._stage("tables", tkey, tables)
        dkey_chairs = (vkey, rp.tau_d)
        ckey = (vkey, rp.tau_d, rp.dbscan_eps, rp.dbscan_min_samples)

        def dedupe() -> tuple[ObservationBatch, ChairClustering]:
            kept = dedupe_chairs(raw_chairs, rp.tau_d)
            return kept, ChairClustering(kept)

        def chairs() -> tuple[ObservationBatch, list[ChairCluster], list[str]]:
            warn: list[str] = []
            if self.incremental:  # de-duplication kept across ε moves, clusters from the spanning forest
                kept, clustering = self._stage("dedupe", dkey_chairs, dedupe)
                return kept, clustering.clusters(rp, warn), warn
            kept = dedupe_chairs(raw_chairs, rp.tau_d)
            return kept, cluster_chairs(kept, rp, warnings=warn), warn

        kept, clusters, c_warn = self._stage("chairs", ckey, chairs)
        occ = self.occupancy if rp.clip_walls else None
        base_walls = self._stage("walls_base", id(occ), lambda: walls_from_occupancy(occ))
        walls = self._stage(
            "walls",
            (tkey, id(occ)),
            lambda: (
                walls_without_tables(base_walls, [tb.polygon for tb in tracked], float(occ.resolution))
                if occ is not None
                else None
            ),
        )
        rkey: Any = (tkey, ckey, dataclasses.replace(rp, unused_min_sweeps=0), id(walls))
        reasoning = self._stage(
            "regions",
            rkey,
            lambda: assemble_result(
                tracked,
                clusters,
                kept,
                tops,
                rp,
                n_raw_chairs=len(raw_chairs),
                n_candidates=len(candidates),
                warnings=[*c_warn, *t_warn],
                walls=walls,
                builder=self._regions_builder if self.incremental else None,
            ),
        )
        seconds["reasoning_s"] = time.perf_counter() - t

        t = time.perf_counter()
        dp = params.density
        dkey = (vkey, dataclasses.replace(dp, near_tolerance=0.0))

        def density() -> tuple[Any, np.ndarray]:
            cells, cell_res = (
                store.coverage(sweep_ids=list(ids)) if ids else (np.zeros((0, 2), np.int32), 0.1)
            )
            grid = density_grid(cells, cell_res, dp.resolution)
            observed = observed_mask_from_cells(cells, cell_res, grid)
            dmap = density_map(persons.xyz[:, :2], grid, observed, dp)
            return dmap, find_peaks(dmap, dp)

        dmap, peaks = self._stage("density", dkey, density)
        seconds["density_s"] = time.perf_counter() - t
        usage = None
        if rp.unused_min_sweeps > 0:
            pp = params.profiles
            ukey = (rkey, vkey, rp.unused_min_sweeps, pp.presence_margin, pp.min_observed_fraction)
            seen = self._stage(
                "sweep_cells", qkey, lambda: seen_matrix(ids, lambda s: store.coverage(sweep_ids=[s])[0])
            )

            usage = self._stage(
                "usage",
                ukey,
                lambda: usage_evidence(
                    reasoning.regions,
                    ids,
                    seen,
                    store.coverage_res,
                    persons.xyz[:, :2] if len(persons) else np.zeros((0, 2)),
                    rp.unused_min_sweeps,
                    pp.presence_margin,
                    pp.min_observed_fraction,
                ),
            )
            reasoning = prune_unused(reasoning, usage)
            rkey = (rkey, ukey)
        polys = [r.polygon for r in reasoning.regions]
        classes = self._stage(
            "classes",
            (dkey, rkey, dp.near_tolerance),
            lambda: classify_peaks(peaks, polys, dp.near_tolerance),
        )
        ref = None if reference is None else list(reference)
        skey = (rkey, None if ref is None else tuple(p.wkb for p in ref))
        score = self._stage("score", skey, lambda: None if ref is None else score_regions(polys, ref))
        used = list(ids)
        summary = analysis_summary(reasoning, len(persons), peaks, classes, score, used)
        summary["verification"] = dict(v_counts)
        if usage is not None:
            summary["usage"] = usage.summary()
        return Analysis(
            reasoning,
            dmap,
            peaks,
            classes,
            score,
            len(persons),
            used,
            summary,
            observations=verified,
            reject_codes=codes,
            stage_seconds=seconds,
        )
