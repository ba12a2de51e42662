"""All parameters as frozen dataclasses with the paper's defaults.

The CLI, the app's sliders and the saved runs all read these. ``Params.to_json`` /
``Params.from_json`` round-trip a parameter file (``from_json`` reads TOML too, by the ``.toml``
suffix).

Every field is validated when a dataclass is built (``__post_init__``, so ``dataclasses.replace``
validates too), by one mechanism driven by each field's declaration: its type, and the bounds
given with :func:`_bounded`. Rules:

* a ``float`` field takes any real number (not ``bool``) that is finite and within its bounds;
  an ``int`` value is stored as a ``float`` (so ``1`` and ``1.0`` are the same parameters and the
  same perception hash);
* an ``int`` field takes an integer (not ``bool``); an integral float (``2.0``, as JSON or a
  slider may give) is stored as the ``int``; ``2.5``, NaN or ±Infinity are refused;
* a ``Literal`` field takes one of its strings;
* a ``str`` field takes a string that its field's ``check`` (given with :func:`_text`) accepts;
* ordered pairs (``table_rules.min_height <= max_height``) are checked once both are valid.

A bad value raises :class:`~hcviz.errors.ParamsError` with one line naming ``section.name`` and
what is wrong, e.g. ``reasoning.dbscan_eps: must be > 0 (got 0)``; every bad field of a file is
reported in that one line, separated by ``; ``.
"""

from __future__ import annotations

import dataclasses
import difflib
import functools
import hashlib
import json
import math
import numbers
import tomllib
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar, Literal

from hcviz.assets import DETECTOR_DIR
from hcviz.errors import ParamsError

ParamValue = bool | int | float | str
"""The value of one parameter field (a number, a flag, a string or one of a ``Literal``'s)."""

MAX_PARAMS_FILE_BYTES = 1 << 20
"""A parameter file larger than this (1 MiB) is refused before it is read."""


def _bounded(
    default: Any, *, ge: float | None = None, gt: float | None = None, le: float | None = None
) -> Any:
    """A dataclass field with ``default`` and its allowed range (``ge``/``gt`` below, ``le`` above)."""
    return field(default=default, metadata={"ge": ge, "gt": gt, "le": le})


def _text(default: str, check: Any) -> Any:
    """A string field with ``default`` and ``check(value) -> problem or None``."""
    return field(default=default, metadata={"check": check})


def _detector_problem(value: str) -> str | None:
    from hcviz.perception.detector.spec import spec_problem

    return spec_problem(value)


def _class_map_problem(value: str) -> str | None:
    from hcviz.perception.detector.onnx import parse_class_map

    try:
        parse_class_map(value)
    except ValueError as exc:
        return str(exc)
    return None


def _topics_problem(value: str) -> str | None:
    from hcviz.errors import HcvizError
    from hcviz.recording.open import parse_topics

    try:
        parse_topics(value, source="")
    except HcvizError as exc:
        return str(exc).removeprefix(": ")
    return None


def canonical_topics(value: str) -> str:
    """``topics`` as ``role=/topic`` pairs sorted by role ("" for none): what enters the cache key,
    so ``color=a`` and ``colour=/a`` are the same choice."""
    from hcviz.recording.open import parse_topics

    return ",".join(f"{k}={v}" for k, v in sorted(parse_topics(value).items()))


def with_topics(params: Params, topics: str | typing.Mapping[str, str] | None) -> Params:
    """``params`` with ``perception.topics`` set to ``topics`` (``--topics``, or a mapping) when
    given and different; unchanged otherwise. Raises ParamsError for a bad spec."""
    if topics is None:
        return params
    text = topics if isinstance(topics, str) else ",".join(f"{k}={v}" for k, v in topics.items())
    if text == params.perception.topics:
        return params
    return dataclasses.replace(params, perception=dataclasses.replace(params.perception, topics=text))


def _show(value: Any) -> str:
    """A short repr of a bad value for a one-line message."""
    if isinstance(value, numbers.Integral) and not isinstance(value, bool):
        value = int(value)
        if value.bit_length() > 64:
            return f"an integer of {len(str(abs(value))) if value.bit_length() < 10000 else 'many'} digits"
    elif isinstance(value, numbers.Real) and not isinstance(value, bool):
        try:
            value = float(value)
        except (OverflowError, ValueError, TypeError):
            pass
    if isinstance(value, dict):
        return "an object"
    if isinstance(value, list):
        return "a list"
    text = repr(value)
    return text if len(text) <= 40 else text[:37] + "..."


