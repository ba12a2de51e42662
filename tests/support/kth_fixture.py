"""Tests only: write sweeps as KTH/STRANDS metric rooms, the way the STRANDS code does.

Element names, attributes and nesting follow ``SemanticRoomXMLParser::saveRoomAsXML``
(strands_3d_mapping, ``semantic_map/include/semantic_map/room_xml_parser.hpp``); the clouds follow
``CloudMerge::subsampleIntermediateCloudFromImages`` (organised, camera optical frame, NaN where
there is no depth, ``rgb`` packed as ``r<<16 | g<<8 | b`` in a float) saved as
``pcl::io::savePCDFileBinary`` does. Numbers are written as ``QString::number`` writes them (6
significant digits) unless ``digits`` says otherwise.
"""

from __future__ import annotations

import time
import xml.etree.ElementTree as ET
from collections.abc import Iterable
from pathlib import Path

import numpy as np

from hcviz.geometry import CameraIntrinsics, matrix_to_quat_xyzw
from hcviz.recording.kth import format_boost_time
from hcviz.recording.types import Sweep


def cloud_from_frame(color: np.ndarray, depth: np.ndarray, intr: CameraIntrinsics) -> np.ndarray:
    """(H*W, 4) float32 x y z rgb of an organised cloud (camera optical frame)."""
    h, w = depth.shape
    u, v = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    z = np.where(np.isfinite(depth) & (depth > 0), depth, np.nan).astype(np.float32)
    x = ((u - np.float32(intr.cx)) * z / np.float32(intr.fx)).astype(np.float32)
    y = ((v - np.float32(intr.cy)) * z / np.float32(intr.fy)).astype(np.float32)
    c = color.astype(np.uint32)
    rgb = ((c[..., 0] << 16) | (c[..., 1] << 8) | c[..., 2]).astype(np.uint32).view(np.float32)
    return np.stack([x, y, z, rgb], axis=-1).reshape(-1, 4)


def write_pcd(
    path: Path,
    cloud: np.ndarray,
    width: int,
    height: int,
    *,
    mode: str = "binary",
    padded: bool = False,
    alpha: int = 0,
) -> None:
    """Write an x y z rgb cloud as PCD v0.7 (``binary``, ``ascii`` or ``binary_compressed`` with
    literal-only LZF). ``padded``: PCL's in-memory PointXYZRGB layout with ``_`` padding fields."""
    cloud = np.asarray(cloud, np.float32).copy()
    if alpha:
        bits = cloud[:, 3].view(np.uint32) | np.uint32(alpha << 24)
        cloud[:, 3] = bits.view(np.float32)
    n = width * height
    if padded:
        head = ["FIELDS x y z _ rgb _", "SIZE 4 4 4 4 4 4", "TYPE F F F U F U", "COUNT 1 1 1 1 1 3"]
    else:
        head = ["FIELDS x y z rgb", "SIZE 4 4 4 4", "TYPE F F F F", "COUNT 1 1 1 1"]
    text = (
        "\n".join(
            [
                "# .PCD v0.7 - Point Cloud Data file format",
                "VERSION 0.7",
                *head,
                f"WIDTH {width}",
                f"HEIGHT {height}",
                "VIEWPOINT 0 0 0 1 0 0 0",
                f"POINTS {n}",
                f"DATA {mode}",
            ]
        )
        + "\n"
    )
    if mode == "binary":
        if padded:
            rec = np.zeros((n, 8), np.float32)
            rec[:, :3], rec[:, 4] = cloud[:, :3], cloud[:, 3]
            body = rec.tobytes()
        else:
            body = cloud.tobytes()
    elif mode == "ascii":
        rows = []
        for x, y, z, rgb in cloud:
            bits = int(np.float32(rgb).view(np.uint32))
            rows.append(f"{x:.8g} {y:.8g} {z:.8g} {bits}")
        body = ("\n".join(rows) + "\n").encode().replace(b"nan", b"nan")
    elif mode == "binary_compressed":
        plain = b"".join(np.ascontiguousarray(cloud[:, j]).tobytes() for j in range(4))  # field by field
        comp = bytearray()
        for i in range(0, len(plain), 32):  # literal runs only: valid LZF
            chunk = plain[i : i + 32]
            comp.append(len(chunk) - 1)
            comp += chunk
        body = np.array([len(comp), len(plain)], "<u4").tobytes() + bytes(comp)
    else:
        raise ValueError(mode)
    path.write_bytes(text.encode() + body)


def _num(v: float, digits: int) -> str:
    return f"{float(v):.{digits}g}"


def _sub(parent: ET.Element, tag: str, text: str | None = None, **attrs: str) -> ET.Element:
    el = ET.SubElement(parent, tag, attrs)
    if text is not None:
        el.text = text
    return el


