"""`hcviz evaluate`: perception, regions and density scored against the simulator's ground truth.

The truth file is read here only; perception never sees it.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from scipy.optimize import linear_sum_assignment
from shapely.geometry import Polygon

from hcviz.analysis.truth_references import load_truth as load_truth
from hcviz.analysis.truth_references import truth_path, truth_references
from hcviz.errors import HcvizError
from hcviz.params import Params

if TYPE_CHECKING:
    from hcviz.workflows.process import RunResult

MATCH_DISTANCE = 0.5
"""A detection matches a true chair or person within this distance (m), as the issue asks."""
VISIBLE_FRACTION = 0.005
"""A truth object is 'visible' in a sweep when its pixels, summed over the sweep's frames, reach this
fraction of one frame, and it stands within the perception's maximum range of the robot."""


def _per_sweep(truth: dict[str, Any], key: str) -> dict[int, Any]:
    value = truth.get(key) or {}
    if isinstance(value, dict):
        return {int(k): v for k, v in value.items()}
    sweeps = truth.get("sweeps", [])
    return {int(s["sweep_id"]): v for s, v in zip(sweeps, value)}


def region_label_scores(analysis: Any, kinds: list[str | None], profiles: Any = None) -> dict[str, Any]:
    """``labels`` of ``hcviz evaluate --json``: each generated region that covers a reference region
    (the one-to-one matching of the region scores) against that reference's true ``kind`` (the
    truth's, or the ``kind`` of each feature of ``--reference``); ``profiles``: the regions'
    occupancy profiles, their use over time weighed as ``process`` weighs it."""
    from hcviz.analysis.labels import label_regions, label_scores, matched_label_scores
    from hcviz.analysis.objects import objects_by_region, office_objects
    from hcviz.analysis.occupancy import occupancy_evidence

    regions = analysis.reasoning.regions
    score = analysis.score
    if score is None or not kinds:
        return label_scores([])
    labels = label_regions(
        analysis.reasoning,
        objects_by_region(office_objects(analysis.observations), regions),
        occupancy=occupancy_evidence(profiles),
    )
    return matched_label_scores(labels, regions, score.matches, kinds)


def truth_reference_polygons(truth: dict[str, Any], source: str = "truth") -> list[Polygon]:
    """The polygons of the truth's reference regions (those the app offers too); errors name ``source``."""
    return [r.polygon for r in truth_references(truth, source)]


def match_points(a: np.ndarray, b: np.ndarray, max_distance: float) -> list[tuple[int, int, float]]:
    """One-to-one matches of (N,2) ``a`` to (M,2) ``b`` no farther than ``max_distance``."""
    if len(a) == 0 or len(b) == 0:
        return []
    d = np.linalg.norm(a[:, None, :] - b[None, :, :], axis=-1)
    cost = np.where(d <= max_distance, d, 1e6)
    rows, cols = linear_sum_assignment(cost)
    return [(int(r), int(c), float(d[r, c])) for r, c in zip(rows, cols) if d[r, c] <= max_distance]


def sweep_precision_recall(
    found: np.ndarray, truth: np.ndarray, one_to_one: bool = True
) -> tuple[float | None, float | None]:
    """(precision, recall) of one sweep's detections (N, 2) against its visible truth objects (M, 2).

    Recall: truth objects matched one-to-one within MATCH_DISTANCE. Precision: with ``one_to_one``
    (chairs, which perception de-duplicates by τd) the same matches over the detections; without it
    (people, each detection of whom feeds the density map) the detections within MATCH_DISTANCE of
    any visible truth object, so that a person seen in several frames is not counted as false.
    None where there is nothing to divide by.
    """
    m = len(match_points(found, truth, MATCH_DISTANCE))
    recall = m / len(truth) if len(truth) else None
    if not len(found):
        return None, recall
    if one_to_one:
        return m / len(found), recall
    if not len(truth):
        return 0.0, recall
    near = np.linalg.norm(found[:, None, :] - truth[None, :, :], axis=2).min(axis=1) <= MATCH_DISTANCE
    return float(near.sum()) / len(found), recall


def _table_matches(tracked: Sequence[Polygon], truth_polys: Sequence[Polygon]) -> list[tuple[int, int]]:
    """Tracked tables matched one-to-one to true polygons (IoU, or a centroid inside the other)."""
    if not tracked or not truth_polys:
        return []
    score = np.zeros((len(tracked), len(truth_polys)))
    for i, g in enumerate(tracked):
        for j, t in enumerate(truth_polys):
            if not g.intersects(t):
                continue
            iou = g.intersection(t).area / max(g.union(t).area, 1e-12)
            inside = t.contains(g.centroid) or g.contains(t.centroid)
            score[i, j] = max(iou, 0.25 if inside else 0.0)
    rows, cols = linear_sum_assignment(-score)
    return [(int(r), int(c)) for r, c in zip(rows, cols) if score[r, c] > 0.1]


