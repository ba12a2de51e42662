"""All parameters as frozen dataclasses with the paper's defaults.

The CLI, the app's sliders and the saved runs all read these. ``Params.to_json`` /
``Params.from_json`` round-trip a parameter file.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal


@dataclass(frozen=True)
class TableRules:
    """The paper's rules that make a horizontal plane a tabletop (applied to stored candidates)."""

    max_normal_angle_deg: float = 17.0
    min_height: float = 0.6
    max_height: float = 1.1
    min_area: float = 0.3


@dataclass(frozen=True)
class PerceptionParams:
    """Per-sweep perception. A change here invalidates the stored observations it produced."""

    voxel_size: float = 0.03
    """Downsampling of the fused map-frame cloud before RANSAC (m)."""
    ransac_distance: float = 0.02
    ransac_iterations: int = 300
    max_planes: int = 12
    min_plane_points: int = 150
    candidate_max_angle_deg: float = 30.0
    """Planes tilted less than this from horizontal are stored as candidates (rules filter later)."""
    cluster_distance: float = 0.08
    """Points of one plane closer than this are one connected piece (m)."""
    max_range: float = 5.0
    """Depth beyond this is ignored (m); the authors' system used 5 m."""
    detector_score_threshold: float = 0.4
    depth_stride: int = 2
    """Pixel stride when fusing depth into the cloud."""
    min_piece_points: int = 40
    """Connected plane pieces with fewer (voxel) points than this are not stored as candidates."""
    slab_half_width: float = 0.08
    """Half height of the slab around a height-histogram peak that plane RANSAC searches (m)."""
    lift_min_points: int = 30
    """A detection box needs at least this many usable depth pixels to be lifted to 3D."""
    detector_batch: int = 17
    """Frames per detector forward pass."""


@dataclass(frozen=True)
class ReasoningParams:
    """Algorithm 1 of the paper."""

    tau_d: float = 0.5
    """Chairs of one sweep closer than this are duplicates (m)."""
    dbscan_eps: float = 0.6
    dbscan_min_samples: int = 2
    tau_e: float = 0.1
    tau_e_mode: Literal["scale", "buffer"] = "scale"
    """'scale': footprint scaled by 1 + tau_e about its centroid; 'buffer': buffered by tau_e metres."""
    tau_p: float = 1.0
    """A chair region within this distance of a table region expands it (m)."""
    association: Literal["all", "nearest"] = "all"
    """'all': a chair region expands every table region within tau_p (the paper's reading);
    'nearest': only the nearest one."""


@dataclass(frozen=True)
class DensityParams:
    """People-density map and its peaks."""

    sigma2: float = 1.0
    resolution: float = 0.1
    peak_min_distance: float = 2.0
    peak_min_fraction: float = 0.2
    """A peak must reach this fraction of the map's maximum."""
    near_tolerance: float = 0.5
    """A peak outside a region but within this distance of one is 'near' (m)."""


@dataclass(frozen=True)
class Params:
    """Every parameter of hcviz."""

    perception: PerceptionParams = field(default_factory=PerceptionParams)
    table_rules: TableRules = field(default_factory=TableRules)
    reasoning: ReasoningParams = field(default_factory=ReasoningParams)
    density: DensityParams = field(default_factory=DensityParams)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def to_json(self, path: str | Path) -> None:
        from hcviz.io_util import atomic_write_text

        atomic_write_text(Path(path), json.dumps(self.to_dict(), indent=2))

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Params:
        sections = {f.name: f.type for f in dataclasses.fields(cls)}
        kwargs: dict[str, Any] = {}
        types = {"perception": PerceptionParams, "table_rules": TableRules,
                 "reasoning": ReasoningParams, "density": DensityParams}
        for key, value in data.items():
            if key not in sections:
                raise ValueError(f"unknown parameter section {key!r} (known: {', '.join(sections)})")
            sub = types[key]
            names = {f.name for f in dataclasses.fields(sub)}
            unknown = set(value) - names
            if unknown:
                raise ValueError(f"unknown parameter(s) in {key}: {', '.join(sorted(unknown))}")
            kwargs[key] = sub(**value)
        return cls(**kwargs)

    @classmethod
    def from_json(cls, path: str | Path) -> Params:
        path = Path(path)
        try:
            data = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise ValueError(f"{path}: not a parameter file ({exc})") from exc
        try:
            return cls.from_dict(data)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{path}: {exc}") from exc


DEFAULT_DETECTOR_WEIGHTS = Path(__file__).resolve().parents[1] / "assets" / "detector" / "weights.pt"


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
LIFTING_VERSION = 2
"""Bumped when the lifting of boxes to 3D changes (2: table tops in front of an object are passed
over): part of the perception cache key."""


def detector_identity(path: Path = DEFAULT_DETECTOR_WEIGHTS) -> str:
    """A short digest of the shipped detector weights ("none" when missing)."""
    try:
        st = path.stat()
    except OSError:
        return "none"
    return _weights_digest(path, st.st_mtime_ns, st.st_size)


def perception_hash(p: PerceptionParams) -> str:
    """Stable short hash of the perception parameters and the shipped detector's weights (stored
    with each sweep's rows): new weights or a changed parameter invalidate the cached rows."""
    blob = json.dumps({**dataclasses.asdict(p), "detector": detector_identity(), "decoding": DETECTOR_DECODING,
                       "lifting": LIFTING_VERSION},
                      sort_keys=True).encode()
    return hashlib.sha256(blob).hexdigest()[:16]
