"""3D verification on the real RGB-D frames of the dev set (TUM, SUN, NYU in ../shared/realdata/rgbd).

    .venv/bin/python bench/bench_verify_real.py [--data ../shared/realdata/rgbd] [--detector builtin|onnx:PATH] [-v]

The frames have no pose: the floor is estimated from the depth
(:func:`hcviz.perception.verify.floor_pose_from_depth`: the large plane farthest below the camera)
and gives T_map_camera. The detector runs on the colour image; every box at or above the operating
threshold is lifted (:mod:`hcviz.perception.lifting`, as perception does) and verified with the
default :class:`~hcviz.params.VerificationParams`. Prints, per frame and in all, the person and
chair boxes lifted, and how many verification keeps. None of the three frames has a person in it,
so every person is a phantom; TUM has two real office chairs (and a globe, a false chair).

NYU's depth is not registered to the colour image (Kinect raw): the boxes are looked up in the depth
image with the depth camera's intrinsics, an approximation of a few pixels to ~20 at the borders.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
from PIL import Image

# (fx, fy, cx, cy) from ../shared/realdata/README.md
INTRINSICS = {
    "TUM": (535.4, 539.2, 320.1, 247.6),
    "SUN": (525.0, 525.0, 319.5, 239.5),
    "NYU": (582.6, 582.7, 313.0, 238.4),
}
TRUE_CHAIRS = {"TUM": 2, "SUN": 0, "NYU": 2}
"""Chairs in each frame by eye (the README)."""


def _pgm_u16(path: Path) -> np.ndarray:
    raw = path.read_bytes()
    fields, pos = [], 0
    while len(fields) < 4:  # P5 W H MAX, whitespace-separated, then one whitespace byte
        while raw[pos : pos + 1].isspace():
            pos += 1
        end = pos
        while not raw[end : end + 1].isspace():
            end += 1
        fields.append(raw[pos:end])
        pos = end
    w, h = int(fields[1]), int(fields[2])
    data = raw[pos + 1 : pos + 1 + 2 * w * h]
    # The README says big-endian (the PGM standard); this file's bytes are little-endian (Open3D's
    # test copy): big-endian reads give 95 % invalid raw values, little-endian 7 %.
    return np.frombuffer(data, dtype="<u2").reshape(h, w)


def load_frame(data: Path, name: str) -> tuple[np.ndarray, np.ndarray]:
    """(RGB uint8, depth float32 metres with NaN missing) of one dev-set frame."""
    if name == "TUM":
        rgb = np.asarray(Image.open(data / "TUM_color.png").convert("RGB"))
        raw = np.asarray(Image.open(data / "TUM_depth.png")).astype(np.float64)
        depth = raw / 5000.0
    elif name == "SUN":
        rgb = np.asarray(Image.open(data / "SUN_color.jpg").convert("RGB"))
        raw = np.asarray(Image.open(data / "SUN_depth.png")).astype(np.uint32)
        depth = (((raw >> 3) | (raw << 13)) & 0xFFFF).astype(np.float64) / 1000.0
    elif name == "NYU":
        rgb = np.asarray(Image.open(data / "NYU_color.ppm").convert("RGB"))
        raw = _pgm_u16(data / "NYU_depth.pgm").astype(np.float64)
        with np.errstate(divide="ignore"):
            depth = np.where(raw < 2047, 351.3 / (1092.5 - raw), np.nan)
    else:
        raise ValueError(name)
    depth = np.where(np.isfinite(depth) & (depth > 0), depth, np.nan).astype(np.float32)
    return rgb, depth


def intrinsics_of(name: str, shape: tuple[int, int]):
    from hcviz.geometry import CameraIntrinsics

    fx, fy, cx, cy = INTRINSICS[name]
    return CameraIntrinsics(shape[1], shape[0], fx, fy, cx, cy)


def run(data: Path, detector_spec: str = "builtin", verbose: bool = False) -> dict:
    from hcviz.params import PerceptionParams, VerificationParams
    from hcviz.perception.detector.plugins import load_detector_for
    from hcviz.perception.lifting import lift_box_explain
    from hcviz.perception.verify import decide, floor_pose_from_depth, measure_detection

    pp = PerceptionParams(detector=detector_spec)
    vp = VerificationParams()
    detector = load_detector_for(pp)
    out: dict = {"frames": {}}
    t_verify = 0.0
    n_verified = 0
    for name in ("TUM", "SUN", "NYU"):
        rgb, depth = load_frame(data, name)
        intr = intrinsics_of(name, depth.shape)
        T, floor = floor_pose_from_depth(depth, intr)
        row = {
            "floor": {k: round(v, 3) for k, v in floor.items()},
            "person": {"boxes": 0, "lifted": 0, "accepted": 0},
            "chair": {"boxes": 0, "lifted": 0, "accepted": 0},
            "detections": [],
        }
        for d in detector.detect(rgb, depth):
            if d.kind not in ("person", "chair") or d.score < pp.detector_score_threshold:
                continue
            row[d.kind]["boxes"] += 1
            lifted, why = lift_box_explain(d.box, depth, intr, T, d.kind, pp)
            entry = {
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
        out["frames"][name] = row
        if verbose:
            print(name, json.dumps(row["floor"]))
            for e in row["detections"]:
                print("  ", json.dumps(e))
    frames = out["frames"].values()
    n = len(out["frames"])
    out["phantom_people_per_frame"] = {
        "boxes": sum(f["person"]["boxes"] for f in frames) / n,
        "without_verification": sum(f["person"]["lifted"] for f in frames) / n,
        "with_verification": sum(f["person"]["accepted"] for f in frames) / n,
    }
    out["chairs"] = {
        k: {"true": TRUE_CHAIRS[k], "lifted": f["chair"]["lifted"], "accepted": f["chair"]["accepted"]}
        for k, f in out["frames"].items()
    }
    out["verify_ms_per_detection"] = 1000 * t_verify / max(1, n_verified)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=Path(__file__).resolve().parents[2] / "shared/realdata/rgbd")
    ap.add_argument("--detector", default="builtin")
    ap.add_argument("-v", "--verbose", action="store_true", help="every detection with its numbers")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    if not (a.data / "TUM_depth.png").exists():
        raise SystemExit(f"{a.data}: no dev-set RGB-D frames (TUM_depth.png missing)")
    res = run(a.data, a.detector, a.verbose)
    if a.json:
        print(json.dumps(res, indent=1))
        return
    for name, f in res["frames"].items():
        print(
            f"{name}: floor {f['floor']['height']:.2f} m below the camera, tilt {f['floor']['tilt_deg']:.0f}°; "
            f"person boxes {f['person']['boxes']}, lifted {f['person']['lifted']}, kept {f['person']['accepted']}; "
            f"chair boxes {f['chair']['boxes']}, lifted {f['chair']['lifted']}, kept {f['chair']['accepted']} "
            f"(true chairs {TRUE_CHAIRS[name]})"
        )
        for e in f["detections"]:
            if "accepted" in e:
                print(
                    f"    {e['kind']:6s} {e['score']:.2f} {e['box']} -> "
                    f"{'kept' if e['accepted'] else 'rejected: ' + e['reason']}"
                )
    p = res["phantom_people_per_frame"]
    print(
        f"phantom people per empty frame: {p['boxes']:.2f} boxes, {p['without_verification']:.2f} lifted "
        f"(without verification), {p['with_verification']:.2f} with verification"
    )
    print(f"verification: {res['verify_ms_per_detection']:.2f} ms per detection")


if __name__ == "__main__":
    main()