def perception_scores(
    analysis: Any, truth: dict[str, Any], sweep_ids: Sequence[int], params: Params
) -> dict[str, Any]:
    """The perception part of `hcviz evaluate` (the detections are the analysis' verified
    observations)."""
    from hcviz.reasoning import dedupe_chairs

    reasoning = analysis.reasoning
    tables = truth.get("tables", [])
    surfaces = truth.get("surfaces", [])
    true_polys = [Polygon(t["polygon"]) for t in tables]
    surf_polys = [Polygon(s["polygon"]) for s in surfaces]
    tracked = [t.polygon for t in reasoning.tables]
    matches = _table_matches(tracked, true_polys + surf_polys)
    matched_tables = sum(1 for _, j in matches if j < len(true_polys))
    matched_surfaces = sum(1 for _, j in matches if j >= len(true_polys))

    chairs_per_sweep = _per_sweep(truth, "chairs_per_sweep")
    people_per_sweep = _per_sweep(truth, "people_per_sweep")
    visibility = _per_sweep(truth, "visibility")
    min_pixels = VISIBLE_FRACTION * truth.get("width", 640) * truth.get("height", 480)
    robot = {int(s["sweep_id"]): s.get("robot_true_pose") for s in truth.get("sweeps", [])}
    max_range = params.perception.max_range

    # Chair clusters against the true chairs (any true pose in the window counts).
    true_chair_ids = sorted({c["id"] for s in sweep_ids for c in chairs_per_sweep.get(int(s), [])})
    clusters = np.array([c.centroid for c in reasoning.clusters], dtype=float).reshape(-1, 2)
    if len(clusters) and true_chair_ids:
        pos: dict[str, list[tuple[float, float]]] = {cid: [] for cid in true_chair_ids}
        for s in sweep_ids:
            for c in chairs_per_sweep.get(int(s), []):
                pos[c["id"]].append((c["x"], c["y"]))
        d = np.full((len(clusters), len(true_chair_ids)), 1e6)
        for j, cid in enumerate(true_chair_ids):
            p = np.asarray(pos[cid])
            d[:, j] = np.min(np.linalg.norm(clusters[:, None, :] - p[None], axis=-1), axis=1)
        rows, cols = linear_sum_assignment(np.where(d <= params.reasoning.dbscan_eps, d, 1e6))
        matched_chairs = int(sum(d[r, c] <= params.reasoning.dbscan_eps for r, c in zip(rows, cols)))
    else:
        matched_chairs = 0

    batch = analysis.observations
    chairs = dedupe_chairs(batch.select(batch.kind == "chair"), params.reasoning.tau_d)
    persons = batch.select(batch.kind == "person")
    pr: dict[str, dict[str, list[float]]] = {"chair": {"p": [], "r": []}, "person": {"p": [], "r": []}}
    for s in sweep_ids:
        vis = visibility.get(int(s), {})
        for kind, det, truth_list, vis_key in (
            ("chair", chairs, chairs_per_sweep.get(int(s), []), "chairs"),
            ("person", persons, people_per_sweep.get(int(s), []), "people"),
        ):
            seen = vis.get(vis_key, {})
            pose = robot.get(int(s))
            visible = [
                o
                for o in truth_list
                if seen.get(o["id"], 0) >= min_pixels
                and not (kind == "chair" and o.get("occupied_by"))
                and (pose is None or np.hypot(o["x"] - pose[0], o["y"] - pose[1]) <= max_range)
            ]
            mask = det.sweep_id == int(s)
            found = det.xyz[mask][:, :2]
            tv = np.array([[o["x"], o["y"]] for o in visible], dtype=float).reshape(-1, 2)
            precision, recall = sweep_precision_recall(found, tv, one_to_one=kind == "chair")
            if precision is not None:
                pr[kind]["p"].append(precision)
            if recall is not None:
                pr[kind]["r"].append(recall)

    def mean(v: list[float]) -> float | None:
        return float(np.mean(v)) if v else None

    return {
        "tables": {
            "true": len(tables),
            "used": sum(1 for t in tables if t.get("used", True)),
            "detected": len(tracked),
            "matched": matched_tables,
            "surfaces_detected": matched_surfaces,
            "false": len(tracked) - matched_tables - matched_surfaces,
        },
        "chairs": {
            "true": len(true_chair_ids),
            "detections": int(reasoning.counts.get("chair_detections", len(chairs))),
            "clusters": len(reasoning.clusters),
            "matched": matched_chairs,
            "per_sweep_precision": mean(pr["chair"]["p"]),
            "per_sweep_recall": mean(pr["chair"]["r"]),
        },
        "people": {
            "detections": len(persons),
            "per_sweep_precision": mean(pr["person"]["p"]),
            "per_sweep_recall": mean(pr["person"]["r"]),
        },
    }


