"""Phantoms and kept chairs on real RGB-D frames without a pose (``hcviz evaluate-detector --rgbd``).

A frames file (JSON) lists the frames::

    {"frames": [{"name": "TUM", "color": "TUM_color.png", "depth": "TUM_depth.png",
                 "depth_format": "scale:5000", "intrinsics": [535.4, 539.2, 320.1, 247.6],
                 "people": 0, "chairs": 2}, ...]}

Paths are relative to the file (or to its optional top-level ``"root"`` folder, itself relative
to the file). ``depth_format``: ``scale:S`` (16-bit image, metres = raw / S;
``scale:1000`` for millimetres), ``sunrgbd`` (16-bit millimetres rotated by 3 bits, SUN RGB-D),
``kinect-disparity`` (raw Kinect disparity, NYU Depth v2 raw: metres = 351.3 / (1092.5 − raw),
raw ≥ 2047 invalid; PGM or 16-bit PNG), ``npy`` (float metres). ``people`` / ``chairs``: how many
are really in the frame (optional; a frame with ``people: 0`` counts its person detections as
phantoms). Intrinsics are those of the depth image; a depth image that is not registered to the
colour image is looked up with them (an approximation of a few pixels).

The frames have no pose: the floor is estimated from the depth
(:func:`hcviz.perception.verify.floor_pose_from_depth`) and gives T_map_camera. Every box at or
above the operating threshold is lifted as perception lifts it and checked by the 3D verification.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any, NotRequired, TypedDict, cast

import numpy as np

from hcviz.errors import HcvizError
from hcviz.geometry import CameraIntrinsics
from hcviz.inputs import Either, Num, Obj, Seq, Text, read_json
from hcviz.params import PerceptionParams, VerificationParams
from hcviz.perception.detector.base import Detector

DEPTH_FORMATS = ("scale:S", "sunrgbd", "kinect-disparity", "npy")


def _pgm_u16(path: Path) -> np.ndarray:
    """A 16-bit binary PGM (P5). Open3D's test copy of the NYU frame is little-endian although
    the PGM standard says big-endian: the byte order that gives fewer invalid values wins."""
    raw = path.read_bytes()
    fields: list[bytes] = []
    pos = 0
    while len(fields) < 4:  # P5 W H MAX, whitespace-separated, then one whitespace byte
        while raw[pos : pos + 1].isspace():
            pos += 1
        end = pos
        while end < len(raw) and not raw[end : end + 1].isspace():
            end += 1
        fields.append(raw[pos:end])
        pos = end
        if pos >= len(raw):
            raise HcvizError(f"{path}: not a 16-bit PGM (header ends early)")
    if fields[0] != b"P5":
        raise HcvizError(f"{path}: not a binary PGM (magic {fields[0]!r})")
    w, h = int(fields[1]), int(fields[2])
    data = raw[pos + 1 : pos + 1 + 2 * w * h]
    if len(data) != 2 * w * h:
        raise HcvizError(f"{path}: truncated PGM ({len(data)} of {2 * w * h} bytes)")
    little, big = (np.frombuffer(data, dtype=d).reshape(h, w) for d in ("<u2", ">u2"))
    return little if (little >= 2047).mean() <= (big >= 2047).mean() else big


def load_depth(path: Path, depth_format: str) -> np.ndarray:
    """Depth in metres (float32, NaN where missing) of one image in ``depth_format``."""
    from PIL import Image

    try:
        if depth_format == "npy":
            depth = np.load(path).astype(np.float64)
        elif depth_format == "kinect-disparity":
            raw = (_pgm_u16(path) if path.suffix.lower() == ".pgm" else np.asarray(Image.open(path))).astype(
                np.float64
            )
            with np.errstate(divide="ignore"):
                depth = np.where(raw < 2047, 351.3 / (1092.5 - raw), np.nan)
        else:
            raw_i = np.asarray(Image.open(path))
            if raw_i.ndim != 2 or raw_i.dtype not in (np.uint16, np.int32, np.uint32, np.int16):
                raise HcvizError(
                    f"{path}: depth must be a 16-bit one-channel image, got {raw_i.dtype} {raw_i.shape}"
                )
            if depth_format == "sunrgbd":
                r = raw_i.astype(np.uint32)
                depth = (((r >> 3) | (r << 13)) & 0xFFFF).astype(np.float64) / 1000.0
            elif depth_format.startswith("scale:"):
                try:
                    scale = float(depth_format.split(":", 1)[1])
                except ValueError:
                    scale = float("nan")
                if not (np.isfinite(scale) and scale > 0):
                    raise HcvizError(f"{path}: depth_format {depth_format!r}: the scale must be a number > 0")
                depth = raw_i.astype(np.float64) / scale
            else:
                raise HcvizError(
                    f"{path}: unknown depth_format {depth_format!r} (one of {', '.join(DEPTH_FORMATS)})"
                )
    except OSError as exc:
        raise HcvizError(f"{path}: cannot read the depth image ({exc})") from None
    return np.where(np.isfinite(depth) & (depth > 0), depth, np.nan).astype(np.float32)


_FRAME = Obj(
    {
        "color": Text(),
        "depth": Text(),
        "depth_format": Text(100),
        "intrinsics": Seq(Num(gt=0), min_len=4, max_len=4),
        "people": Num(ge=0, integer=True),
        "chairs": Num(ge=0, integer=True),
        "name": Either((Text(200), Num())),
    },
    required=("color", "depth", "depth_format", "intrinsics"),
)
FRAMES_SPEC = Obj({"frames": Seq(_FRAME, min_len=1, max_len=100_000), "root": Text()}, required=("frames",))
"""A frames file (the module docstring): ``intrinsics`` ``[fx, fy, cx, cy]`` all > 0, counts >= 0."""
MAX_FRAMES_FILE_BYTES = 16 << 20


class RGBDFrame(TypedDict):
    """One frame of a frames file as :func:`read_frames_file` gives it (``base``: the folder its
    paths are relative to; ``name``: its own or the colour file's stem)."""

    color: str
    depth: str
    depth_format: str
    intrinsics: list[float]
    people: NotRequired[int]
    chairs: NotRequired[int]
    name: str
    base: Path


def read_frames_file(path: Path) -> list[RGBDFrame]:
    """The frames of a frames file, read and checked as :data:`FRAMES_SPEC` (one line naming the
    file and the field)."""
    path = Path(path)
    doc = read_json(path, what="an RGB-D frames file", max_bytes=MAX_FRAMES_FILE_BYTES, spec=FRAMES_SPEC)
    base = (path.parent / doc.get("root", ".")).resolve()
    frames = [{**f, "name": str(f.get("name", Path(f["color"]).stem)), "base": base} for f in doc["frames"]]
    return cast(list[RGBDFrame], frames)  # shaped as FRAMES_SPEC, checked by read_json


def evaluate_rgbd_frames(
    frames_file: Path,
    detector_spec: str = "builtin",
    *,
    perception: PerceptionParams | None = None,
    verification: VerificationParams | None = None,
    detector: Detector | None = None,
) -> dict[str, object]:
    """``detector``: an object to use instead of loading ``detector_spec`` (e.g. weights not shipped).

    Per frame and in all: the person and chair boxes at the threshold, how many lift to 3D, how
    many the verification keeps (with reasons); phantom people per frame without people, before
    and after verification; chairs kept against the true count."""
    from PIL import Image

    from hcviz.perception.detector.plugins import load_detector_for
    from hcviz.perception.lifting import lift_box_explain
    from hcviz.perception.relabel import decide
    from hcviz.perception.verify import floor_pose_from_depth, measure_detection

    pp = perception or PerceptionParams(detector=detector_spec)
    if perception is not None and detector_spec != pp.detector:
        from dataclasses import replace

        pp = replace(pp, detector=detector_spec)
    vp = verification or VerificationParams()
    frames = read_frames_file(frames_file)
    if detector is None:
        detector = load_detector_for(pp)
    out: dict[str, Any] = {"detector": detector_spec, "frames": {}}
    t_verify, n_verified = 0.0, 0
    for f in frames:
        base: Path = f["base"]
        try:
            rgb = np.asarray(Image.open(base / f["color"]).convert("RGB"))
        except OSError as exc:
            raise HcvizError(f"{base / f['color']}: cannot read the colour image ({exc})") from None
        depth = load_depth(base / f["depth"], f["depth_format"])
        fx, fy, cx, cy = (float(v) for v in f["intrinsics"])
        intr = CameraIntrinsics(depth.shape[1], depth.shape[0], fx, fy, cx, cy)
        T, floor = floor_pose_from_depth(depth, intr)
        row: dict[str, Any] = {
            "floor": {k: round(v, 3) for k, v in floor.items()},
            "people_true": f.get("people"),
            "chairs_true": f.get("chairs"),
            "person": {"boxes": 0, "lifted": 0, "accepted": 0},
            "chair": {"boxes": 0, "lifted": 0, "accepted": 0},
            "detections": [],
        }
        for d in detector.detect(rgb, depth):
            if d.kind not in ("person", "chair") or d.score < pp.detector_score_threshold:
                continue
            row[d.kind]["boxes"] += 1
            lifted, why = lift_box_explain(d.box, depth, intr, T, d.kind, pp)
            entry: dict[str, Any] = {
                "kind": d.kind,
                "score": round(float(d.score), 3),
                "box": [round(float(v)) for v in d.box],
            }
            if lifted is None:
                entry["not_lifted"] = why
            else:
                row[d.kind]["lifted"] += 1
                t = time.perf_counter()
                stats = measure_detection(d.box, depth, intr, T, d.kind, range_m=lifted.range_m)
                ok, reason = decide(d.kind, stats, vp)
                t_verify += time.perf_counter() - t
                n_verified += 1
                row[d.kind]["accepted"] += int(ok)
                entry.update(accepted=ok, reason=reason, stats={k: round(v, 3) for k, v in stats.items()})
            row["detections"].append(entry)
        out["frames"][f["name"]] = row
    empty = [r for r in out["frames"].values() if r["people_true"] == 0]
    n = max(1, len(empty))
    out["empty_frames"] = len(empty)
    out["phantom_people_per_empty_frame"] = (
        {
            "boxes": sum(r["person"]["boxes"] for r in empty) / n,
            "without_verification": sum(r["person"]["lifted"] for r in empty) / n,
            "with_verification": sum(r["person"]["accepted"] for r in empty) / n,
        }
        if empty
        else None
    )
    out["chairs"] = {
        name: {"true": r["chairs_true"], "lifted": r["chair"]["lifted"], "accepted": r["chair"]["accepted"]}
        for name, r in out["frames"].items()
    }
    out["verify_ms_per_detection"] = round(1000 * t_verify / max(1, n_verified), 3)
    return out
