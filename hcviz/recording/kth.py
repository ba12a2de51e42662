"""Read KTH/STRANDS metric-room sweeps (``room.xml`` + ``intermediate_cloud*.pcd``) as a recording.

The format, as the STRANDS code writes and reads it (strands-project/strands_3d_mapping):

* ``semantic_map/include/semantic_map/room_xml_parser.hpp`` (``SemanticRoomXMLParser::saveRoomAsXML``
  writes ``room.xml``, ``loadRoomFromXML``/``parseRoomIntermediateCloudNode`` read it back);
* ``metaroom_xml_parser/include/metaroom_xml_parser/simple_xml_parser.h`` (``SimpleXMLParser``, the
  light reader users load the KTH data with; its ``createRGBandDepthFromPC`` turns an intermediate
  cloud into a 640x480 RGB image and a depth image of ``z``, the reading used here too);
* ``cloud_merge/include/cloud_merge/cloud_merge_node.h`` (``controlCallback``: what each value is at
  capture) and ``cloud_merge/include/cloud_merge/cloud_merge.h``
  (``subsampleIntermediateCloudFromImages``: how an intermediate cloud is built);
* ``semantic_map/include/semantic_map/room.hpp`` and ``room_utilities.h`` (the registered transforms).

Layout. ``ROOT/DATE/patrol_run_N/room_M/room.xml`` (``saveRoomAsXML``: ``RoomLogName`` is
``DATE_patrol_run_N``, ``M`` the ``RoomRunNumber``); the intermediate clouds sit beside it. A
recording here is any folder holding room folders at any depth; each ``room.xml`` is one sweep.

``room.xml`` (QXmlStreamWriter, root ``<SemanticRoom>``; numbers by ``QString::number``, i.e. 6
significant digits):

* ``RoomLogName``, ``RoomRunNumber``, ``RoomStringId`` (the topological waypoint, from
  ``/current_node``: the sweep's waypoint here);
* ``RoomLogStartTime`` / ``RoomLogEndTime``: ``boost::posix_time::to_simple_string`` of
  ``ros::Time::now().toBoost()`` at ``start_sweep``/``end_sweep``, e.g. ``2014-Aug-13 10:23:45.123456``
  (UTC; the fraction only when non-zero): the sweep's start and end;
* ``RoomCompleteCloud``/``RoomInteriorCloud``/``RoomDeNoisedCloud``/``RoomDynamicClusters``
  (``filename`` attributes), ``Centroid``, ``RoomTransform``: merged products, **ignored** (hcviz
  fuses the frames itself);
* ``RoomIntermediateClouds`` with one ``RoomIntermediateCloud filename="intermediate_cloud%04d.pcd"``
  per pan-tilt position (an empty filename when the robot did not save the clouds; a filename with
  a ``/`` is a path as recorded, else relative to the room folder), holding

  - ``RoomIntermediateCloudTransform``: ``Stamp/{sec,nsec}``, ``FrameId``, ``ChildFrameId``,
    ``Transform/Translation/{x,y,z}``, ``Transform/Rotation/{w,x,y,z}`` — the
    ``tf::StampedTransform`` of ``lookupTransform("/map", cloud.header.frame_id, cloud stamp)``,
    i.e. **T_map_camera** (maps camera-frame points into ``/map``), ``FrameId = /map``,
    ``ChildFrameId`` = the camera optical frame, ``Stamp`` = the capture time (the depth image's);
  - ``RoomIntermediateCloudTransformRegistered`` (optional; attributes ``Stamp_sec``, ``Stamp_nsec``,
    ``FrameId``, ``ChildFrameId``, ``Trans_x/y/z``, ``Rot_w/x/y/z``): a precalibrated sweep pose
    *relative to the first camera pose* (``rebuildRegisteredCloud`` merges cloud i by it and then
    moves the result by the first cloud's map transform), so its map pose is
    ``T_map_camera[0] · T_registered[i]``;
  - ``RoomIntermediateCameraParameters`` (attributes ``width``, ``height``, ``distortion_model``,
    ``frame_id``, ``K``/``D``/``R``/``P`` as comma-separated lists with a trailing comma): the
    CameraInfo of the **depth** topic at capture (``m_IntermediateFilteredDepthCamInfo``, by default
    ``/head_xtion/depth/camera_info``), while the cloud was built with the **colour** camera's
    ``K``; an all-zero ``K`` when none was known;
  - ``RoomIntermediateRoomCameraParametersCorrected`` (optional, same attributes): corrected
    parameters for the registered sweep; **ignored**;

* ``RoomIntermediateImages``/``IntermediatePosition`` (optional raw ``rgb_image_*``/``depth_image_*``
  PNGs): **ignored** (the clouds carry the same pixels, filtered).

``intermediate_cloud%04d.pcd`` (``pcl::io::savePCDFileBinary`` of ``pcl::PointXYZRGB``): an
*organised* cloud (``WIDTH`` x ``HEIGHT`` = the depth image, 640x480 on the Xtion) in the camera
optical frame (z forward), one point per pixel in row-major order, ``x = (u - cx)·z/fx``,
``y = (v - cy)·z/fy``, ``z`` = the median depth of the images taken at that position (metres),
NaN x/y/z where there was no depth, ``rgb`` = a float whose bits are ``r<<16 | g<<8 | b``.

What hcviz makes of it (:class:`KTHRoomsReader`): each room folder is one :class:`Sweep`
(``sweep_id`` = rank of the room by start time, then path; ``waypoint`` = ``RoomStringId``; start
and end = the log times, else the cloud stamps), each intermediate cloud one :class:`Frame`:
colour (H, W, 3) uint8 from ``rgb``; depth (H, W) float32 metres = the cloud's ``z`` (NaN where
missing or not positive); ``T_map_camera`` from ``RoomIntermediateCloudTransform`` (or, with
``registered=True`` and registered transforms on every cloud, the registered pose above);
``stamp_ns`` from its ``Stamp`` (else spread over the sweep). Intrinsics: fitted to the organised
cloud itself (``u = fx·x/z + cx`` over its valid pixels, exact for the clouds ``cloud_merge``
writes), because the XML's are the depth camera's and may not be the ones the cloud was built
with; the XML values are used when they agree with the fit (within 0.5 % and 0.5 px) or when the
cloud has too few valid pixels to fit; a disagreement is noted in ``Sweep.warnings``. A cloud
that is not organised (``HEIGHT 1``, e.g. voxel-filtered point-cloud input) is rasterised through
the XML intrinsics into a ``width`` x ``height`` image (nearest point per pixel).

PCD is read by this module's own parser (``DATA ascii``, ``binary`` and ``binary_compressed``
with its LZF, any field layout including ``_`` padding, ``rgb``/``rgba`` as ``F`` or ``U``):
Open3D's readers drop the organised layout (and the NaNs, by default), which the depth image
needs. ``VIEWPOINT`` is ignored (STRANDS clouds keep it at identity).

Bad input: a ``room.xml`` that does not parse or has neither times nor stamps is one line in
:meth:`KTHRoomsReader.unaccounted_damage` (it has no place in the sweep index); a listed PCD
that is missing, truncated, not a PCD, without x y z, or of another size than its camera
parameters costs only its frame, as in STRANDS' ``SimpleXMLParser`` (a warning naming the file,
on stderr and in ``Sweep.warnings``); a room none of whose clouds can be read is unreadable (one
line naming its ``room.xml`` in :attr:`KTHRoomsReader.unreadable`); the other rooms are read. There is no occupancy map in
metric rooms: :meth:`KTHRoomsReader.read_map` returns None.
"""