def _num(x: float) -> str:
    """A bound or value as a user writes it: ``1000000``, ``0.02``, ``1.1``."""
    return str(int(x)) if float(x).is_integer() and abs(x) < 1e15 else repr(float(x))


def check_value(kind: Any, meta: Any, value: Any) -> tuple[Any, str | None]:
    """``(normalised value, None)`` or ``(value, problem)`` for a value of type ``kind`` (``float``,
    ``int``, ``bool``, ``str`` or a ``Literal``) within the bounds in ``meta`` (``ge``, ``gt``, ``le``;
    ``check`` for a string): the one check behind every field of every section (and the app's controls)."""
    if kind is str:
        if not isinstance(value, str):
            return value, f"must be a string (got {_show(value)})"
        check = meta.get("check")
        return value, check(value) if check is not None else None
    if typing.get_origin(kind) is Literal:
        choices = typing.get_args(kind)
        if not isinstance(value, str) or value not in choices:
            return value, f"must be one of {', '.join(map(repr, choices))} (got {_show(value)})"
        return value, None
    shown = _show(value)
    if kind is bool:
        return value, None if isinstance(value, bool) else f"must be true or false (got {shown})"
    if not isinstance(value, numbers.Real) or isinstance(value, bool):
        return value, f"must be {'an integer' if kind is int else 'a number'} (got {shown})"
    if isinstance(value, numbers.Integral):
        value = int(value)
    else:
        try:
            value = float(value)
        except (OverflowError, ValueError, TypeError):
            return value, f"must be a finite number (got {shown})"
        if not math.isfinite(value):
            return value, f"must be finite (got {shown})"
    if kind is int:
        if isinstance(value, float):
            if not value.is_integer():
                return value, f"must be an integer (got {shown})"
            value = int(value)
    elif isinstance(value, int):
        try:
            value = float(value)
        except OverflowError:
            return value, f"must be a finite number (got {shown})"
    if meta.get("gt") is not None and not value > meta["gt"]:
        return value, f"must be > {_num(meta['gt'])} (got {shown})"
    if meta.get("ge") is not None and not value >= meta["ge"]:
        return value, f"must be >= {_num(meta['ge'])} (got {shown})"
    if meta.get("le") is not None and not value <= meta["le"]:
        return value, f"must be <= {_num(meta['le'])} (got {shown})"
    return value, None