def write_room(
    folder: Path,
    sweep: Sweep,
    *,
    log_name: str,
    run_number: int,
    digits: int = 6,
    pcd_mode: str = "binary",
    padded: bool = False,
    registered: bool = False,
    xml_intrinsics: CameraIntrinsics | None = None,
) -> Path:
    """One ``room_M`` folder: ``room.xml`` + ``intermediate_cloudNNNN.pcd``. ``xml_intrinsics``:
    the camera parameters to write into the XML (default: the frame's own)."""
    folder.mkdir(parents=True, exist_ok=True)
    root = ET.Element("SemanticRoom")
    _sub(root, "RoomLogName", log_name)
    _sub(root, "RoomRunNumber", str(run_number))
    _sub(root, "RoomStringId", sweep.waypoint)
    _sub(root, "RoomLogStartTime", format_boost_time(sweep.start_ns))
    _sub(root, "RoomLogEndTime", format_boost_time(sweep.end_ns))
    _sub(root, "RoomCompleteCloud", filename="complete_cloud.pcd")
    _sub(root, "RoomInteriorCloud", filename="interior_cloud.pcd")
    _sub(root, "RoomDeNoisedCloud", filename="denoised_cloud.pcd")
    _sub(root, "Centroid", "0 0 0 0")
    _sub(root, "RoomTransform", " ".join(_num(v, digits) for v in np.eye(4).T.reshape(-1)) + " ")
    clouds = _sub(root, "RoomIntermediateClouds")
    T0_inv = np.linalg.inv(sweep.frames[0].T_map_camera)
    for i, f in enumerate(sweep.frames):
        name = f"intermediate_cloud{i:04d}.pcd"
        h, w = f.depth.shape
        write_pcd(
            folder / name,
            cloud_from_frame(f.color, f.depth, f.intrinsics),
            w,
            h,
            mode=pcd_mode,
            padded=padded,
        )
        el = _sub(clouds, "RoomIntermediateCloud", filename=name)
        tr = _sub(el, "RoomIntermediateCloudTransform")
        stamp = _sub(tr, "Stamp")
        _sub(stamp, "sec", str(f.stamp_ns // 1_000_000_000))
        _sub(stamp, "nsec", str(f.stamp_ns % 1_000_000_000))
        _sub(tr, "FrameId", "/map")
        _sub(tr, "ChildFrameId", "/" + f.camera_frame)
        tf = _sub(tr, "Transform")
        t = _sub(tf, "Translation")
        for a, v in zip("xyz", f.T_map_camera[:3, 3], strict=True):
            _sub(t, a, _num(v, digits))
        q = matrix_to_quat_xyzw(f.T_map_camera[:3, :3])
        r = _sub(tf, "Rotation")
        for a, v in zip("wxyz", (q[3], q[0], q[1], q[2]), strict=True):
            _sub(r, a, _num(v, digits))
        if registered:  # relative to the first camera, as the precalibrated sweep poses are
            rel = T0_inv @ f.T_map_camera
            qr = matrix_to_quat_xyzw(rel[:3, :3])
            attrs = {
                "Stamp_sec": str(f.stamp_ns // 1_000_000_000),
                "Stamp_nsec": str(f.stamp_ns % 1_000_000_000),
                "FrameId": "/map",
                "ChildFrameId": "/" + f.camera_frame,
            }
            attrs.update({f"Trans_{a}": _num(v, digits) for a, v in zip("xyz", rel[:3, 3], strict=True)})
            attrs.update({f"Rot_{a}": _num(v, digits) for a, v in zip("wxyz", (qr[3], *qr[:3]), strict=True)})
            _sub(el, "RoomIntermediateCloudTransformRegistered", **attrs)
        k = xml_intrinsics or f.intrinsics
        K = [k.fx, 0, k.cx, 0, k.fy, k.cy, 0, 0, 1]
        P = [k.fx, 0, k.cx, 0, 0, k.fy, k.cy, 0, 0, 0, 1, 0]
        _sub(
            el,
            "RoomIntermediateCameraParameters",
            width=str(k.width),
            height=str(k.height),
            distortion_model="plumb_bob",
            frame_id="/" + f.camera_frame,
            K="".join(_num(v, digits) + "," for v in K),
            D="0,0,0,0,0,",
            R="1,0,0,0,1,0,0,0,1,",
            P="".join(_num(v, digits) + "," for v in P),
        )
    path = folder / "room.xml"
    tree = ET.ElementTree(root)
    tree.write(path, encoding="UTF-8", xml_declaration=True)  # QXmlStreamWriter: one line, no indentation
    return path


def write_kth_rooms(sweeps: Iterable[Sweep], root: Path, **kw: object) -> list[Path]:
    """``root/YYYYMMDD/patrol_run_1/room_M/room.xml`` per sweep (M counts the day's rooms)."""
    out = []
    per_day: dict[str, int] = {}
    for s in sweeps:
        date = time.strftime("%Y%m%d", time.gmtime(s.start_ns // 1_000_000_000))
        m = per_day.get(date, 0)
        per_day[date] = m + 1
        folder = Path(root) / date / "patrol_run_1" / f"room_{m}"
        out.append(write_room(folder, s, log_name=f"{date}_patrol_run_1", run_number=m, **kw))  # type: ignore[arg-type]
    return out