@dataclass
class Evaluation:
    """One :func:`evaluate_recording`: the printed numbers and the run they score."""

    numbers: dict[str, Any]
    """What `hcviz evaluate --json` prints."""
    run: RunResult


def evaluate_recording(
    recording: Path,
    params: Params,
    *,
    window: str | None = None,
    sweeps: int | None = None,
    reference: Path | None = None,
    truth: Path | None = None,
    progress: bool = True,
    topics: str | None = None,
    store: Any = None,
) -> Evaluation:
    """:func:`hcviz.workflows.process.run_selection` scored against the truth (and ``reference``, else the
    truth's reference regions): ``numbers`` is everything `hcviz evaluate --json` prints (DESIGN §4
    keys and more), ``run`` the run they score (its analysis, for figures). ``store``: the memory
    to use (left open), default the SQLite store beside the recording."""
    from hcviz.analysis.geojson import read_region_features
    from hcviz.workflows.process import run_selection
    from hcviz.workflows.sweeps import select_sweeps

    recording = Path(recording)
    select_sweeps([], window=window, sweeps=sweeps)  # the options, before anything is read
    ref_polys: list[Polygon] | None = None
    ref_kinds: list[str | None] = []
    if reference is not None:  # checked before any work; repairs are noted on stderr
        notes: list[str] = []
        feats = read_region_features(reference, notes=notes)
        ref_polys, ref_kinds = [f.polygon for f in feats], [f.kind for f in feats]
        for text in notes:
            print(f"hcviz: warning: {text}", file=sys.stderr)
    truth_file = Path(truth) if truth is not None else truth_path(recording)
    truth_data = load_truth(truth_file, complete=True)
    if truth_data.get("complete") is False:
        raise HcvizError(
            f"{truth_file}: the truth of a simulation still running (only its reference regions so far); "
            "evaluate when it has finished"
        )
    if ref_polys is None:
        ref_polys = truth_reference_polygons(truth_data, str(truth_file))
    run = run_selection(
        recording,
        params,
        window=window,
        sweeps=sweeps,
        reference=ref_polys,
        progress=progress,
        topics=topics,
        profiles=True,
        store=store,
    )
    ids, report, analysis = run.sweep_ids, run.report, run.analysis
    perception = perception_scores(analysis, truth_data, analysis.sweep_ids, params)
    kinds = (
        [r.kind for r in truth_references(truth_data, str(truth_file))] if reference is None else ref_kinds
    )
    labels = region_label_scores(analysis, kinds, run.profiles)
    s = analysis.summary
    extras = _explain_extras(analysis, truth_data)
    numbers = {
        "recording": str(recording),
        "sweeps": {
            "selected": len(ids),
            "ids": ids,
            "processed": report.processed,
            "cached": report.skipped,
            "unreadable": report.unreadable,
            "lost_chunks": len(report.lost),
        },
        "error": report.error,
        "damage": report.damage_line() or None,
        "detector": report.detector.to_dict() if getattr(report, "detector", None) is not None else None,
        "perception": perception,
        "labels": labels,
        "reasoning": s["counts"],
        "regions": {
            "generated": s["regions"]["generated"],
            "expanded": s["regions"]["expanded"],
            "reference": s["regions"].get("reference", len(ref_polys)),
            "reference_covered": s["regions"].get("reference_covered", 0),
            "extra": s["regions"].get("extra", s["regions"]["generated"]),
            "mean_iou": s["regions"].get("mean_iou", 0.0),
            "area_precision": s["regions"].get("area_precision"),
            "area_recall": s["regions"].get("area_recall"),
            **extras,
        },
        "density": s["density"],
        "profiles": profile_scores(run.profiles, analysis.score, ref_polys, truth_data),
        **({"usage": s["usage"]} if "usage" in s else {}),
    }
    return Evaluation(numbers, run)