from __future__ import annotations

import calendar
import math
import os
import re
import sys
import xml.etree.ElementTree as ET
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, cast

import numpy as np

from hcviz.errors import RecordingError
from hcviz.geometry import CameraIntrinsics, quat_xyzw_to_matrix
from hcviz.recording.types import CAMERA_OPTICAL_FRAME, MAP_FRAME, Frame, OccupancyMap, Sweep, SweepInfo

ROOM_XML = "room.xml"
MAX_XML_BYTES = 64 * 1024 * 1024
MAX_PCD_HEADER_LINES = 64

_MONTHS = {
    m: i
    for i, m in enumerate(
        ["jan", "feb", "mar", "apr", "may", "jun", "jul", "aug", "sep", "oct", "nov", "dec"], start=1
    )
}
_TIME_RE = re.compile(
    r"^\s*(\d{4})[-/]?([A-Za-z]{3}|\d{1,2})[-/]?(\d{1,2})[ T](\d{1,2}):?(\d{2}):?(\d{2})(?:[.,](\d{1,9}))?\s*(?:Z|UTC)?\s*$"
)


def parse_boost_time(text: str | None) -> int | None:
    """ns since the epoch (UTC) of a ``boost::posix_time::to_simple_string`` time
    (``2014-Aug-13 10:23:45.123456``; ISO forms such as ``2014-08-13T10:23:45`` too), or None
    (empty, ``not-a-date-time``, unparseable)."""
    if not text:
        return None
    m = _TIME_RE.match(text)
    if m is None:
        return None
    year, mon, day, hh, mm, ss, frac = m.groups()
    month = _MONTHS.get(mon.lower()) if mon.isalpha() else int(mon)
    if month is None or not 1 <= month <= 12:
        return None
    try:
        secs = calendar.timegm((int(year), month, int(day), int(hh), int(mm), int(ss), 0, 0, 0))
    except (ValueError, OverflowError):
        return None
    ns = int((frac or "").ljust(9, "0")[:9] or 0)
    return secs * 1_000_000_000 + ns


