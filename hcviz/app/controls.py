"""What the app's controls tune and show: the parameters the GUI exposes (:class:`ParamSpec`,
:data:`PARAM_SPECS`, :func:`get_param`, :func:`with_param`) and the scene's layers (:data:`LAYERS`).

Pure Python, no viser: the panels build their sliders and checkboxes from these descriptors, the
state validates a control's value with :func:`with_param`.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Literal

from hcviz.errors import ParamsError
from hcviz.params import Params, check_value

# ----------------------------------------------------------------------------------------------
# Parameters the GUI exposes


@dataclass(frozen=True)
class ParamSpec:
    """One tunable parameter: where it lives in :class:`Params` and how a slider shows it."""

    section: str
    name: str
    label: str
    min: float
    max: float
    step: float
    hint: str = ""
    choices: tuple[str, ...] = ()
    """Non-empty for a choice (dropdown) parameter."""

    @property
    def key(self) -> str:
        return f"{self.section}.{self.name}"

    @property
    def is_int(self) -> bool:
        return not self.choices and float(self.step).is_integer() and float(self.min).is_integer()


def _choice(key: str, label: str, hint: str, choices: tuple[str, ...]) -> ParamSpec:
    """A choice (dropdown) parameter ``section.name``."""
    section, name = key.split(".")
    return ParamSpec(section, name, label, 0, 0, 0, hint, choices=choices)


PARAM_SPECS: tuple[ParamSpec, ...] = (
    ParamSpec("reasoning", "tau_e", "τe (expand)", 0.0, 1.0, 0.01, "Footprint expansion of initial regions"),
    _choice(
        "reasoning.tau_e_mode",
        "τe reading",
        "scale: footprint scaled by 1+τe about its centroid; buffer: grown by τe metres",
        ("scale", "buffer"),
    ),
    ParamSpec(
        "reasoning", "tau_p", "τp (m)", 0.0, 3.0, 0.05, "A chair region this close expands a table region"
    ),
    _choice(
        "reasoning.shape",
        "Region shape",
        "hull: the paper's hull of the initial regions; reach: table and chairs grown by a person's reach",
        ("hull", "reach"),
    ),
    ParamSpec(
        "reasoning", "reach", "Reach (m)", 0.0, 1.5, 0.05, "Shape 'reach': margin around table and chairs"
    ),
    ParamSpec(
        "reasoning",
        "unused_min_sweeps",
        "Unused after N sweeps",
        0,
        200,
        1,
        "A region observed in N sweeps with no person and no chair is unused and left out (0: off)",
    ),
    ParamSpec("reasoning", "dbscan_eps", "DBSCAN ε (m)", 0.05, 2.0, 0.05, "Chair clustering radius"),
    ParamSpec("reasoning", "dbscan_min_samples", "DBSCAN min", 1, 10, 1, "Chair clustering min samples"),
    ParamSpec("reasoning", "tau_d", "τd (m)", 0.0, 2.0, 0.05, "Chairs of one sweep closer than this are one"),
    ParamSpec(
        "table_rules",
        "max_normal_angle_deg",
        "Table tilt (°)",
        0.0,
        45.0,
        1.0,
        "Max normal angle from vertical",
    ),
    ParamSpec("table_rules", "min_height", "Table min h (m)", 0.0, 2.0, 0.05, "Minimum tabletop height"),
    ParamSpec("table_rules", "max_height", "Table max h (m)", 0.0, 2.5, 0.05, "Maximum tabletop height"),
    ParamSpec("table_rules", "min_area", "Table min area", 0.0, 4.0, 0.05, "Minimum tabletop area (m²)"),
    ParamSpec("density", "sigma2", "Density σ² (m²)", 0.05, 4.0, 0.05, "Variance of each person's Gaussian"),
    ParamSpec(
        "density",
        "near_tolerance",
        "Near tol. (m)",
        0.0,
        3.0,
        0.05,
        "A peak this close to a region is 'near'",
    ),
    # 3D verification: applied to the numbers stored with each detection (no perception re-run)
    ParamSpec(
        "verification",
        "max_range",
        "Verify range (m)",
        0.5,
        10.0,
        0.1,
        "Detections farther than this are rejected",
    ),
    ParamSpec(
        "verification",
        "person_min_top",
        "Person min top (m)",
        0.0,
        2.0,
        0.05,
        "A person's highest points reach at least this high (a seated head ≈ 1.1 m)",
    ),
    ParamSpec(
        "verification",
        "person_max_bottom",
        "Person max bottom (m)",
        0.0,
        2.0,
        0.05,
        "A person's lowest points are at most this high (feet, or a seat)",
    ),
    ParamSpec(
        "verification",
        "plane_max_rms",
        "Flat patch rms (m)",
        0.0,
        0.1,
        0.005,
        "A near-vertical patch this flat is a picture, window or screen, not a person",
    ),
    ParamSpec(
        "verification",
        "chair_max_top",
        "Chair max top (m)",
        0.5,
        3.0,
        0.05,
        "A chair's top is at most this high",
    ),
    ParamSpec(
        "verification",
        "chair_max_bottom",
        "Chair max bottom (m)",
        0.0,
        2.0,
        0.05,
        "A chair's lowest points are at most this high (unless a seat layer or an occluder)",
    ),
)
SPEC_BY_KEY: dict[str, ParamSpec] = {s.key: s for s in PARAM_SPECS}


def get_param(params: Params, key: str) -> Any:
    section, name = key.split(".")
    return getattr(getattr(params, section), name)


def with_param(params: Params, key: str, value: Any) -> Params:
    """A copy of ``params`` with one ``section.name`` changed (type kept, validated).

    A GUI control's value (a key of :data:`SPEC_BY_KEY`) must be one of its choices, or a finite
    number within its slider's [min, max] (an integer for an integer slider; ``3.0`` is 3); then
    every field is checked as in a parameter file. A bad value raises :class:`ParamsError`
    ``LABEL: section.name: what is wrong``; ``params`` itself never changes."""
    section, name = key.split(".")
    sub = getattr(params, section)
    spec = SPEC_BY_KEY.get(key)
    try:
        if spec is not None:
            kind = Literal[spec.choices] if spec.choices else (int if spec.is_int else float)
            value, problem = check_value(kind, {"ge": spec.min, "le": spec.max}, value)
            if problem is not None:
                raise ParamsError(f"{key}: {problem}")
        return dataclasses.replace(params, **{section: dataclasses.replace(sub, **{name: value})})
    except ParamsError as exc:
        raise ParamsError(f"{spec.label if spec is not None else key}: {exc}") from None


# ----------------------------------------------------------------------------------------------
# Layers (names shared by the scene and the panels)

LAYERS: tuple[tuple[str, str, bool], ...] = (
    ("map", "Map", True),
    ("cloud", "Cloud: current sweep", True),
    ("cloud_all", "Cloud: all sweeps", False),
    ("frusta", "Camera frusta", False),
    ("waypoints", "Waypoints", True),
    ("chairs", "Chair detections", False),
    ("clusters", "Chair clusters", True),
    ("tabletops", "Tabletops", True),
    ("initial", "Initial regions", False),
    ("regions", "Final regions", True),
    ("reference", "Reference regions", True),
    ("truth", "Truth references", False),  # only where the recording has a truth file
    ("people", "People", False),
    ("rejected", "Rejected detections", False),
    ("objects", "Office objects (COCO)", False),
    ("heatmap", "Density heatmap", False),
    ("peaks", "Density peaks", False),
    ("viewpoints", "Viewpoints", False),
    ("occupancy", "Occupancy now (predicted)", False),
)