def true_occupancy(truth: dict[str, Any], polygons: Sequence[Polygon]) -> tuple[np.ndarray, np.ndarray]:
    """(times (S,), present (S, R)): at every sweep of the truth file (seen by the robot or not),
    whether a true person stood inside each polygon (``people_per_sweep``, at the sweep's scene time)."""
    from hcviz.analysis.profiles import true_presence

    people = _per_sweep(truth, "people_per_sweep")
    sweeps = sorted(truth.get("sweeps", []), key=lambda s: float(s.get("scene_t", s["start_t"])))
    times = np.array([float(s.get("scene_t", s["start_t"])) for s in sweeps], dtype=np.float64)
    xy = [
        np.array([[p["x"], p["y"]] for p in people.get(int(s["sweep_id"]), [])], dtype=np.float64)
        for s in sweeps
    ]
    return times, true_presence(list(polygons), xy)


def profile_scores(
    profiles: Any, score: Any, references: Sequence[Polygon], truth: dict[str, Any]
) -> dict[str, Any]:
    """Each matched region's occupancy profile against its reference region's true occupancy
    (:func:`true_occupancy`, binned by weekday and hour): mean absolute error of the observed
    presence and of the periodic model over the bins the robot observed (pooled over the regions),
    and of the model over every bin of the truth."""
    from hcviz.analysis.profiles import profile_error

    out: dict[str, Any] = {"regions_compared": 0, "mae_observed": None, "mae_model_observed": None}
    out["mae_model_all"] = None
    if profiles is None or score is None or not score.matches:
        out["per_region"] = []
        return out
    times, present = true_occupancy(truth, references)
    ref_ids = [r.get("id", str(i)) for i, r in enumerate(truth.get("reference_regions", []))]
    per: list[dict[str, Any]] = []
    pooled: dict[str, list[float]] = {"mae_observed": [], "mae_model_observed": [], "mae_model_all": []}
    bins = {
        "mae_observed": "observed_bins",
        "mae_model_observed": "observed_bins",
        "mae_model_all": "truth_bins",
    }
    for g, r, iou in score.matches:
        prof = profiles.regions[g]
        err = profile_error(prof, times, present[:, r])
        maes: dict[str, float | None] = {
            "mae_observed": err["mae_observed"],
            "mae_model_observed": err["mae_model_observed"],
            "mae_model_all": err["mae_model_all"],
        }
        counts = {"observed_bins": err["observed_bins"], "truth_bins": err["truth_bins"]}
        per.append(
            {
                "region_id": prof.region_id,
                "reference": ref_ids[r] if r < len(ref_ids) and len(ref_ids) == len(references) else r,
                "iou": round(float(iou), 4),
                **counts,
                **{k: None if v is None else round(v, 4) for k, v in maes.items()},
            }
        )
        for key in pooled:
            value = maes[key]
            if value is not None:
                pooled[key] += [value] * counts[bins[key]]
    out["regions_compared"] = len(per)
    for key, values in pooled.items():
        out[key] = round(float(np.mean(values)), 4) if values else None
    out["per_region"] = per
    return out


def _explain_extras(analysis: Any, truth: dict[str, Any]) -> dict[str, Any]:
    """Where the extra regions are: at an unused table or a table-height flat surface (explained:
    the method cannot know nobody uses them) or elsewhere (unexplained)."""
    if analysis.score is None:
        return {}
    explain = [(t["id"], Polygon(t["polygon"])) for t in truth.get("tables", []) if not t.get("used", True)]
    explain += [(x["id"], Polygon(x["polygon"])) for x in truth.get("surfaces", [])]
    at: list[str] = []
    unexplained = 0
    for i in analysis.score.extra_ids:
        region = analysis.reasoning.regions[i].polygon
        hits = [name for name, poly in explain if region.intersects(poly)]
        if hits:
            at.extend(hits)
        else:
            unexplained += 1
    return {"extra_at": sorted(set(at)), "extra_unexplained": unexplained}


def format_evaluation(result: dict[str, Any]) -> str:
    """A short human-readable rendering of an evaluation."""
    p, r, d = result["perception"], result["regions"], result["density"]
    lines = [
        f"sweeps: {result['sweeps']['selected']}",
        f"tables: {p['tables']['detected']} detected, {p['tables']['matched']} of {p['tables']['true']} true matched"
        f" (+{p['tables']['surfaces_detected']} flat surfaces, {p['tables']['false']} false)",
        f"chairs: {p['chairs']['detections']} detections → {p['chairs']['clusters']} clusters,"
        f" {p['chairs']['matched']} of {p['chairs']['true']} true chairs",
        f"regions: {r['generated']} ({r['expanded']} expanded) vs {r['reference']} reference:"
        f" {r['reference_covered']} covered, {r['extra']} extra, mean IoU {r['mean_iou']:.2f}",
        f"density: {d['person_detections']} person detections, {d['peaks']} peaks:"
        f" {d['within']} within, {d['near']} near, {d['outside']} outside",
    ]
    if result.get("error"):
        lines.append(f"warning: {result['error']}")
    return "\n".join(lines)