def format_boost_time(ns: int) -> str:
    """The ``to_simple_string`` form of a time (microseconds, fraction only when non-zero)."""
    import time as _time

    secs, rem = divmod(int(ns), 1_000_000_000)
    t = _time.gmtime(secs)
    month = list(_MONTHS)[t.tm_mon - 1].capitalize()
    out = f"{t.tm_year:04d}-{month}-{t.tm_mday:02d} {t.tm_hour:02d}:{t.tm_min:02d}:{t.tm_sec:02d}"
    us = rem // 1000
    return out + (f".{us:06d}" if us else "")


# -- PCD -------------------------------------------------------------------------------------


@dataclass
class PCDCloud:
    """A PCD file's points: ``xyz`` (N, 3) float32 and ``rgb`` (N, 3) uint8 or None, N = W x H."""

    width: int
    height: int
    xyz: np.ndarray
    rgb: np.ndarray | None

    @property
    def organised(self) -> bool:
        return self.height > 1


_PCD_TYPES = {
    ("F", 4): "<f4",
    ("F", 8): "<f8",
    ("U", 1): "<u1",
    ("U", 2): "<u2",
    ("U", 4): "<u4",
    ("U", 8): "<u8",
    ("I", 1): "<i1",
    ("I", 2): "<i2",
    ("I", 4): "<i4",
    ("I", 8): "<i8",
}


