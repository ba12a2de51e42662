"""The reference regions of a simulated recording's ground truth (``PATH.truth.json``).

One reader for ``hcviz evaluate`` (which scores against them when no ``--reference`` is given)
and the app (which offers them as a layer and a reference set): the same file, the same polygons.
Perception never reads this.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from shapely.geometry import Polygon

from hcviz.errors import HcvizError


@dataclass(frozen=True)
class TruthReference:
    """One reference region of the truth file: what the simulator's annotator drew."""

    id: str
    label: str
    polygon: Polygon


def truth_path(recording: Path) -> Path:
    """The truth file beside a recording: ``PATH.mcap`` → ``PATH.truth.json``."""
    return Path(recording).with_suffix(".truth.json")


def load_truth(path: Path) -> dict[str, Any]:
    """Read a *.truth.json file with a clear error."""
    try:
        data = json.loads(Path(path).read_text())
    except FileNotFoundError as exc:
        raise HcvizError(f"{path}: no ground-truth file (give --truth)") from exc
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise HcvizError(f"{path}: not a JSON truth file ({exc})") from exc
    if not isinstance(data, dict):
        raise HcvizError(f"{path}: not a JSON truth file (not an object)")
    return data


def truth_references(truth: dict[str, Any], source: str = "truth") -> list[TruthReference]:
    """The ``reference_regions`` of a parsed truth file, in its order; a region that is not a
    polygon of at least 3 points is an :class:`HcvizError` naming ``source`` and the region."""
    out: list[TruthReference] = []
    for i, r in enumerate(truth.get("reference_regions") or []):
        rid = str(r.get("id") or f"truth-{i + 1}") if isinstance(r, dict) else f"#{i + 1}"
        try:
            poly = Polygon(r["polygon"])
        except (KeyError, TypeError, ValueError, AttributeError) as exc:
            raise HcvizError(f"{source}: reference region {rid}: not a polygon ({exc})") from None
        if poly.is_empty or poly.area <= 0:
            raise HcvizError(f"{source}: reference region {rid}: polygon has no area")
        out.append(TruthReference(rid, str(r.get("label") or rid), poly))
    return out


def read_truth_references(recording: Path) -> list[TruthReference] | None:
    """The truth's reference regions of a recording, or None when it has no truth file beside it
    (a real recording); an unreadable file is an :class:`HcvizError` naming it."""
    path = truth_path(recording)
    if not path.is_file():
        return None
    return truth_references(load_truth(path), str(path))