@functools.cache
def _field_types(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


class _Validated:
    """Mixin of the parameter sections: validates (and normalises) every field on construction."""

    SECTION: ClassVar[str] = ""
    ORDERED: ClassVar[tuple[tuple[str, str], ...]] = ()
    """Pairs of fields ``(lo, hi)`` that must satisfy ``lo <= hi``."""

    def __post_init__(self) -> None:
        problems = self.problems()
        if problems:
            raise ParamsError("; ".join(problems))

    def problems(self) -> list[str]:
        """Normalise the fields in place; return one ``section.name: problem`` line per bad field."""
        cls: type = type(self)  # as a plain type: mypy does not see type[Self] as Hashable
        types = _field_types(cls)
        problems: list[str] = []
        bad: set[str] = set()
        for f in dataclasses.fields(self):  # type: ignore[arg-type]
            value, problem = check_value(types[f.name], f.metadata, getattr(self, f.name))
            if problem is None:
                object.__setattr__(self, f.name, value)
            else:
                bad.add(f.name)
                problems.append(f"{self.SECTION}.{f.name}: {problem}")
        for lo, hi in self.ORDERED:
            if not {lo, hi} & bad and getattr(self, lo) > getattr(self, hi):
                problems.append(
                    f"{self.SECTION}.{lo}: must be <= {self.SECTION}.{hi} ({_num(getattr(self, hi))}) "
                    f"(got {_num(getattr(self, lo))})"
                )
        return problems


@dataclass(frozen=True)
class TableRules(_Validated):
    """The paper's rules that make a horizontal plane a tabletop (applied to stored candidates)."""

    SECTION: ClassVar[str] = "table_rules"
    ORDERED: ClassVar[tuple[tuple[str, str], ...]] = (("min_height", "max_height"),)

    max_normal_angle_deg: float = _bounded(17.0, ge=0.0, le=90.0)
    min_height: float = _bounded(0.6, ge=0.0, le=10.0)
    max_height: float = _bounded(1.1, ge=0.0, le=10.0)
    min_area: float = _bounded(0.3, ge=0.0, le=1000.0)


@dataclass(frozen=True)
class PerceptionParams(_Validated):
    """Per-sweep perception. A change here invalidates the stored observations it produced."""

    SECTION: ClassVar[str] = "perception"

    voxel_size: float = _bounded(0.03, ge=0.001, le=1.0)
    """Downsampling of the fused map-frame cloud before RANSAC (m)."""
    ransac_distance: float = _bounded(0.02, gt=0.0, le=1.0)
    ransac_iterations: int = _bounded(300, ge=1, le=100_000)
    ransac_seed: int = _bounded(0, ge=0, le=2**32 - 1)
    """Seed of the plane RANSAC (mixed with the sweep id): same recording and params, same planes."""
    max_planes: int = _bounded(12, ge=1, le=1000)
    min_plane_points: int = _bounded(150, ge=3, le=10_000_000)
    candidate_max_angle_deg: float = _bounded(30.0, ge=0.0, le=90.0)
    """Planes tilted less than this from horizontal are stored as candidates (rules filter later)."""
    cluster_distance: float = _bounded(0.08, gt=0.0, le=10.0)
    """Points of one plane closer than this are one connected piece (m)."""
    max_range: float = _bounded(5.0, gt=0.0, le=100.0)
    """Depth beyond this is ignored (m); the authors' system used 5 m."""
    detector_score_threshold: float = _bounded(0.4, ge=0.0, le=1.0)
    depth_stride: int = _bounded(2, ge=1, le=64)
    """Pixel stride when fusing depth into the cloud."""
    min_piece_points: int = _bounded(40, ge=1, le=10_000_000)
    """Connected plane pieces with fewer (voxel) points than this are not stored as candidates."""
    slab_half_width: float = _bounded(0.08, gt=0.0, le=5.0)
    """Half height of the slab around a height-histogram peak that plane RANSAC searches (m)."""
    lift_min_points: int = _bounded(30, ge=1, le=10_000_000)
    """A detection box needs at least this many usable depth pixels to be lifted to 3D."""
    detector_batch: int = _bounded(17, ge=1, le=1024)
    """Frames per detector forward pass."""
    detector: str = _text("auto", _detector_problem)
    """``auto`` (the built-in model for recordings of hcviz's simulator, the best pulled COCO model
    for anything else, :func:`hcviz.perception.detector.choice.choose_detector`), ``builtin`` (the
    shipped model), a pulled model's ``NAME`` (``hcviz models``) or ``onnx:PATH`` (a YOLOX /
    Ultralytics YOLO / RT-DETR export run with ONNX Runtime; a relative PATH is relative to the
    working folder); ``--detector`` overrides it. The chosen detector's identity (the weights' or
    the ONNX file's digest) is in the perception cache key."""
    topics: str = _text("", _topics_problem)
    """Which topic plays which role, ``colour=TOPIC,depth=TOPIC,info=TOPIC`` (also ``depth_info``,
    ``tf``, ``tf_static``, ``map``, ``sweep``, ``joints``, ``waypoint``; see
    ``hcviz.recording.open.parse_topics``); empty: discovered. ``--topics`` overrides it. Other
    images give other rows, so the topics (canonical, when given) are in the perception cache key."""
    office_objects: bool = True
    """COCO models only: also keep the office objects a COCO model sees (``tv``, ``laptop``,
    ``keyboard``, ``mouse``, ``cup``, ``bottle``, ``book``, ``couch``, ``dining_table``,
    ``refrigerator``, ``microwave``, ``sink``, ``potted_plant``), lifted to 3D and stored as
    observations of their own kind. Part of an ONNX detector's identity (the built-in model has
    none of these classes)."""
    detector_classes: str = _text("person=person,chair=chair", _class_map_problem)
    """ONNX detectors only: model class → hcviz kind, comma-separated (``couch=chair,bench=chair``
    add seats as chairs; a class index such as ``56=chair`` works for a model without names)."""


@dataclass(frozen=True)
class ReasoningParams(_Validated):
    """Algorithm 1 of the paper."""

    SECTION: ClassVar[str] = "reasoning"

    tau_d: float = _bounded(0.5, ge=0.0, le=100.0)
    """Chairs of one sweep closer than this are duplicates (m)."""
    dbscan_eps: float = _bounded(0.6, gt=0.0, le=100.0)
    dbscan_min_samples: int = _bounded(2, ge=1, le=1_000_000)
    tau_e: float = _bounded(0.1, ge=0.0, le=10.0)
    tau_e_mode: Literal["scale", "buffer"] = "scale"
    """'scale': footprint scaled by 1 + tau_e about its centroid; 'buffer': buffered by tau_e metres."""
    tau_p: float = _bounded(1.0, ge=0.0, le=100.0)
    """A chair region within this distance of a table region expands it (m)."""
    association: Literal["all", "nearest"] = "all"
    """'all': a chair region expands every table region within tau_p (the paper's reading);
    'nearest': only the nearest one."""
    shape: Literal["hull", "reach"] = "hull"
    """Beyond the paper (``--preset hcviz``). 'hull' (the paper): a region is the convex hull of its
    table's and chair clusters' initial (tau_e-expanded) regions; 'reach': the convex hull of the
    table's footprint and its chair clusters' footprints, buffered by ``reach`` (the annotator's
    rule: the table, the chairs used at it and a margin for the people using them)."""
    reach: float = _bounded(0.5, ge=0.0, le=5.0)
    """With shape 'reach': the margin around the table and its chairs (m; a seated person's reach)."""
    chair_size: float = _bounded(0.5, ge=0.0, le=5.0)
    """With shape 'reach': each associated chair cluster counts as a square of this side (m) about
    its centroid (a chair where it usually stands); 0: its aggregate footprint (the hull of every
    detection, which grows as chairs move about over the days)."""
    clip_walls: bool = False
    """Beyond the paper: cut each region at the walls of the recording's occupancy map (/map); the
    part behind a wall from its table is dropped (no map: nothing is cut)."""
    clip_overlaps: bool = False
    """Beyond the paper: where two regions overlap, each keeps the part nearer its own table."""
    unused_min_sweeps: int = _bounded(0, ge=0, le=1_000_000)
    """Usage evidence, beyond the paper: a region whose area was observed in at least this many
    sweeps, with no person ever seen in it and no chair cluster, is ``unused`` and left out of the
    final regions (``profiles.presence_margin`` and ``profiles.min_observed_fraction`` say what is
    "in it" and "observed"); 0: off."""


@dataclass(frozen=True)
class DensityParams(_Validated):
    """People-density map and its peaks."""

    SECTION: ClassVar[str] = "density"

    sigma2: float = _bounded(1.0, gt=0.0, le=100.0)
    resolution: float = _bounded(0.1, ge=0.02, le=10.0)
    """Cell size of the density grid (m); at least 2 cm so that a 100 m floor stays 5000² cells."""
    peak_min_distance: float = _bounded(2.0, ge=0.0, le=100.0)
    peak_min_fraction: float = _bounded(0.2, ge=0.0, le=1.0)
    """A peak must reach this fraction of the map's maximum."""
    near_tolerance: float = _bounded(0.5, ge=0.0, le=100.0)
    """A peak outside a region but within this distance of one is 'near' (m)."""


@dataclass(frozen=True)
class VerificationParams(_Validated):
    """3D verification of person and chair detections (:mod:`hcviz.perception.verify`).

    Applied at reasoning time to the numbers perception stored with each detection, like the table
    rules: a change re-filters without re-running perception. The paper has none (it trusted
    R-FCN); the defaults are physical bounds with a margin, documented in docs/detector.md.
    """

    SECTION: ClassVar[str] = "verification"
    ORDERED: ClassVar[tuple[tuple[str, str], ...]] = (
        ("person_min_height", "person_max_height"),
        ("person_min_width", "person_max_width"),
        ("chair_min_width", "chair_max_width"),
    )

    enabled: bool = True
    """Off: every lifted detection counts, as before verification existed."""
    min_points: int = _bounded(30, ge=1, le=10_000_000)
    """A detection needs this many measured depth points (stride 2)."""
    max_range: float = _bounded(5.0, gt=0.0, le=100.0)
    """Objects farther than this are not trusted (m)."""
    person_min_height: float = _bounded(0.25, ge=0.0, le=5.0)
    """Height extent of a person's points: at least (m; head and shoulders above a desk ≈ 0.3)."""
    person_max_height: float = _bounded(2.3, ge=0.0, le=10.0)
    person_max_top: float = _bounded(2.3, ge=0.0, le=10.0)
    """A person's highest points are at most this high above the floor (m)."""
    person_min_top: float = _bounded(0.95, ge=0.0, le=10.0)
    """… and at least this high (m): a seated adult's head is at ≥ 1.1 m; an empty chair's back at ≈ 0.9."""
    person_min_width: float = _bounded(0.12, ge=0.0, le=5.0)
    person_max_width: float = _bounded(1.3, ge=0.0, le=10.0)
    person_max_bottom: float = _bounded(0.8, ge=0.0, le=5.0)
    """A person's lowest points are at most this high (m): feet on the floor, or a seated person's
    lowest visible part (the seat ≈ 0.45, the chair back or a desk edge hiding the rest ≈ 0.75)."""
    person_seated_max_top: float = _bounded(1.6, ge=0.0, le=10.0)
    """A person whose top is above this stands (m): …"""
    person_standing_max_bottom: float = _bounded(0.4, ge=0.0, le=5.0)
    """… and a standing person's lowest points are at most this high (m; feet on the floor)."""
    occluded_max_bottom: float = _bounded(1.15, ge=0.0, le=5.0)
    """…or at most this high when something nearer hides what is below the box (a desk, m)."""
    person_occluder_gap: float = _bounded(0.15, ge=0.0, le=10.0)
    """What is just below a person's box hides its lower part when it is this much nearer (m; a desk
    in front of a seated person)."""
    chair_occluder_gap: float = _bounded(0.05, ge=0.0, le=10.0)
    """The same for a chair (m; a chair pushed under a desk is a few centimetres behind its edge)."""
    plane_max_rms: float = _bounded(0.015, ge=0.0, le=1.0)
    """A patch whose points lie within this rms of a plane (plus the depth noise of its range) …"""
    plane_max_tilt_deg: float = _bounded(25.0, ge=0.0, le=90.0)
    """… and whose normal is within this of horizontal is a flat vertical surface, not a person."""
    person_max_top_fill: float = _bounded(0.85, ge=0.0, le=1.0)
    """A person's head fills at most this fraction of the box's top quarter (a panel or cabinet fills it)."""
    person_max_above_fill: float = _bounded(0.8, ge=0.0, le=1.0)
    """At most this fraction of a strip just above a person's box is at its depth (else the object goes
    on above the box: a wardrobe, a shelf, a door)."""
    chair_max_top: float = _bounded(1.5, ge=0.0, le=10.0)
    """A chair's highest points are at most this high (m; a tall office chair back ≈ 1.3)."""
    chair_min_height: float = _bounded(0.12, ge=0.0, le=5.0)
    chair_min_width: float = _bounded(0.08, ge=0.0, le=5.0)
    chair_max_width: float = _bounded(1.6, ge=0.0, le=10.0)
    chair_max_bottom: float = _bounded(0.6, ge=0.0, le=5.0)
    """A chair's lowest points are at most this high (m), unless it shows a seat layer or is hidden below."""
    chair_min_seat_fraction: float = _bounded(0.25, ge=0.0, le=1.0)
    """Fraction of a chair's points in one horizontal layer at seat height that makes a seat."""
    chair_planar_min_top: float = _bounded(1.2, ge=0.0, le=10.0)
    """A flat vertical patch reaching above this is a cabinet or shelf face, not a chair back (m)."""


@dataclass(frozen=True)
class ViewpointParams(_Validated):
    """Where to watch each region from (:mod:`hcviz.analysis.viewpoints`): the robot, its camera
    and the search. Analysis only: a change never re-runs perception or reasoning."""

    SECTION: ClassVar[str] = "viewpoints"
    ORDERED: ClassVar[tuple[tuple[str, str], ...]] = (("min_range", "camera_range"),)

    enabled: bool = True
    """Off: ``hcviz process`` writes no ``viewpoints`` into regions.geojson."""
    robot_radius: float = _bounded(0.3, ge=0.0, le=5.0)
    """The robot's footprint radius (m): poses keep this clearance from occupied and unknown cells
    (the KTH robot, a SCITOS G5, is about 0.6 m across)."""
    camera_range: float = _bounded(5.0, gt=0.0, le=50.0)
    """Farthest visible distance (m; the depth range perception uses, ``perception.max_range``)."""
    min_range: float = _bounded(0.5, ge=0.0, le=50.0)
    """Nearest visible distance (m; the Xtion measures no depth nearer than about 0.5 m)."""
    hfov_deg: float = _bounded(58.0, gt=0.0, le=360.0)
    """The camera's horizontal field of view (°): one view of it, panned to the best yaw, scores a
    pose (the Xtion's 58°; 360 scores a full panorama of the pan-tilt head)."""
    grid_step: float = _bounded(0.25, ge=0.05, le=10.0)
    """Spacing of the candidate poses on the reachable free space (m)."""
    sample_step: float = _bounded(0.2, ge=0.05, le=5.0)
    """Spacing of the points that sample each region's area (m)."""
    yaw_step_deg: float = _bounded(5.0, ge=0.5, le=90.0)
    """Spacing of the yaws tried at each candidate (°)."""
    per_region: int = _bounded(3, ge=1, le=50)
    """Best viewpoints kept per region."""
    min_separation: float = _bounded(1.0, ge=0.0, le=100.0)
    """A region's best viewpoints are at least this far apart (m): alternatives, not neighbours."""
    cover_fraction: float = _bounded(0.9, gt=0.0, le=1.0)
    """The greedy cover stops when it sees this fraction of each region's visible samples."""
    see_over_tables: bool = True
    """Occupied cells under the tracked tabletops (0.6–1.1 m high) do not block the camera's view."""
    outside_regions: bool = True
    """Poses keep ``robot_radius`` clear of every region (the robot does not stand among the chairs
    it watches; chairs move, so the map does not hold them)."""


@dataclass(frozen=True)
class ProfileParams(_Validated):
    """Occupancy profiles of the final regions (:mod:`hcviz.analysis.profiles`)."""

    SECTION: ClassVar[str] = "profiles"

    presence_margin: float = _bounded(0.3, ge=0.0, le=10.0)
    """A person detection whose centroid lies within this distance of a region is in it (m)."""
    min_observed_fraction: float = _bounded(0.1, ge=0.0, le=1.0)
    """A sweep observed a region when at least this fraction of the floor cells of the region
    (grown by ``presence_margin``) is in the sweep's observed floor (or it saw a person there)."""
    components: int = _bounded(1, ge=-1, le=28)
    """Periodic components of the FreMEn-style model (the strongest of the spectrum); -1: the
    number (0 … 6) that predicts held-out days best (cross-validation over the days). One is what
    a week of replica sweeps supports best (docs/results.md)."""
    utc_offset_h: float = _bounded(0.0, ge=-14.0, le=14.0)
    """Local time = UTC + this (h): the hours and weekdays of the profile are local."""


SECTIONS: dict[str, type[_Validated]] = {
    "perception": PerceptionParams,
    "table_rules": TableRules,
    "reasoning": ReasoningParams,
    "density": DensityParams,
    "verification": VerificationParams,
    "viewpoints": ViewpointParams,
    "profiles": ProfileParams,
}
"""Each section of a parameter file and its dataclass."""
Preset = Literal["paper", "hcviz"]
PRESET_KEY = "preset"
"""A parameter file's top-level key naming the preset its sections are applied over."""
PRESETS: dict[str, dict[str, dict[str, Any]]] = {
    "paper": {},
    "hcviz": {  # hcviz tune --preset hcviz on random offices 1–10 (docs/results.md), rounded to 3 digits
        "reasoning": {
            "shape": "reach",
            "reach": 0.041,
            "clip_walls": True,
            "clip_overlaps": True,
            "unused_min_sweeps": 15,
            "tau_e": 0.081,
            "tau_p": 0.529,
            "dbscan_eps": 0.56,
            "dbscan_min_samples": 3,
            "tau_d": 0.305,
        },
        "table_rules": {
            "max_normal_angle_deg": 20.2,
            "min_height": 0.54,
            "max_height": 1.05,
            "min_area": 0.503,
        },
    },
}
"""Each preset's values where they differ from the dataclasses' defaults (the paper's). ``paper``
is the paper's method bit for bit; ``hcviz`` the tighter, usage-pruned regions, its values fitted
by ``hcviz tune`` with leave-one-office-out cross-validation (docs/results.md)."""


def preset_params(name: str) -> Params:
    """The parameters of preset ``name`` (``paper``: the dataclasses' defaults). ParamsError for an
    unknown name."""
    if name not in PRESETS:
        raise ParamsError(f"{PRESET_KEY}: must be one of {', '.join(map(repr, PRESETS))} (got {_show(name)})")
    sections = {key: SECTIONS[key](**values) for key, values in PRESETS[name].items()}
    return Params(**sections, preset=name)  # type: ignore[arg-type]


PROVENANCE_KEY = "provenance"
"""A parameter file may hold, beside its sections, an object under this key saying where its
values came from (``hcviz tune`` writes the recordings, references, trials, seed and scores);
loading ignores it."""


@dataclass(frozen=True)
class Params:
    """Every parameter of hcviz."""

    perception: PerceptionParams = field(default_factory=PerceptionParams)
    table_rules: TableRules = field(default_factory=TableRules)
    reasoning: ReasoningParams = field(default_factory=ReasoningParams)
    density: DensityParams = field(default_factory=DensityParams)
    verification: VerificationParams = field(default_factory=VerificationParams)
    viewpoints: ViewpointParams = field(default_factory=ViewpointParams)
    profiles: ProfileParams = field(default_factory=ProfileParams)
    preset: Preset = "paper"
    """The preset the values started from (:data:`PRESETS`); the sections hold the values used."""

    def __post_init__(self) -> None:
        for name, cls in SECTIONS.items():
            if not isinstance(getattr(self, name), cls):
                raise ParamsError(f"{name}: must be a {cls.__name__} (got {_show(getattr(self, name))})")
        if self.preset not in PRESETS:
            raise ParamsError(
                f"{PRESET_KEY}: must be one of {', '.join(map(repr, PRESETS))} (got {_show(self.preset)})"
            )

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def to_json(self, path: str | Path, provenance: dict[str, Any] | None = None) -> None:
        """Write the parameter file (atomically); ``provenance`` (how the values were made, e.g.
        by ``hcviz tune``) goes beside the sections under :data:`PROVENANCE_KEY`."""
        from hcviz.io_util import atomic_write_text, dumps_json

        data = self.to_dict()
        if provenance is not None:
            data[PROVENANCE_KEY] = provenance
        atomic_write_text(Path(path), dumps_json(data, indent=2))

    @classmethod
    def from_dict(cls, data: Any, preset: str | None = None) -> Params:
        """Params from a parameter file's object: ``{"preset": NAME, section: {name: value}}``,
        every key optional: the sections' values apply over the preset's (default ``paper``, the
        paper's; ``preset`` given here replaces the file's). Raises :class:`ParamsError` naming
        every bad section and field."""
        if not isinstance(data, dict):
            raise ParamsError(f"must be an object of sections ({', '.join(SECTIONS)}), got {_show(data)}")
        problems: list[str] = []
        kwargs: dict[str, Any] = {}
        name = data.get(PRESET_KEY, "paper") if preset is None else preset
        try:
            base = preset_params(name)
        except ParamsError as exc:
            problems.append(str(exc))
            base = cls()
        for key, value in data.items():
            if key == PROVENANCE_KEY:  # not a section: where the values came from (kept in the file)
                if not isinstance(value, dict):
                    problems.append(f"{PROVENANCE_KEY}: must be an object (got {_show(value)})")
                continue
            if key == PRESET_KEY:
                continue
            sub = SECTIONS.get(key) if isinstance(key, str) else None
            if sub is None:
                problems.append(f"{_show(key)}: unknown parameter section (known: {', '.join(SECTIONS)})")
                continue
            if not isinstance(value, dict):
                problems.append(f"{key}: must be an object of parameters (got {_show(value)})")
                continue
            names = [f.name for f in dataclasses.fields(sub)]  # type: ignore[arg-type]
            unknown = [k for k in value if k not in names]
            for k in unknown:
                close = difflib.get_close_matches(k, names, n=1) if isinstance(k, str) else []
                problems.append(
                    f"{key}.{k[:40] if isinstance(k, str) and k.isprintable() else _show(k)}: unknown parameter"
                    + (f" (did you mean {close[0]}?)" if close else "")
                )
            if unknown:
                continue
            try:
                kwargs[key] = dataclasses.replace(getattr(base, key), **value)
            except ParamsError as exc:
                problems.append(str(exc))
        if problems:
            raise ParamsError("; ".join(problems))
        return dataclasses.replace(base, **kwargs)

    @classmethod
    def from_json(cls, path: str | Path, preset: str | None = None) -> Params:
        """Params from a parameter file: JSON, or TOML when the name ends in ``.toml``. Every
        problem (unreadable, over 1 MiB, not JSON/TOML, NaN/Infinity, a bad field) raises
        :class:`ParamsError` with one line that starts with the file's path. ``preset``: as
        :meth:`from_dict`."""
        path = Path(path)
        data = _read_params_file(path)  # its errors name the file
        try:
            return cls.from_dict(data, preset)
        except ParamsError as exc:
            raise ParamsError(f"{path}: {exc}") from None

    from_file = from_json


def read_provenance(path: str | Path) -> dict[str, Any] | None:
    """The provenance block of a parameter file (None when it has none); ParamsError as
    :meth:`Params.from_json` for a file that is not one."""
    data = _read_params_file(Path(path))
    value = data.get(PROVENANCE_KEY) if isinstance(data, dict) else None
    return value if isinstance(value, dict) else None


def _read_params_file(path: Path) -> Any:
    """The parsed content of a parameter file (JSON or, by suffix, TOML), read as every untrusted
    file is (:mod:`hcviz.inputs`: a regular file, at most 1 MiB, bounded nesting); ParamsError
    naming the file otherwise. NaN/Infinity (not JSON) are read as floats only so that the message names the
    field that holds one: every number field refuses non-finite values."""
    from hcviz.inputs import MAX_DEPTH, loads_json, read_bytes, too_deep

    what = "a parameter file"
    raw = read_bytes(path, what=what, max_bytes=MAX_PARAMS_FILE_BYTES, error=ParamsError)
    if path.suffix.lower() != ".toml":
        return loads_json(raw, str(path), what=what, max_bytes=MAX_PARAMS_FILE_BYTES, error=ParamsError)
    try:
        data = tomllib.loads(raw.decode("utf-8"))
    except UnicodeDecodeError:
        raise ParamsError(f"{path}: not a parameter file (not UTF-8 TOML)") from None
    except RecursionError:
        raise ParamsError(f"{path}: not a parameter file (TOML nested too deeply)") from None
    except ValueError as exc:  # TOMLDecodeError
        raise ParamsError(
            f"{path}: not a parameter file (not TOML: {str(exc).splitlines()[0][:120]})"
        ) from None
    if too_deep(data):
        raise ParamsError(f"{path}: not a parameter file (TOML nested more than {MAX_DEPTH} deep)")
    return data


DEFAULT_DETECTOR_WEIGHTS = DETECTOR_DIR / "weights.pt"


@functools.lru_cache(maxsize=4)
def _weights_digest(path: Path, mtime_ns: int, size: int) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()[:16]


DETECTOR_NMS_IOU = 0.5
"""Per-class non-maximum suppression IoU of the built-in detector's decoding (the common default)."""
DETECTOR_FLIP_TTA = False
"""Whether the built-in detector averages its outputs over the image and its mirror image (test-time
flip). Off: it doubles the network time. On held-out frames, with earlier weights, it gave person
AP50 +0.025, chair ±0 and one chair fewer found within 0.5 m; with the present weights, on
validation frames only, chair +0.02 and person +0.03 (docs/detector.md)."""
DETECTOR_DECODING = f"peaks3x3-top50-nms{DETECTOR_NMS_IOU}" + ("-flip" if DETECTOR_FLIP_TTA else "")
"""Identifies the built-in detector's decoding: part of the perception cache key."""
LIFTING_VERSION = 3
"""Bumped when the lifting of boxes to 3D changes (2: table tops in front of an object are passed
over; 3: each detection stores its 3D verification numbers, ``meta["verify"]``): part of the
perception cache key."""


def detector_identity(path: Path = DEFAULT_DETECTOR_WEIGHTS) -> str:
    """A short digest of the shipped detector weights ("none" when missing)."""
    try:
        st = path.stat()
    except OSError:
        return "none"
    return _weights_digest(path, st.st_mtime_ns, st.st_size)


def perception_hash(p: PerceptionParams) -> str:
    """Stable short hash of the perception parameters and the chosen detector's identity (stored
    with each sweep's rows): new weights, another detector or a changed parameter invalidate the
    cached rows (and so do other ``topics``). ``detector`` and ``detector_classes`` enter only through the identity (the built-in
    weights' digest, or the ONNX file's digest with its class map and decoding), so a cache made
    before these fields existed stays valid for the built-in model, and moving an ONNX file keeps
    its cache. A missing ONNX file raises DetectorError (one line naming it)."""
    fields = dataclasses.asdict(p)
    spec, classes = fields.pop("detector"), fields.pop("detector_classes")
    office = fields.pop("office_objects")  # an ONNX setting: in the identity, not the builtin's key
    topics = canonical_topics(fields.pop("topics"))
    if topics:  # absent when discovered: caches made before the field existed stay valid
        fields["topics"] = topics
    if spec in ("builtin", "auto"):  # auto unresolved (no recording to decide from): the built-in
        ident, decoding = detector_identity(), DETECTOR_DECODING
    else:
        from hcviz.perception.detector.onnx import OFFICE_CLASS_MAP
        from hcviz.perception.detector.spec import onnx_spec_identity

        ident, decoding = onnx_spec_identity(spec, classes, OFFICE_CLASS_MAP if office else ""), "onnx"
    blob = json.dumps(
        {**fields, "detector": ident, "decoding": decoding, "lifting": LIFTING_VERSION}, sort_keys=True
    ).encode()
    return hashlib.sha256(blob).hexdigest()[:16]