def lzf_decompress(data: bytes, out_len: int) -> bytes:
    """LZF (liblzf, as PCL's ``binary_compressed`` uses it) into exactly ``out_len`` bytes."""
    out = bytearray()
    i, n = 0, len(data)
    while i < n:
        ctrl = data[i]
        i += 1
        if ctrl < 32:  # a literal run of ctrl + 1 bytes
            ln = ctrl + 1
            if i + ln > n:
                raise ValueError("LZF literal run past the end of the data")
            out += data[i : i + ln]
            i += ln
        else:  # a back reference
            ln = ctrl >> 5
            if ln == 7:
                if i >= n:
                    raise ValueError("LZF reference past the end of the data")
                ln += data[i]
                i += 1
            if i >= n:
                raise ValueError("LZF reference past the end of the data")
            ref = len(out) - ((ctrl & 0x1F) << 8) - data[i] - 1
            i += 1
            ln += 2
            if ref < 0:
                raise ValueError("LZF reference before the start of the output")
            if ref + ln <= len(out):
                out += out[ref : ref + ln]
            else:  # an overlapping copy repeats the last len(out) - ref bytes
                pat = bytes(out[ref:])
                out += (pat * (ln // len(pat) + 1))[:ln]
        if len(out) > out_len:
            raise ValueError(f"LZF data decompress to more than the {out_len} bytes announced")
    if len(out) != out_len:
        raise ValueError(f"LZF data decompress to {len(out)} bytes, {out_len} announced")
    return bytes(out)


def _rgb_bits(values: np.ndarray) -> np.ndarray:
    """(N,) packed rgb/rgba field → (N, 3) uint8 (r, g, b)."""
    if values.dtype == np.float32:
        bits = values.view(np.uint32)
    elif values.dtype == np.float64:  # ascii: parsed as float64, the bits are float32's
        bits = values.astype(np.float32).view(np.uint32)
    else:
        bits = values.astype(np.uint32)
    return np.stack([(bits >> 16) & 255, (bits >> 8) & 255, bits & 255], axis=-1).astype(np.uint8)


def read_pcd(path: str | os.PathLike[str]) -> PCDCloud:
    """Read a PCD file (ascii, binary or binary_compressed) keeping its organised layout and
    NaNs. Raises RecordingError (one line naming the file) when it is not a PCD hcviz can use."""
    path = Path(path)
    if path.exists() and not path.is_file():  # a FIFO or a device would block or never end
        raise RecordingError(f"{path}: not a point cloud file (not a regular file)")
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise RecordingError(f"{path}: missing point cloud file") from None
    except OSError as e:
        raise RecordingError(f"{path}: cannot read the point cloud ({e.strerror or e})") from None
    try:
        return _parse_pcd(raw)
    except RecordingError as e:
        raise RecordingError(f"{path}: {e}") from None
    except (ValueError, IndexError, KeyError, TypeError) as e:
        raise RecordingError(f"{path}: not a usable PCD file ({e})") from None


def _parse_pcd(raw: bytes) -> PCDCloud:
    header: dict[str, list[str]] = {}
    pos = 0
    for _ in range(MAX_PCD_HEADER_LINES):
        end = raw.find(b"\n", pos)
        if end < 0:
            raise RecordingError(
                "not a PCD file (no DATA line in its header)" if header else "empty or not a PCD file"
            )
        line = raw[pos:end].decode("ascii", "replace").strip()
        pos = end + 1
        if not line or line.startswith("#"):
            continue
        key, *vals = line.split()
        header[key.upper()] = vals
        if key.upper() == "DATA":
            break
    else:
        raise RecordingError("not a PCD file (no DATA line in its header)")
    if "FIELDS" not in header:
        raise RecordingError("not a PCD file (no FIELDS line)")
    names = header["FIELDS"]
    k = len(names)
    sizes = [int(s) for s in header.get("SIZE", ["4"] * k)]
    types = [t.upper() for t in header.get("TYPE", ["F"] * k)]
    counts = [int(c) for c in header.get("COUNT", ["1"] * k)]
    if not (len(sizes) == len(types) == len(counts) == k):
        raise RecordingError(
            f"FIELDS, SIZE, TYPE and COUNT disagree ({k}, {len(sizes)}, {len(types)}, {len(counts)} entries)"
        )
    width = int(header.get("WIDTH", ["0"])[0])
    height = int(header.get("HEIGHT", ["1"])[0])
    points = int(header.get("POINTS", [str(width * height)])[0])
    if width <= 0 or height <= 0 or points != width * height:
        raise RecordingError(f"bad size (WIDTH {width}, HEIGHT {height}, POINTS {points})")
    for name in ("x", "y", "z"):
        if name not in names:
            raise RecordingError(f"no '{name}' field (fields: {' '.join(names)})")
    mode = (header["DATA"] or ["?"])[0].lower()
    dtype_fields: list[tuple[str, str] | tuple[str, str, tuple[int]]] = []
    for j, (name, size, typ, count) in enumerate(zip(names, sizes, types, counts, strict=True)):
        code = _PCD_TYPES.get((typ, size))
        if code is None:
            raise RecordingError(f"field '{name}' has an unknown type {typ}{size}")
        fname = name if name != "_" else f"_pad{j}"
        dtype_fields.append((fname, code) if count == 1 else (fname, code, (count,)))
    dt = np.dtype(dtype_fields)
    # a structured dtype: its names and fields are set
    field_names = cast(tuple[str, ...], dt.names)
    fields = cast(Mapping[str, tuple[np.dtype[Any], int]], dt.fields)
    body = raw[pos:]
    if mode == "binary":
        need = points * dt.itemsize
        if len(body) < need:
            raise RecordingError(
                f"truncated binary PCD ({len(body)} bytes of point data, {need} expected "
                f"for {width}x{height} points)"
            )
        arr = np.frombuffer(body, dtype=dt, count=points)
        cols = {n: arr[n] for n in field_names if not n.startswith("_pad")}
    elif mode == "binary_compressed":
        if len(body) < 8:
            raise RecordingError("truncated binary_compressed PCD (no size words)")
        csize, usize = np.frombuffer(body[:8], "<u4")
        need = points * dt.itemsize
        if usize != need:
            raise RecordingError(f"binary_compressed PCD announces {usize} bytes, {need} expected")
        if len(body) < 8 + int(csize):
            raise RecordingError(
                f"truncated binary_compressed PCD ({len(body) - 8} of {csize} compressed bytes)"
            )
        try:
            plain = lzf_decompress(body[8 : 8 + int(csize)], int(usize))
        except ValueError as e:
            raise RecordingError(f"corrupt binary_compressed PCD ({e})") from None
        cols = {}
        off = 0
        for fname, sub in ((n, fields[n][0]) for n in field_names):  # stored field by field (SoA)
            nbytes = points * sub.itemsize
            if not fname.startswith("_pad"):
                a = np.frombuffer(
                    plain, dtype=sub.base, count=points * max(1, int(np.prod(sub.shape))), offset=off
                )
                cols[fname] = a.reshape((points, *sub.shape)) if sub.shape else a
            off += nbytes
    elif mode == "ascii":
        ncols = sum(counts)
        text = body.decode("ascii", "replace").split()
        if len(text) < points * ncols:
            raise RecordingError(f"truncated ascii PCD ({len(text)} values, {points * ncols} expected)")
        tokens = np.array(text[: points * ncols], dtype=object).reshape(points, ncols)
        cols = {}
        c = 0
        for name, typ, count in zip(names, types, counts, strict=True):
            if name != "_":
                column = tokens[:, c] if count == 1 else tokens[:, c : c + count]
                if name in ("rgb", "rgba"):
                    # PCL writes packed colours of float fields as their uint32 bits; accept floats too.
                    cols[name] = np.array(
                        [int(v) if v.isdigit() else np.float32(float(v)).view(np.uint32) for v in column],
                        dtype=np.uint32,
                    )
                else:
                    cols[name] = column.astype(np.float64 if typ == "F" else np.int64)
            c += count
    else:
        raise RecordingError(f"unknown DATA mode '{mode}' (expected ascii, binary or binary_compressed)")
    xyz = np.stack([np.asarray(cols[n], dtype=np.float32).reshape(points) for n in ("x", "y", "z")], axis=-1)
    rgb = None
    for name in ("rgb", "rgba"):
        if name in cols:
            rgb = _rgb_bits(np.asarray(cols[name]).reshape(points))
            break
    return PCDCloud(width, height, xyz, rgb)


# -- room.xml --------------------------------------------------------------------------------


@dataclass
class _Cloud:
    filename: str
    stamp_ns: int | None
    parent: str
    child: str
    T_map_camera: np.ndarray | None
    T_registered: np.ndarray | None
    intrinsics: CameraIntrinsics | None
    size: tuple[int, int] | None
    """(width, height) from the camera parameters."""


@dataclass
class _Room:
    xml: Path
    log_name: str
    run_number: int | None
    waypoint: str
    start_ns: int
    end_ns: int
    clouds: list[_Cloud]
    notes: list[str] = field(default_factory=list)


@dataclass(frozen=True)
class RoomDamage:
    """A ``room.xml`` that could not be placed in the sweep index: where, and why."""

    path: Path
    reason: str

    def describe(self) -> str:
        return f"{self.path}: {self.reason}"


def _float(text: str | None) -> float | None:
    if text is None:
        return None
    try:
        v = float(text.strip())
    except ValueError:
        return None
    return v if math.isfinite(v) else None


def _int(text: str | None) -> int | None:
    v = _float(text)
    return None if v is None else int(v)


def _pose(t: list[float | None], q_wxyz: list[float | None]) -> np.ndarray | None:
    if any(v is None for v in t) or any(v is None for v in q_wxyz):
        return None
    w, x, y, z = (float(v) for v in q_wxyz)  # type: ignore[arg-type]
    q = np.array([x, y, z, w])
    n = float(np.linalg.norm(q))
    if n < 1e-6:
        return None
    m = np.eye(4)
    m[:3, :3] = quat_xyzw_to_matrix(q / n)
    m[:3, 3] = [float(v) for v in t]  # type: ignore[arg-type]
    return m


def _camera(el: ET.Element | None) -> tuple[CameraIntrinsics | None, tuple[int, int] | None]:
    if el is None:
        return None, None
    w, h = _int(el.get("width")), _int(el.get("height"))
    size = (w, h) if w and h and w > 0 and h > 0 else None
    k = [_float(v) for v in (el.get("K") or "").split(",") if v.strip()]
    if size is None or len(k) != 9 or any(v is None for v in k):
        return None, size
    fx, cx, fy, cy = k[0], k[2], k[4], k[5]
    if not fx or not fy or fx <= 0 or fy <= 0:  # an unset camera model: K all zero
        return None, size
    return CameraIntrinsics(size[0], size[1], float(fx), float(fy), float(cx), float(cy)), size  # type: ignore[arg-type]


def _parse_cloud(el: ET.Element) -> _Cloud:
    tr = el.find("RoomIntermediateCloudTransform")
    stamp = parent = child = None
    T = None
    if tr is not None:
        sec, nsec = _int(tr.findtext("Stamp/sec")), _int(tr.findtext("Stamp/nsec"))
        if sec is not None and sec > 0:
            stamp = sec * 1_000_000_000 + (nsec or 0)
        parent, child = tr.findtext("FrameId"), tr.findtext("ChildFrameId")
        T = _pose(
            [_float(tr.findtext(f"Transform/Translation/{a}")) for a in "xyz"],
            [_float(tr.findtext(f"Transform/Rotation/{a}")) for a in "wxyz"],
        )
    reg = el.find("RoomIntermediateCloudTransformRegistered")
    T_reg = None
    if reg is not None:
        T_reg = _pose(
            [_float(reg.get(f"Trans_{a}")) for a in "xyz"], [_float(reg.get(f"Rot_{a}")) for a in "wxyz"]
        )
    intr, size = _camera(el.find("RoomIntermediateCameraParameters"))
    return _Cloud(
        (el.get("filename") or "").strip(),
        stamp,
        (parent or "").strip(),
        (child or "").strip(),
        T,
        T_reg,
        intr,
        size,
    )


def parse_room_xml(path: str | os.PathLike[str]) -> _Room:
    """The sweep a ``room.xml`` describes. Raises RecordingError (one line naming the file)."""
    path = Path(path)
    try:
        size = path.stat().st_size
        if size > MAX_XML_BYTES:
            raise RecordingError(f"{path}: {size} bytes, too large for a room.xml")
        root = ET.parse(path).getroot()
    except ET.ParseError as e:
        raise RecordingError(f"{path}: room.xml does not parse ({e})") from None
    except OSError as e:
        raise RecordingError(f"{path}: cannot read room.xml ({e.strerror or e})") from None
    if root.tag != "SemanticRoom":
        raise RecordingError(
            f"{path}: not a metric room (root element <{root.tag}>, expected <SemanticRoom>)"
        )
    clouds = [_parse_cloud(el) for el in root.iter("RoomIntermediateCloud")]
    if not clouds:
        raise RecordingError(f"{path}: room.xml lists no intermediate clouds (RoomIntermediateClouds)")
    stamps = [c.stamp_ns for c in clouds if c.stamp_ns is not None]
    start = parse_boost_time(root.findtext("RoomLogStartTime"))
    end = parse_boost_time(root.findtext("RoomLogEndTime"))
    notes = []
    if start is None:
        if not stamps:
            raise RecordingError(
                f"{path}: no usable RoomLogStartTime and no cloud stamps: the sweep has no time"
            )
        start = min(stamps)
        notes.append("no usable RoomLogStartTime; the first cloud stamp is the sweep's start")
    if end is None or end < start:
        end = max([start, *stamps])
    return _Room(
        path,
        (root.findtext("RoomLogName") or "").strip(),
        _int(root.findtext("RoomRunNumber")),
        (root.findtext("RoomStringId") or "").strip(),
        int(start),
        int(end),
        clouds,
        notes,
    )


# -- clouds to frames ------------------------------------------------------------------------


def fit_intrinsics(
    xyz: np.ndarray, width: int, height: int, min_points: int = 200
) -> tuple[CameraIntrinsics, float] | None:
    """Pinhole intrinsics of an organised camera-frame cloud (``u = fx·x/z + cx``, ``v = fy·y/z + cy``
    by least squares over its valid pixels) and the RMS residual in pixels, or None."""
    pts = xyz.reshape(height, width, 3)
    z = pts[..., 2]
    valid = np.isfinite(pts).all(axis=-1) & (z > 0)
    vs, us = np.nonzero(valid)
    if len(us) < min_points:
        return None
    step = max(1, len(us) // 20000)
    us, vs = us[::step].astype(np.float64), vs[::step].astype(np.float64)
    p = pts[vs.astype(int), us.astype(int)].astype(np.float64)
    a, b = p[:, 0] / p[:, 2], p[:, 1] / p[:, 2]
    if np.ptp(a) < 1e-3 or np.ptp(b) < 1e-3:
        return None
    (fx, cx), res_u, *_ = np.linalg.lstsq(np.stack([a, np.ones_like(a)], 1), us, rcond=None)
    (fy, cy), res_v, *_ = np.linalg.lstsq(np.stack([b, np.ones_like(b)], 1), vs, rcond=None)
    if fx <= 0 or fy <= 0:
        return None
    rms = (
        math.sqrt((float(np.sum(res_u)) + float(np.sum(res_v))) / (2 * len(us)))
        if len(res_u) and len(res_v)
        else 0.0
    )
    return CameraIntrinsics(width, height, float(fx), float(fy), float(cx), float(cy)), rms


def _agree(a: CameraIntrinsics, b: CameraIntrinsics) -> bool:
    return (
        abs(a.fx - b.fx) <= 0.005 * b.fx
        and abs(a.fy - b.fy) <= 0.005 * b.fy
        and abs(a.cx - b.cx) <= 0.5
        and abs(a.cy - b.cy) <= 0.5
    )


def rasterise(
    xyz: np.ndarray, rgb: np.ndarray | None, intr: CameraIntrinsics
) -> tuple[np.ndarray, np.ndarray]:
    """Colour and depth images of camera-frame points through ``intr`` (nearest point per pixel)."""
    color = np.zeros((intr.height, intr.width, 3), np.uint8)
    depth = np.full((intr.height, intr.width), np.nan, np.float32)
    ok = np.isfinite(xyz).all(axis=1) & (xyz[:, 2] > 0)
    p = xyz[ok].astype(np.float64)
    u = np.rint(intr.fx * p[:, 0] / p[:, 2] + intr.cx).astype(np.int64)
    v = np.rint(intr.fy * p[:, 1] / p[:, 2] + intr.cy).astype(np.int64)
    inside = (u >= 0) & (u < intr.width) & (v >= 0) & (v < intr.height)
    order = np.argsort(-p[inside, 2])  # far first: the nearest point is written last
    uu, vv = u[inside][order], v[inside][order]
    depth[vv, uu] = p[inside, 2][order]
    if rgb is not None:
        color[vv, uu] = rgb[ok][inside][order]
    return color, depth


def _grid_images(cloud: PCDCloud) -> tuple[np.ndarray, np.ndarray]:
    """Colour and depth (z, NaN where missing or not positive) of an organised cloud."""
    z = cloud.xyz[:, 2].reshape(cloud.height, cloud.width)
    depth = np.where(np.isfinite(z) & (z > 0), z, np.nan).astype(np.float32)
    if cloud.rgb is None:
        return np.zeros((cloud.height, cloud.width, 3), np.uint8), depth
    return np.ascontiguousarray(cloud.rgb.reshape(cloud.height, cloud.width, 3)), depth


def _pattern_of(n: int) -> str:
    return {51: "complete", 17: "medium"}.get(n, "unknown")


class KTHRoomsReader:
    """Reads a folder of KTH/STRANDS metric rooms as a recording (see the module docstring).

    ``registered``: take each frame's pose from the precalibrated registered sweep poses
    (``T_map_camera[0] · T_registered[i]``) where every cloud of the room has one, instead of
    the tf at capture. ``map_frame``: the name hcviz gives the rooms' ``/map``.
    """

    def __init__(
        self, path: str | os.PathLike[str], *, registered: bool = False, map_frame: str = MAP_FRAME
    ) -> None:
        self.path = Path(path)
        self.registered = bool(registered)
        self.map_frame = map_frame
        self.unreadable: dict[int, str] = {}
        """Sweeps asked for whose clouds could not be read → why (one line naming the file)."""
        self.truncation: str | None = None
        """Always None (a folder of rooms is never truncated as a whole); kept for the MCAP reader's interface."""
        self._rooms: list[_Room] | None = None
        self._damage: list[RoomDamage] = []
        if not self.path.is_dir():
            raise RecordingError(f"{self.path}: not a folder of KTH metric rooms (no such directory)")

    # -- index -------------------------------------------------------------------------------

    def room_files(self) -> list[Path]:
        """Every ``room.xml`` under the folder (any depth), in path order."""
        out = []
        for root, dirs, files in os.walk(self.path):
            dirs.sort()
            if ROOM_XML in files:
                out.append(Path(root) / ROOM_XML)
        return sorted(out)

    def _load(self) -> list[_Room]:
        if self._rooms is None:
            rooms, damage = [], []
            files = self.room_files()
            if not files:
                raise RecordingError(
                    f"{self.path}: no room.xml in this folder (expected DATE/patrol_run_N/room_M/room.xml)"
                )
            for f in files:
                try:
                    rooms.append(parse_room_xml(f))
                except RecordingError as e:
                    damage.append(RoomDamage(f, str(e).removeprefix(f"{f}: ")))
            rooms.sort(key=lambda r: (r.start_ns, str(r.xml)))
            self._rooms, self._damage = rooms, damage
        return self._rooms

    def sweep_index(self) -> list[SweepInfo]:
        """One entry per readable ``room.xml``, in start-time order (sweep ids 0..)."""
        return [
            SweepInfo(i, r.waypoint, r.start_ns, r.end_ns, _pattern_of(len(r.clouds)))
            for i, r in enumerate(self._load())
        ]

    def room_xml(self, sweep_id: int) -> Path:
        """The ``room.xml`` of a sweep."""
        rooms = self._load()
        if not 0 <= int(sweep_id) < len(rooms):
            raise RecordingError(
                f"{self.path}: no sweep {sweep_id} (the folder has {len(rooms)} readable rooms)"
            )
        return rooms[int(sweep_id)].xml

    def unaccounted_damage(self) -> list[RoomDamage]:
        """``room.xml`` files that could not be read at all (each ``describe()`` is one line)."""
        self._load()
        return list(self._damage)

    # -- sweeps ------------------------------------------------------------------------------

    def sweeps(self, sweep_ids: set[int] | None = None) -> Iterator[Sweep]:
        """Yield the sweeps (all, or those in ``sweep_ids``) in start-time order. A sweep whose
        clouds cannot be read is noted in :attr:`unreadable` and skipped; the others are read."""
        wanted = None if sweep_ids is None else {int(i) for i in sweep_ids}
        for i, room in enumerate(self._load()):
            if wanted is not None and i not in wanted:
                continue
            try:
                sweep = self._read(i, room)
            except RecordingError as e:
                self.unreadable[i] = str(e)
                continue
            yield sweep

    def read_sweep(self, sweep_id: int) -> Sweep:
        """One sweep by id; RecordingError (one line) when it is not there or cannot be read."""
        rooms = self._load()
        sid = int(sweep_id)
        if not 0 <= sid < len(rooms):
            raise RecordingError(
                f"{self.path}: no sweep {sweep_id} (the folder has {len(rooms)} readable rooms)"
            )
        try:
            return self._read(sid, rooms[sid])
        except RecordingError as e:
            self.unreadable[sid] = str(e)
            raise

    def read_map(self) -> OccupancyMap | None:
        """None: metric rooms carry no occupancy grid."""
        return None

    def static_transforms(self) -> list[tuple[str, str, np.ndarray]]:
        """None recorded: each cloud has its full map → camera transform."""
        return []

    def __enter__(self) -> KTHRoomsReader:
        return self

    def __exit__(self, *exc: object) -> None:
        return None

    # -- one room ----------------------------------------------------------------------------

    def _cloud_path(self, room: _Room, name: str) -> Path:
        folder = room.xml.parent
        if "/" not in name and "\\" not in name:
            return folder / name
        p = Path(name)
        if p.is_file():
            return p
        # An absolute path of the robot's disk: the file beside room.xml is the same one.
        return folder / p.name

    def _read(self, sweep_id: int, room: _Room) -> Sweep:
        warnings = list(room.notes)
        n = len(room.clouds)
        frames: list[Frame] = []
        T0 = room.clouds[0].T_map_camera
        use_reg = self.registered and T0 is not None and all(c.T_registered is not None for c in room.clouds)
        if self.registered and not use_reg:
            warnings.append(
                "registered poses asked for but not on every cloud (or no first transform): "
                "using the tf at capture"
            )
        intr_note = parent_note = False
        for idx, c in enumerate(room.clouds):
            if not c.filename:
                warnings.append(f"cloud {idx} was not saved (empty filename in room.xml): skipped")
                continue
            pcd_path = self._cloud_path(room, c.filename)
            try:  # as STRANDS' SimpleXMLParser does: a cloud that cannot be read costs only its frame
                cloud = read_pcd(pcd_path)
                if c.size is not None and cloud.organised and (cloud.width, cloud.height) != c.size:
                    raise RecordingError(
                        f"{pcd_path}: a {cloud.width}x{cloud.height} cloud, but room.xml's camera is "
                        f"{c.size[0]}x{c.size[1]}"
                    )
            except RecordingError as e:
                line = f"{e}: frame {idx} of {room.xml} skipped"
                warnings.append(line)
                print(f"hcviz: warning: {line}", file=sys.stderr, flush=True)
                continue
            T = (T0 @ c.T_registered) if use_reg else c.T_map_camera  # type: ignore[operator]
            if T is None:
                warnings.append(f"{pcd_path.name}: no usable RoomIntermediateCloudTransform: skipped")
                continue
            if c.parent and c.parent.strip("/") != "map" and not parent_note:
                warnings.append(
                    f"{pcd_path.name}: transform parent is '{c.parent}', not /map (used as the map frame)"
                )
                parent_note = True
            color, depth, intr, note = self._images(cloud, c, pcd_path)
            if note and not intr_note:
                warnings.append(note)
                intr_note = True
            if intr is None:
                warnings.append(f"{pcd_path.name}: {note or 'no camera intrinsics'}: skipped")
                continue
            stamp = (
                c.stamp_ns
                if c.stamp_ns is not None
                else room.start_ns + (room.end_ns - room.start_ns) * idx // max(1, n - 1)
            )
            frames.append(
                Frame(
                    stamp_ns=int(stamp),
                    color=color,
                    depth=depth,
                    intrinsics=intr,
                    T_map_camera=T,
                    index=idx,
                    camera_frame=c.child.strip("/") or CAMERA_OPTICAL_FRAME,
                )
            )
        if not frames:
            raise RecordingError(
                f"{room.xml}: no readable intermediate cloud of {n} ({'; '.join(warnings[-2:]) or 'none listed'})"
            )
        return Sweep(sweep_id, room.waypoint, room.start_ns, room.end_ns, frames, _pattern_of(n), warnings)

    def _images(
        self, cloud: PCDCloud, c: _Cloud, pcd_path: Path
    ) -> tuple[np.ndarray, np.ndarray, CameraIntrinsics | None, str | None]:
        note = None
        if cloud.organised:
            fit = fit_intrinsics(cloud.xyz, cloud.width, cloud.height)
            if fit is not None and fit[1] <= 0.5:
                intr = fit[0]
                if c.intrinsics is not None:
                    if _agree(c.intrinsics, intr):
                        intr = c.intrinsics
                    else:
                        note = (
                            f"{pcd_path.name}: room.xml camera (fx {c.intrinsics.fx:.1f}, cx {c.intrinsics.cx:.1f}) "
                            f"is not the one the cloud was built with (fx {intr.fx:.1f}, cx {intr.cx:.1f}): "
                            f"using the cloud's"
                        )
                return *_grid_images(cloud), intr, note
            if (
                fit is None
                and c.intrinsics is not None
                and (c.intrinsics.width, c.intrinsics.height) == (cloud.width, cloud.height)
            ):
                return *_grid_images(cloud), c.intrinsics, None
            if fit is not None:
                note = (
                    f"{pcd_path.name}: the organised cloud is not a pinhole image of its grid "
                    f"(residual {fit[1]:.1f} px): rasterised through room.xml's camera"
                )
        if c.intrinsics is None:
            return (
                np.zeros((1, 1, 3), np.uint8),
                np.zeros((1, 1), np.float32),
                None,
                note or "an unorganised cloud and no camera parameters in room.xml to rasterise it",
            )
        color, depth = rasterise(cloud.xyz, cloud.rgb, c.intrinsics)
        return (
            color,
            depth,
            c.intrinsics,
            note or f"{pcd_path.name}: unorganised cloud rasterised through room.xml's camera",
        )
