"""Scoring generated regions against reference (manual) regions."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import shapely
from scipy.optimize import linear_sum_assignment
from shapely.geometry import Polygon

DEFAULT_MIN_IOU = 0.1
"""A generated and a reference region are a match only with at least this IoU."""


@dataclass(frozen=True)
class RegionScore:
    """Generated regions against reference regions.

    ``matches`` are one-to-one (generated index, reference index, IoU). ``reference_covered``
    counts matched reference regions, ``extra`` unmatched generated ones. The area scores follow
    ipa_room_segmentation's evaluation (Bormann et al., ICRA 2016): with O[g, r] = area(g ∩ r),

    * ``area_precision`` = Σ_g max_r O[g, r] / Σ_g area(g)   (their pixel-pooled "macro" precision)
    * ``area_recall``    = Σ_r max_g O[g, r] / Σ_r area(r)
    * ``area_precision_mean`` = mean_g max_r O[g, r] / area(g)   (their per-segment "micro" average)
    * ``area_recall_mean``    = mean_r max_g O[g, r] / area(r)
    """

    generated: int
    reference: int
    reference_covered: int
    extra: int
    matches: list[tuple[int, int, float]]
    mean_iou: float
    area_precision: float
    area_recall: float
    covered_ids: list[int] = field(default_factory=list)
    """Indices of the covered reference regions."""
    extra_ids: list[int] = field(default_factory=list)
    """Indices of the unmatched generated regions."""
    area_precision_mean: float = 0.0
    area_recall_mean: float = 0.0
    iou: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)), repr=False)
    """The full (generated × reference) IoU matrix."""

    def to_dict(self) -> dict[str, object]:
        return {
            "generated": self.generated,
            "reference": self.reference,
            "reference_covered": self.reference_covered,
            "extra": self.extra,
            "mean_iou": self.mean_iou,
            "area_precision": self.area_precision,
            "area_recall": self.area_recall,
            "area_precision_mean": self.area_precision_mean,
            "area_recall_mean": self.area_recall_mean,
            "matches": [list(m) for m in self.matches],
            "covered_ids": self.covered_ids,
            "extra_ids": self.extra_ids,
        }


def overlap_matrix(generated: list[Polygon], reference: list[Polygon]) -> np.ndarray:
    """O[g, r] = area(generated[g] ∩ reference[r])."""
    if not generated or not reference:
        return np.zeros((len(generated), len(reference)))
    g = np.array(generated, dtype=object)[:, None]
    r = np.array(reference, dtype=object)[None, :]
    return shapely.area(shapely.intersection(g, r))


def score_regions(
    generated: list[Polygon], reference: list[Polygon], min_iou: float = DEFAULT_MIN_IOU
) -> RegionScore:
    """Match generated to reference regions one-to-one and score them.

    The matching maximises the total IoU (``scipy.optimize.linear_sum_assignment`` on −IoU); an
    assigned pair counts only when its IoU ≥ ``min_iou`` (default 0.1, and always > 0). A reference
    region in a counted pair is *covered*; a generated region in none is *extra*. ``mean_iou`` is
    the mean over the counted pairs (0 without any). See :class:`RegionScore` for the area scores.
    """
    ng, nr = len(generated), len(reference)
    inter = overlap_matrix(list(generated), list(reference))
    ga = np.array([p.area for p in generated], dtype=np.float64)
    ra = np.array([p.area for p in reference], dtype=np.float64)
    union = ga[:, None] + ra[None, :] - inter
    with np.errstate(invalid="ignore", divide="ignore"):
        iou = np.where(union > 0, inter / union, 0.0)
    matches: list[tuple[int, int, float]] = []
    if ng and nr:
        rows, cols = linear_sum_assignment(-iou)
        for g, r in zip(rows.tolist(), cols.tolist()):
            if iou[g, r] > 0 and iou[g, r] >= min_iou:
                matches.append((g, r, float(iou[g, r])))
    matched_g = {m[0] for m in matches}
    covered = sorted(m[1] for m in matches)
    extra = [g for g in range(ng) if g not in matched_g]
    best_g = inter.max(axis=1) if nr else np.zeros(ng)
    best_r = inter.max(axis=0) if ng else np.zeros(nr)
    with np.errstate(invalid="ignore", divide="ignore"):
        prec = float(best_g.sum() / ga.sum()) if ng and ga.sum() > 0 else 0.0
        rec = float(best_r.sum() / ra.sum()) if nr and ra.sum() > 0 else 0.0
        prec_mean = float(np.mean(np.where(ga > 0, best_g / ga, 0.0))) if ng else 0.0
        rec_mean = float(np.mean(np.where(ra > 0, best_r / ra, 0.0))) if nr else 0.0
    return RegionScore(
        generated=ng,
        reference=nr,
        reference_covered=len(covered),
        extra=len(extra),
        matches=matches,
        mean_iou=float(np.mean([m[2] for m in matches])) if matches else 0.0,
        area_precision=prec,
        area_recall=rec,
        covered_ids=covered,
        extra_ids=extra,
        area_precision_mean=prec_mean,
        area_recall_mean=rec_mean,
        iou=iou,
    )
