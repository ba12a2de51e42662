"""The reference regions of a simulated recording's ground truth (``PATH.truth.json``).

One reader for ``hcviz evaluate`` (which scores against them when no ``--reference`` is given)
and the app (which offers them as a layer and a reference set): the same file, the same polygons.
Perception never reads this.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

from shapely.geometry import Polygon

from hcviz.analysis.geojson import MAX_COORD
from hcviz.errors import HcvizError
from hcviz.inputs import Dict, Either, Flag, Null, Num, Obj, Seq, Text, check_shape, polygon, read_json

MAX_TRUTH_BYTES = 256 << 20
"""A truth file larger than this (256 MiB; a simulated month is a few MB) is refused unread."""
TRUTH_FORMAT = "hcviz-truth"
"""The ``format`` of a complete truth file (``hcviz.sim.truth`` writes it)."""

_ID = Either((Text(200), Num(integer=True)))
_COORD = Num(ge=-MAX_COORD, le=MAX_COORD)
_POLYGON = polygon(MAX_COORD)
_REFERENCE = Obj({"id": _ID, "label": Text(), "kind": Text(), "polygon": _POLYGON}, required=("polygon",))
_FLAT = Obj({"id": _ID, "polygon": _POLYGON, "height": _COORD, "used": Flag()}, required=("id", "polygon"))
_THING = Obj(
    {"id": _ID, "x": _COORD, "y": _COORD, "occupied_by": Either((Text(200), Null()))},
    required=("id", "x", "y"),
)
_SWEEP = Obj(
    {
        "sweep_id": Num(ge=0, integer=True),
        "start_t": Num(),
        "scene_t": Num(),
        "robot_true_pose": Either((Seq(_COORD, min_len=3, max_len=3), Null())),
    },
    required=("sweep_id", "start_t"),
)
_SEEN = Obj({k: Dict(Num(ge=0)) for k in ("chairs", "people", "tables")})
"""One sweep's ``visibility``: pixels per object id."""
_PER_SWEEP = Either((Dict(Seq(_THING), integer_keys=True), Seq(Seq(_THING))))
TRUTH_FIELDS = {
    "complete": Flag(),
    "reference_regions": Seq(_REFERENCE),
    "tables": Seq(_FLAT),
    "surfaces": Seq(_FLAT),
    "sweeps": Seq(_SWEEP),
    "chairs_per_sweep": _PER_SWEEP,
    "people_per_sweep": _PER_SWEEP,
    "visibility": Either((Dict(_SEEN, integer_keys=True), Seq(_SEEN))),
    "width": Num(ge=1, le=100_000, integer=True),
    "height": Num(ge=1, le=100_000, integer=True),
    "rooms": Seq(Obj({"polygon": _POLYGON}, required=("polygon",))),
    "walls": Seq(Obj({k: _COORD for k in ("x0", "y0", "x1", "y1")}, required=("x0", "y0", "x1", "y1"))),
}
"""What hcviz reads of a truth file, field by field (docs/world-format.md describes them all)."""
TRUTH_SPEC = Obj(TRUTH_FIELDS)
"""Any truth file, the preliminary one of a running simulation included: typed where present."""
COMPLETE_TRUTH_SPEC = Obj(
    TRUTH_FIELDS,
    required=(
        "format",
        "tables",
        "surfaces",
        "sweeps",
        "chairs_per_sweep",
        "people_per_sweep",
        "reference_regions",
    ),
    equal={"format": TRUTH_FORMAT},
)
"""The truth file ``hcviz evaluate`` scores against: a finished simulation's."""


@dataclass(frozen=True)
class TruthReference:
    """One reference region of the truth file: what the simulator's annotator drew."""

    id: str
    label: str
    polygon: Polygon
    kind: str | None = None
    """The kind of place (``workstation``, ``meeting``, ``kitchen``, ``lounge``, ``other``); None in
    truth files written before kinds existed."""


def truth_path(recording: Path) -> Path:
    """The truth file beside a recording: ``PATH.mcap`` → ``PATH.truth.json``."""
    return Path(recording).with_suffix(".truth.json")


def load_truth(path: Path, *, complete: bool = False) -> dict[str, object]:
    """Read a *.truth.json file (:func:`hcviz.inputs.read_json`, shaped as :data:`TRUTH_SPEC`;
    ``complete``: a finished simulation's, :data:`COMPLETE_TRUTH_SPEC`, unless it says
    ``"complete": false``); every problem is one line naming the file and the field."""
    if not Path(path).exists():
        raise HcvizError(f"{path}: no ground-truth file (give --truth)")
    data = read_json(path, what="a JSON truth file", max_bytes=MAX_TRUTH_BYTES)
    if not isinstance(data, dict):
        raise HcvizError(f"{path}: not a JSON truth file (not an object)")
    spec = COMPLETE_TRUTH_SPEC if complete and data.get("complete") is not False else TRUTH_SPEC
    check_shape(data, spec, str(path))
    return data


def truth_references(truth: Mapping[str, object], source: str = "truth") -> list[TruthReference]:
    """The ``reference_regions`` of a parsed truth file, in its order; a region that is not a
    polygon of at least 3 points is an :class:`HcvizError` naming ``source`` and the region."""
    out: list[TruthReference] = []
    regions = truth.get("reference_regions") or []
    for i, r in enumerate(regions if isinstance(regions, list) else []):
        rid = str(r.get("id") or f"truth-{i + 1}") if isinstance(r, dict) else f"#{i + 1}"
        try:
            poly = Polygon(r["polygon"])
        except (KeyError, TypeError, ValueError, AttributeError) as exc:
            raise HcvizError(f"{source}: reference region {rid}: not a polygon ({exc})") from None
        if poly.is_empty or poly.area <= 0:
            raise HcvizError(f"{source}: reference region {rid}: polygon has no area")
        kind = r.get("kind")
        out.append(TruthReference(rid, str(r.get("label") or rid), poly, str(kind) if kind else None))
    return out


def read_truth_references(recording: Path) -> list[TruthReference] | None:
    """The truth's reference regions of a recording, or None when it has no truth file beside it
    (a real recording); an unreadable file is an :class:`HcvizError` naming it."""
    path = truth_path(recording)
    if not path.is_file():
        return None
    return truth_references(load_truth(path), str(path))
