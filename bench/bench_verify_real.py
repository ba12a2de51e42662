"""3D verification on the real RGB-D frames of the dev set (TUM, SUN, NYU in ../shared/realdata/rgbd).

    .venv/bin/python bench/bench_verify_real.py [--frames bench/rgbd_devset.json] [--detector builtin|onnx:PATH] [-v] [--json]

The same as ``hcviz evaluate-detector --rgbd bench/rgbd_devset.json`` (:mod:`hcviz.perception.rgbd_eval`:
the floor estimated from the depth gives the pose; every box at the operating threshold is lifted
and verified with the default :class:`~hcviz.params.VerificationParams`), with every detection's
numbers under ``-v`` and the verification's cost per detection. None of the three frames has a
person in it, so every person is a phantom; TUM has two real office chairs (and a globe, a false
chair), NYU two wooden chairs about 4 m away. NYU's depth is not registered to the colour image.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

FRAMES = Path(__file__).resolve().parent / "rgbd_devset.json"


def main() -> None:
    from hcviz.perception.rgbd_eval import evaluate_rgbd_frames

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=Path, default=FRAMES)
    ap.add_argument("--detector", default="builtin")
    ap.add_argument("-v", "--verbose", action="store_true", help="every detection with its numbers")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    if (
        not (Path(__file__).resolve().parents[2] / "shared/realdata/rgbd/TUM_depth.png").exists()
        and a.frames == FRAMES
    ):
        raise SystemExit("../shared/realdata/rgbd: no dev-set RGB-D frames (TUM_depth.png missing)")
    res = evaluate_rgbd_frames(a.frames, a.detector)
    if a.json:
        print(json.dumps(res, indent=1))
        return
    for name, f in res["frames"].items():
        print(
            f"{name}: floor {f['floor']['height']:.2f} m below the camera, tilt {f['floor']['tilt_deg']:.0f}°; "
            f"person boxes {f['person']['boxes']}, lifted {f['person']['lifted']}, kept {f['person']['accepted']}; "
            f"chair boxes {f['chair']['boxes']}, lifted {f['chair']['lifted']}, kept {f['chair']['accepted']} "
            f"(true chairs {f['chairs_true']})"
        )
        for e in f["detections"]:
            if a.verbose or "accepted" in e:
                verdict = (
                    "kept" if e.get("accepted") else "rejected: " + e.get("reason", e.get("not_lifted", ""))
                )
                print(f"    {e['kind']:6s} {e['score']:.2f} {e['box']} -> {verdict}")
                if a.verbose and "stats" in e:
                    print(f"        {json.dumps(e['stats'])}")
    p = res["phantom_people_per_empty_frame"]
    print(
        f"phantom people per empty frame: {p['boxes']:.2f} boxes, {p['without_verification']:.2f} lifted "
        f"(without verification), {p['with_verification']:.2f} with verification"
    )
    print(f"verification: {res['verify_ms_per_detection']:.2f} ms per detection")


if __name__ == "__main__":
    main()
