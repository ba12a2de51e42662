"""The office objects a COCO model saw (:data:`hcviz.perception.detector.onnx.OFFICE_KINDS`), as
object instances, and the region each falls in.

Every sweep that sees a monitor stores one observation of it; the instances are the observations
of one kind grouped by DBSCAN over their map xy (``eps`` 0.5 m, one observation enough). Not used
by the paper's method: written to the GeoJSON (each region's ``objects`` and ``object_counts``) so
that a region can be told apart by what is on its table.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from hcviz.observations import ObservationBatch

if TYPE_CHECKING:
    from hcviz.reasoning import Region

INSTANCE_EPS = 0.5
"""Observations of one kind closer than this (m, map xy) are one object."""


@dataclass(frozen=True)
class OfficeObject:
    """One office object: its kind, where it is, how often and how surely it was seen."""

    kind: str
    x: float
    y: float
    z: float
    observations: int
    score: float
    """The best detection score."""

    def to_dict(self) -> dict[str, object]:
        return {
            "kind": self.kind,
            "x": round(self.x, 3),
            "y": round(self.y, 3),
            "z": round(self.z, 3),
            "observations": self.observations,
            "score": round(self.score, 3),
        }


def office_objects(batch: ObservationBatch, eps: float = INSTANCE_EPS) -> list[OfficeObject]:
    """The object instances of the office-object observations of ``batch`` (other kinds ignored)."""
    from sklearn.cluster import DBSCAN

    from hcviz.perception.detector.onnx import OFFICE_KINDS

    if not len(batch):
        return []
    kinds = batch.kind.astype(str)
    out: list[OfficeObject] = []
    for kind in sorted(set(kinds) & OFFICE_KINDS):
        idx = np.flatnonzero(kinds == kind)
        xyz = np.asarray(batch.xyz[idx], np.float64)
        labels = DBSCAN(eps=eps, min_samples=1).fit(xyz[:, :2]).labels_
        for lab in np.unique(labels):
            members = labels == lab
            c = xyz[members].mean(axis=0)
            score = float(np.max(batch.score[idx][members]))
            out.append(OfficeObject(kind, float(c[0]), float(c[1]), float(c[2]), int(members.sum()), score))
    return out


def objects_by_region(
    objects: Sequence[OfficeObject], regions: Sequence[Region]
) -> dict[str, list[OfficeObject]]:
    """Region id → the objects inside its polygon (``""``: those in no region). An object in two
    overlapping regions is listed in both."""
    from shapely.geometry import Point

    out: dict[str, list[OfficeObject]] = {str(r.id): [] for r in regions}
    out[""] = []
    for o in objects:
        inside = [str(r.id) for r in regions if r.polygon.covers(Point(o.x, o.y))]
        for rid in inside or [""]:
            out[rid].append(o)
    return out


def region_object_properties(objects: Sequence[OfficeObject]) -> dict[str, object]:
    """A region's GeoJSON properties of its objects: ``objects`` and ``object_counts``."""
    return {
        "objects": [o.to_dict() for o in objects],
        "object_counts": dict(sorted(Counter(o.kind for o in objects).items())),
    }
