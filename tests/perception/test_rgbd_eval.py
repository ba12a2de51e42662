"""``hcviz evaluate-detector --rgbd``: real RGB-D frames without a pose, phantoms before and after
the 3D verification (issue 14), and its one-line errors."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from hcviz.cli import main
from hcviz.errors import HcvizError
from hcviz.perception.rgbd_eval import load_depth, read_frames_file

REALDATA = Path(__file__).resolve().parents[3] / "shared" / "realdata" / "rgbd"
DEVSET = Path(__file__).resolve().parents[2] / "bench" / "rgbd_devset.json"


def test_depth_formats_decode_to_metres(tmp_path: Path) -> None:
    mm = np.array([[0, 1000], [2500, 65535]], np.uint16)
    Image.fromarray(mm).save(tmp_path / "mm.png")
    d = load_depth(tmp_path / "mm.png", "scale:1000")
    assert np.isnan(d[0, 0]) and d[0, 1] == pytest.approx(1.0) and d[1, 0] == pytest.approx(2.5)
    rotated = (((mm.astype(np.uint32) << 3) | (mm.astype(np.uint32) >> 13)) & 0xFFFF).astype(np.uint16)
    Image.fromarray(rotated).save(tmp_path / "sun.png")
    assert np.allclose(load_depth(tmp_path / "sun.png", "sunrgbd"), d, equal_nan=True)
    raw = np.array([[700, 2047]], "<u2")
    (tmp_path / "k.pgm").write_bytes(b"P5\n2 1\n65535\n" + raw.tobytes())
    k = load_depth(tmp_path / "k.pgm", "kinect-disparity")
    assert k[0, 0] == pytest.approx(351.3 / (1092.5 - 700)) and np.isnan(k[0, 1])


@pytest.mark.parametrize(
    ("frames", "message"),
    [
        ({"frames": []}, r"frames: must have at least 1 item \(got 0\)"),
        (
            {"frames": [{"color": "a.png", "depth": "b.png", "depth_format": "scale:1000"}]},
            r"frames\[0\].intrinsics: is missing",
        ),
        (
            {"frames": [{"color": "a.png", "depth": "b.png", "depth_format": "x", "intrinsics": [1, 2, 3]}]},
            r"frames\[0\].intrinsics: must have at least 4 items",
        ),
        (
            {
                "frames": [
                    {
                        "color": "a",
                        "depth": "b",
                        "depth_format": "x",
                        "intrinsics": [1, 1, 1, 1],
                        "people": -1,
                    }
                ]
            },
            r"frames\[0\].people: must be >= 0 \(got -1\)",
        ),
    ],
)
def test_bad_frames_file_is_one_line(tmp_path: Path, frames: dict, message: str) -> None:
    path = tmp_path / "frames.json"
    path.write_text(json.dumps(frames))
    with pytest.raises(HcvizError, match=message) as exc:
        read_frames_file(path)
    assert str(path) in str(exc.value) and "\n" not in str(exc.value)


def test_unknown_depth_format_and_truncated_pgm(tmp_path: Path) -> None:
    Image.fromarray(np.zeros((2, 2), np.uint16)).save(tmp_path / "d.png")
    with pytest.raises(HcvizError, match="unknown depth_format 'inches'"):
        load_depth(tmp_path / "d.png", "inches")
    with pytest.raises(HcvizError, match="scale must be a number"):
        load_depth(tmp_path / "d.png", "scale:0")
    (tmp_path / "t.pgm").write_bytes(b"P5\n4 4\n65535\n" + b"\x00" * 10)
    with pytest.raises(HcvizError, match="truncated PGM"):
        load_depth(tmp_path / "t.pgm", "kinect-disparity")


def test_cli_needs_photos_or_frames(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["evaluate-detector"]) == 2
    assert "--rgbd" in capsys.readouterr().err


def test_dev_frames_phantoms_drop_with_verification_and_real_chairs_stay(
    capsys: pytest.CaptureFixture[str],
) -> None:
    if not (REALDATA / "TUM_depth.png").exists():
        pytest.skip(f"the dev set's real RGB-D frames are not here ({REALDATA}; a clone without ../shared)")
    assert main(["evaluate-detector", "--rgbd", str(DEVSET), "--json"]) == 0
    res = json.loads(capsys.readouterr().out)["rgbd"]
    assert res["empty_frames"] == 3 and set(res["frames"]) == {"TUM", "SUN", "NYU"}
    p = res["phantom_people_per_empty_frame"]
    assert p["with_verification"] <= p["without_verification"] <= p["boxes"]
    # every kept person on a frame without people is a phantom; counted the same way here
    kept = sum(f["person"]["accepted"] for f in res["frames"].values())
    assert p["with_verification"] == pytest.approx(kept / 3)
    tum = res["frames"]["TUM"]
    # the two real office chairs of the TUM frame survive verification (README: 2 chairs)
    assert tum["chairs_true"] == 2 and tum["chair"]["accepted"] >= 1
    # the floor is found from the depth where the dataset says (1.7 m, 29° down)
    assert abs(tum["floor"]["height"] - 1.7) < 0.15
