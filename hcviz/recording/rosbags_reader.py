"""Read what robots record: ROS 1 bags, rosbag2 directories (sqlite3, mcap), bare MCAP / .db3 of
any writer, through ``rosbags.highlevel.AnyReader``.

Nothing is assumed of the names: the colour and depth topics are found by message type and name
(``image_color``, ``image_rect_color``, ``image_raw``, ``depth_registered``, ``compressedDepth`` …),
the camera infos by their place beside the images, the camera frames from the messages' headers,
and the poses through any tf tree that links ``map`` to the colour camera (``hcviz.recording.tf``).
``topics`` overrides any role (``parse_topics`` in ``hcviz.recording.open``). What was chosen is
printed once on stderr (and kept: :func:`chosen_description`).

A ROS 1 bag without a valid index (truncated, or never closed), which rosbags refuses, is read
record by record from the start up to the break (``hcviz.recording.rosbag1_scan``); the break is
reported as for a truncated MCAP (a warning; the sweeps before it are processed).

Depth: 16UC1 (mm), 32FC1 (m), image_transport ``compressed`` PNG and ``compressedDepth``. Depth
that is not registered to colour (another optical frame, its own CameraInfo, possibly another size)
is reprojected into the colour camera (:func:`reproject_depth`).

Sweeps, the first that the bag has: hcviz sweep markers (DiagnosticArray ``hcviz/sweep``), the
pan-tilt head's joint states (``sensor_msgs/JointState`` with pan/tilt joints, e.g. ``/ptu/state``:
a sweep is a run of PTU stops, one frame per stop), one sweep per waypoint visit (STRANDS
``/current_node``, std_msgs/String), else time gaps > ``sweep_gap_s`` between colour frames. The
waypoint name comes from ``/current_node`` where the bag has it.
"""

from __future__ import annotations

import bisect
import sys
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from hcviz.errors import RecordingError
from hcviz.geometry import CameraIntrinsics
from hcviz.recording import images
from hcviz.recording.assembly import transform_matrix
from hcviz.recording.tf import TFBuffer
from hcviz.recording.types import MAP_FRAME, Frame, OccupancyMap, Sweep, SweepInfo

if TYPE_CHECKING:
    from hcviz.recording.open import DamageLike

_IMAGE = "sensor_msgs/msg/Image"
_COMPRESSED = "sensor_msgs/msg/CompressedImage"
_INFO = "sensor_msgs/msg/CameraInfo"
_TF = "tf2_msgs/msg/TFMessage"
_GRID = "nav_msgs/msg/OccupancyGrid"
_DIAG = "diagnostic_msgs/msg/DiagnosticArray"
_JOINTS = "sensor_msgs/msg/JointState"
_STRING = "std_msgs/msg/String"

_ANNOUNCED: set[str] = set()
_CHOSEN: dict[str, str] = {}


def chosen_description(path: str | Path) -> str | None:
    """The line a reader printed of what it chose for ``path`` in this process (topics, frames,
    sweeps), without the ``hcviz: PATH:`` prefix; None when none was opened (e.g. an hcviz MCAP)."""
    return _CHOSEN.get(str(Path(path)))


def _stamp(header: Any) -> int:
    st = header.stamp
    return int(st.sec) * 1_000_000_000 + int(getattr(st, "nanosec", getattr(st, "nsec", 0)))


def _field(msg: Any, *names: str) -> Any:
    for n in names:
        if hasattr(msg, n):
            return getattr(msg, n)
    raise AttributeError(names[0])


def _intrinsics(info: Any) -> CameraIntrinsics:
    k = [float(v) for v in _field(info, "k", "K")]
    return CameraIntrinsics(int(info.width), int(info.height), k[0], k[4], k[2], k[5])


def reproject_depth(
    depth: np.ndarray, k_depth: CameraIntrinsics, k_color: CameraIntrinsics, T_color_depth: np.ndarray
) -> np.ndarray:
    """Depth of one camera (metres, NaN = none) seen from another: back-project every valid pixel,
    transform by ``T_color_depth`` (maps depth-frame points into the colour frame), project into
    the colour camera and keep the nearest point per pixel (z-buffer). When the depth image is
    coarser than the colour one, each point fills the colour pixels of its footprint (so that no
    holes open, at any scale).
    Returns (k_color.height, k_color.width) float32 metres, NaN where nothing projects."""
    H, W = k_color.height, k_color.width
    out = np.full((H, W), np.nan, np.float32)
    v, u = np.nonzero(np.isfinite(depth) & (depth > 0))
    if not len(v):
        return out
    z = depth[v, u].astype(np.float64)
    x = (u - k_depth.cx) / k_depth.fx * z
    y = (v - k_depth.cy) / k_depth.fy * z
    R, t = T_color_depth[:3, :3], T_color_depth[:3, 3]
    X = R[0, 0] * x + R[0, 1] * y + R[0, 2] * z + t[0]
    Y = R[1, 0] * x + R[1, 1] * y + R[1, 2] * z + t[1]
    Z = R[2, 0] * x + R[2, 1] * y + R[2, 2] * z + t[2]
    ok = Z > 1e-6
    X, Y, Z = X[ok], Y[ok], Z[ok]
    uc = k_color.fx * X / Z + k_color.cx
    vc = k_color.fy * Y / Z + k_color.cy
    # Each depth pixel covers a footprint of sx x sy colour pixels, (f_colour / f_depth) * (z / Z):
    # a coarser depth image fills the colour pixels whose centres lie in it, the footprints tiling
    # the image as the depth pixels do (no holes, no foreground grown into the background at any
    # scale, integer or not; a turned camera opens a few, under 1%); a finer one
    # gives each point to the pixel it falls in.
    zr = z[ok] / Z
    hx = np.where((sx := k_color.fx / k_depth.fx * zr) > 1.0, sx / 2.0 + 1e-6, 0.5)
    hy = np.where((sy := k_color.fy / k_depth.fy * zr) > 1.0, sy / 2.0 + 1e-6, 0.5)
    u0, v0 = np.ceil(uc - hx), np.ceil(vc - hy)
    nu, nv = int(np.ceil(2 * hx.max())), int(np.ceil(2 * hy.max()))
    if nu > 1 or nv > 1:
        du, dv = np.meshgrid(np.arange(nu), np.arange(nv))
        uu = u0[:, None] + du.ravel()[None, :]
        vv = v0[:, None] + dv.ravel()[None, :]
        keep = (uu < (uc + hx)[:, None]) & (vv < (vc + hy)[:, None])
        ui = uu[keep].astype(np.int64)
        vi = vv[keep].astype(np.int64)
        Z = np.broadcast_to(Z[:, None], keep.shape)[keep]
    else:
        ui, vi = u0.astype(np.int64), v0.astype(np.int64)
    inside = (ui >= 0) & (ui < W) & (vi >= 0) & (vi < H)
    idx = vi[inside] * W + ui[inside]
    zz = Z[inside]
    order = np.lexsort((zz, idx))  # by pixel, nearest first
    idx, zz = idx[order], zz[order]
    first = np.ones(len(idx), bool)
    first[1:] = idx[1:] != idx[:-1]
    out.ravel()[idx[first]] = zz[first].astype(np.float32)
    return out


@dataclass
class TopicChoice:
    """The topics chosen for one recording or stream, by role (:func:`choose_topics`)."""

    colour: str
    depth: str
    info: str | None
    depth_info: str | None = None
    tf: list[str] = field(default_factory=list)
    tf_static: list[str] = field(default_factory=list)
    map: str | None = None
    sweep: str | None = None
    joints: str | None = None
    waypoint: str | None = None

    def roles(self) -> dict[str, list[str]]:
        """Role (``colour``, ``depth``, ``info``, ``depth_info``, ``tf``, ``tf_static``, ``map``,
        ``sweep``, ``joints``, ``waypoint``) → its topics; roles without a topic left out."""
        out: dict[str, list[str]] = {}
        for role in ("colour", "depth", "info", "depth_info", "map", "sweep", "joints", "waypoint"):
            topic = getattr(self, role)
            if topic:
                out[role] = [topic]
        for role in ("tf", "tf_static"):
            if getattr(self, role):
                out[role] = list(getattr(self, role))
        return out


def _colour_score(topic: str, msgtype: str) -> int:
    t = topic.lower()
    if "depth" in t or "/ir" in t or "infra" in t or "disparity" in t or "theora" in t or "mono" in t:
        return -1
    s = 0
    for word, w in (
        ("image_rect_color", 6),
        ("image_color", 5),
        ("rgb", 3),
        ("color", 3),
        ("colour", 3),
        ("image_raw", 2),
        ("image_rect", 2),
        ("image", 1),
    ):
        if word in t:
            s += w
    if msgtype == _COMPRESSED and not t.endswith("/compressed"):
        s -= 1
    return s


def _depth_score(topic: str, msgtype: str) -> int:
    t = topic.lower()
    if "depth" not in t or "theora" in t or "points" in t or "disparity" in t:
        return -1
    s = 1
    for word, w in (
        ("depth_registered", 6),
        ("aligned_depth_to_color", 6),
        ("registered", 4),
        ("image_raw", 2),
        ("image_rect", 2),
        ("compresseddepth", 1),
        ("image", 1),
    ):
        if word in t:
            s += w
    return s


def _image_base(topic: str) -> str:
    """``/ns/rgb/image_color/compressed`` → ``/ns/rgb`` (where its camera_info lives)."""
    parts = topic.rstrip("/").split("/")
    while parts and parts[-1] in ("compressed", "compressedDepth", "theora", "zstd"):
        parts.pop()
    return "/".join(parts[:-1])


def _info_for(image_topic: str, infos: list[str]) -> str | None:
    if not infos:
        return None
    base = _image_base(image_topic)
    exact = [i for i in infos if _image_base(i) == base]
    if exact:
        return exact[0]

    def common(a: str, b: str) -> int:
        n = 0
        for x, y in zip(a.split("/"), b.split("/")):
            if x != y:
                break
            n += 1
        return n

    return max(infos, key=lambda i: (common(i, image_topic), -len(i)))


def choose_topics(
    topics: Mapping[str, str],
    counts: Mapping[str, int] | None = None,
    override: Mapping[str, str] | None = None,
    *,
    where: str = "recording",
) -> TopicChoice:
    """The topics that play each role, chosen from ``topics`` (topic → message type,
    ``pkg/msg/Name``) by type and name as for a bag: colour and depth images, their camera infos,
    tf and tf_static, map, sweep markers, pan-tilt joints, waypoint. ``counts``: messages per topic
    (a topic with 0 is passed over; unknown counts as present). ``override``: ``{role: topic}``
    (``--topics``). ``where`` names the source in the one-line RecordingError raised when a
    required role is missing (colour, depth, camera_info, transforms)."""
    override = dict(override or {})
    counts = dict(counts or {})
    by_type: dict[str, list[str]] = {}
    for t, typ in topics.items():
        by_type.setdefault(typ, []).append(t)
    images_ = [
        (t, typ) for typ in (_IMAGE, _COMPRESSED) for t in by_type.get(typ, []) if counts.get(t, 1) > 0
    ]
    found = ", ".join(f"{t} [{typ}]" for t, typ in sorted(topics.items())) or "none"

    def pick(role: str, score: Any) -> str:
        if role in override:
            t = override[role]
            if topics.get(t) not in (_IMAGE, _COMPRESSED):
                raise RecordingError(
                    f"{where}: --topics {role}={t}: no sensor_msgs Image/CompressedImage "
                    f"topic of that name; topics found: {found}"
                )
            return t
        ranked = sorted(((score(t, typ), counts.get(t, 0), t) for t, typ in images_), reverse=True)
        ranked = [r for r in ranked if r[0] >= 0]
        if not ranked:
            raise RecordingError(
                f"{where}: no {role} image topic (sensor_msgs Image/CompressedImage"
                f"{' with depth in its name' if role == 'depth' else ''}); topics found: {found}"
            )
        return ranked[0][2]

    colour = pick("colour", _colour_score)
    depth = pick("depth", _depth_score)
    infos = [t for t in by_type.get(_INFO, []) if counts.get(t, 1) > 0]

    def info_pick(role: str, image: str) -> str | None:
        if role in override:
            t = override[role]
            if topics.get(t) != _INFO:
                raise RecordingError(
                    f"{where}: --topics {role}={t}: no sensor_msgs/CameraInfo topic of "
                    f"that name; topics found: {found}"
                )
            return t
        return _info_for(image, infos)

    info = info_pick("info", colour)
    if info is None:
        raise RecordingError(
            f"{where}: no camera_info topic (sensor_msgs/CameraInfo) for {colour}; topics found: {found}"
        )
    dinfo = info_pick("depth_info", depth)
    ch = TopicChoice(colour, depth, info, dinfo)
    tfs = by_type.get(_TF, [])
    ch.tf = [override["tf"]] if "tf" in override else [t for t in tfs if "static" not in t]
    ch.tf_static = [override["tf_static"]] if "tf_static" in override else [t for t in tfs if "static" in t]
    if not ch.tf and not ch.tf_static:
        raise RecordingError(
            f"{where}: no transforms (tf2_msgs/TFMessage on /tf or /tf_static); topics found: {found}"
        )

    def opt(role: str, typ: str, prefer: tuple[str, ...]) -> str | None:
        if role in override:
            t = override[role]
            if topics.get(t) != typ:
                raise RecordingError(f"{where}: --topics {role}={t}: no {typ} topic of that name")
            return t
        cands = by_type.get(typ, [])
        for p in prefer:
            for t in cands:
                if p in t.lower():
                    return t
        return None

    ch.map = opt("map", _GRID, ("/map",))
    ch.sweep = opt("sweep", _DIAG, ("/hcviz/sweep", "sweep"))
    ch.joints = opt("joints", _JOINTS, ("ptu", "pan", "tilt", "head"))
    ch.waypoint = opt("waypoint", _STRING, ("current_node", "waypoint"))
    return ch


class RosbagsReader:
    """A recording read through rosbags (see the module docstring). Satisfies ``RecordingLike``."""

    def __init__(
        self,
        path: str | Path,
        *,
        topics: dict[str, str] | None = None,
        kind: str = "recording",
        map_frame: str = MAP_FRAME,
        tf_tolerance_s: float = 0.5,
        tf_max_interp_gap_s: float = 2.0,
        pair_tolerance_s: float = 0.02,
        sweep_gap_s: float = 8.0,
        announce: bool = True,
    ) -> None:
        self.path = Path(path)
        self.kind = kind
        self.map_frame = map_frame
        self.tf_tolerance_ns = int(tf_tolerance_s * 1e9)
        self.tf_max_interp_gap_ns = int(tf_max_interp_gap_s * 1e9)
        self.pair_tolerance_ns = int(pair_tolerance_s * 1e9)
        self.sweep_gap_ns = int(sweep_gap_s * 1e9)
        self._margin_ns = max(self.tf_tolerance_ns, self.tf_max_interp_gap_ns) + 1_000_000_000
        self.unreadable: dict[int, str] = {}
        self.truncation: str | None = None
        self._index: list[SweepInfo] | None = None
        self._stops: dict[int, list[int]] = {}
        self._static: list[tuple[str, str, np.ndarray]] | None = None
        self._reader = self._open()
        self.topics: dict[str, str] = {c.topic: c.msgtype for c in self._reader.connections}
        """Every topic → its message type (``pkg/msg/Name``)."""
        self.choice = self._choose(dict(topics or {}))
        self.camera_frame, self.depth_frame = self._frames()
        _CHOSEN[str(self.path)] = self.describe()
        if announce and str(self.path) not in _ANNOUNCED:
            _ANNOUNCED.add(str(self.path))
            print(f"hcviz: {self.path}: {_CHOSEN[str(self.path)]}", file=sys.stderr)

    # -- opening --------------------------------------------------------------------------

    def _fail(self, what: str, e: BaseException) -> RecordingError:
        text = " ".join(str(a) for a in getattr(e, "args", ()) if a is not None) or type(e).__name__
        text = text.replace("\n", " ").strip()
        return RecordingError(f"{self.path}: {what} ({type(e).__name__}: {text})")

    def _open(self) -> Any:
        from rosbags.highlevel import AnyReader
        from rosbags.typesys import Stores, get_typestore

        try:
            reader = AnyReader([self.path], default_typestore=get_typestore(Stores.ROS2_HUMBLE))
            reader.open()
        except Exception as e:  # noqa: BLE001 - any failure to open is one line
            hint = ""
            low = str(e).lower()
            if "index" in low or "header could not be read" in low:
                scanned = self._scan_bag1()
                if scanned is not None:
                    return scanned
                hint = "; the bag is truncated or was not closed: `rosbag reindex` it first"
            raise RecordingError(
                f"{self.path}: cannot read this {self.kind} ({type(e).__name__}: "
                f"{str(e).strip() or 'no detail'}{hint})"
            ) from None
        return reader

    def _scan_bag1(self) -> Any:
        """A ROS 1 bag without a valid index (truncated, or never closed), read record by record
        from the start up to the break (``hcviz.recording.rosbag1_scan``); None when it is not
        one or nothing can be read from it."""
        from hcviz.recording.rosbag1_scan import ScanError, ScannedBag1

        try:
            with open(self.path, "rb") as fh:
                if not fh.read(13) == b"#ROSBAG V2.0\n":
                    return None
            scanned = ScannedBag1(self.path)
        except (OSError, ScanError):
            return None
        except Exception:  # noqa: BLE001 - records the scan cannot make sense of: the original error stands
            return None
        if scanned.truncation is not None:
            self.truncation = (
                f"{self.path}: the bag is truncated or was not closed (no valid index); read from the "
                f"start up to the break: {scanned.truncation}"
            )
            print(f"hcviz: warning: {self.truncation}", file=sys.stderr)
        return scanned

    def _conn(self, topic: str | None) -> list[Any]:
        return [c for c in self._reader.connections if c.topic == topic] if topic else []

    def _choose(self, override: dict[str, str]) -> TopicChoice:
        counts: dict[str, int] = {}
        for c in self._reader.connections:
            counts[c.topic] = counts.get(c.topic, 0) + int(c.msgcount or 0)
        return choose_topics(self.topics, counts, override, where=str(self.path))

    def _first(self, topic: str | None) -> Any:
        for con, _t, raw in self._messages([topic] if topic else []):
            return self._deser(raw, con)
        return None

    def _frames(self) -> tuple[str, str]:
        c = self._first(self.choice.colour)
        if c is None:
            raise RecordingError(f"{self.path}: the colour topic {self.choice.colour} has no message")
        d = self._first(self.choice.depth)
        if d is None:
            raise RecordingError(f"{self.path}: the depth topic {self.choice.depth} has no message")
        cons = {t: self._conn(t)[0] for t in (self.choice.colour, self.choice.depth)}
        try:  # an encoding hcviz does not read is one line now, not a warning per frame later
            self._colour(cons[self.choice.colour], c)
            self._depth(cons[self.choice.depth], d)
        except images.ImageDecodeError:
            pass  # a corrupt payload: that frame is skipped with a warning when read
        return str(c.header.frame_id), str(d.header.frame_id)

    def describe(self) -> str:
        """One line: what was chosen."""
        ch = self.choice
        reg = (
            "registered to colour"
            if self.depth_frame == self.camera_frame
            else (f"on {self.depth_frame}, reprojected into the colour camera (info {ch.depth_info})")
        )
        if ch.sweep:
            sweeps = f"markers on {ch.sweep}"
        elif ch.joints:
            sweeps = f"pan-tilt stops on {ch.joints}"
        elif ch.waypoint:
            sweeps = f"waypoint visits on {ch.waypoint}"
        else:
            sweeps = f"time gaps > {self.sweep_gap_ns / 1e9:g} s"
        return (
            f"{self.kind}: colour {ch.colour} [{self.topics[ch.colour].split('/')[-1]}] on {self.camera_frame}, "
            f"depth {ch.depth} [{self.topics[ch.depth].split('/')[-1]}] {reg}, camera_info {ch.info}, "
            f"tf {', '.join(ch.tf + ch.tf_static)} (poses {self.map_frame} -> {self.camera_frame}), "
            f"map {ch.map or 'none'}, sweeps by {sweeps}"
            + (f", waypoints from {ch.waypoint}" if ch.waypoint else "")
        )

    # -- messages -------------------------------------------------------------------------

    def _deser(self, raw: bytes, con: Any) -> Any:
        try:
            return self._reader.deserialize(raw, con.msgtype)
        except Exception as e:  # noqa: BLE001
            raise self._fail(f"cannot decode a {con.msgtype} message on {con.topic}", e) from None

    def _messages(
        self, topics: Sequence[str | None], start: int | None = None, stop: int | None = None
    ) -> Iterator[Any]:  # a topic that is None (not in the recording) gives no messages
        conns = [c for t in topics for c in self._conn(t)]
        if not conns:
            return
        try:
            yield from self._reader.messages(connections=conns, start=start, stop=stop)
        except RecordingError:
            raise
        except Exception as e:  # noqa: BLE001 - truncated/corrupt data: one line, what was read stays
            self.truncation = str(self._fail("the recording breaks off", e))
            raise RecordingError(self.truncation) from None

    # -- sweep index ----------------------------------------------------------------------

    def sweep_index(self) -> list[SweepInfo]:
        """The sweeps (markers, pan-tilt stops, waypoint visits or time gaps; see the module)."""
        if self._index is None:
            try:
                ch = self.choice
                if ch.sweep:
                    index = self._marker_index()
                elif ch.joints:
                    index = self._joint_index()
                elif ch.waypoint:
                    index = self._visit_index()
                else:
                    index = self._gap_index(self._colour_stamps())
                if ch.waypoint and index and not any(s.waypoint for s in index):
                    index = self._name_waypoints(index)
            except RecordingError as e:
                if self.truncation is None:
                    raise
                print(f"hcviz: warning: {e}", file=sys.stderr)
                index = []
            self._index = index
        return list(self._index)

    def _colour_stamps(self) -> list[int]:
        out = []
        try:
            for con, _t, raw in self._messages([self.choice.colour]):
                out.append(_stamp(self._deser(raw, con).header))
        except RecordingError as e:
            print(f"hcviz: warning: {e}; the sweeps before the break are read", file=sys.stderr)
        out.sort()
        return out

    def _gap_index(self, stamps: list[int]) -> list[SweepInfo]:
        from hcviz.recording.sweep_index import gap_sweeps

        return gap_sweeps(stamps, self.sweep_gap_ns)

    def _marker_index(self) -> list[SweepInfo]:
        from hcviz.recording.sweep_index import marker_info

        out: list[SweepInfo] = []
        seen: set[int] = set()
        try:
            for con, _t, raw in self._messages([self.choice.sweep]):
                info = marker_info(self._deser(raw, con))
                if info is not None and info.sweep_id not in seen:
                    seen.add(info.sweep_id)
                    out.append(info)
        except RecordingError as e:
            print(f"hcviz: warning: {e}; the {len(out)} sweeps before the break are read", file=sys.stderr)
        return out

    def _joint_samples(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        ts, pans, tilts = [], [], []
        for con, t, raw in self._messages([self.choice.joints]):
            m = self._deser(raw, con)
            names = [str(n).lower() for n in m.name]
            pos = list(m.position)
            ip = next((i for i, n in enumerate(names) if "pan" in n), None)
            it = next((i for i, n in enumerate(names) if "tilt" in n), None)
            if ip is None and it is None or not pos:
                continue
            stamp = _stamp(m.header) or int(t)
            ts.append(stamp)
            pans.append(pos[ip] if ip is not None and ip < len(pos) else 0.0)
            tilts.append(pos[it] if it is not None and it < len(pos) else 0.0)
        order = np.argsort(ts, kind="stable")
        return np.asarray(ts, np.int64)[order], np.asarray(pans)[order], np.asarray(tilts)[order]

    def _joint_index(self) -> list[SweepInfo]:
        """Sweeps from the pan-tilt head: a stop is a run of joint states that stay within 0.5° of
        each other for at least 0.2 s (or two samples); consecutive stops closer than
        ``sweep_gap_s`` and each shorter than it form a sweep; one frame per stop (its middle)."""
        from hcviz.recording.sweep_index import pattern_of

        ts, pan, tilt = self._joint_samples()
        if not len(ts):
            return self._gap_index(self._colour_stamps())
        tol = np.radians(0.5)
        stops: list[tuple[int, int]] = []
        i = 0
        while i < len(ts):
            j = i
            while j + 1 < len(ts) and abs(pan[j + 1] - pan[i]) < tol and abs(tilt[j + 1] - tilt[i]) < tol:
                j += 1
            if j > i or ts[j] - ts[i] >= 200_000_000:
                stops.append((int(ts[i]), int(ts[j])))
            i = j + 1
        colour = self._colour_stamps()
        groups: list[list[tuple[int, int]]] = []
        for a, b in stops:
            if b - a > self.sweep_gap_ns:  # parked (driving, or at home between sweeps)
                groups.append([])
                continue
            if groups and groups[-1] and a - groups[-1][-1][1] <= self.sweep_gap_ns:
                groups[-1].append((a, b))
            else:
                groups.append([(a, b)])
        out: list[SweepInfo] = []
        for g in groups:
            frames = []
            for a, b in g:
                inside = colour[bisect.bisect_left(colour, a) : bisect.bisect_right(colour, b)]
                if inside:
                    mid = (a + b) // 2

                    def off_mid(s: int, mid: int = mid) -> int:
                        return abs(s - mid)

                    frames.append(min(inside, key=off_mid))
            if len(frames) < 2:
                continue
            sid = len(out)
            self._stops[sid] = frames
            out.append(SweepInfo(sid, "", frames[0], frames[-1], pattern_of(len(frames))))
        return out

    def _nodes(self) -> list[tuple[int, str]]:
        out = []
        for con, t, raw in self._messages([self.choice.waypoint]):
            out.append((int(t), str(self._deser(raw, con).data)))
        out.sort()
        return out

    def _visit_index(self) -> list[SweepInfo]:
        """One sweep per waypoint visit: the colour frames while ``/current_node`` names one waypoint
        (``none`` / empty = between waypoints), split further by time gaps."""
        from hcviz.recording.sweep_index import pattern_of

        nodes = self._nodes()
        times = [t for t, _ in nodes]
        out: list[SweepInfo] = []
        group: list[int] = []
        cur = None
        for s in self._colour_stamps():
            i = bisect.bisect_right(times, s) - 1
            name = nodes[i][1] if i >= 0 else ""
            node = None if name.lower() in ("", "none") else name
            if group and (node != cur or s - group[-1] > self.sweep_gap_ns):
                out.append(SweepInfo(len(out), cur or "", group[0], group[-1], pattern_of(len(group))))
                group = []
            cur = node
            if node is not None:
                group.append(s)
        if group:
            out.append(SweepInfo(len(out), cur or "", group[0], group[-1], pattern_of(len(group))))
        return out

    def _name_waypoints(self, index: list[SweepInfo]) -> list[SweepInfo]:
        nodes = self._nodes()
        times = [t for t, _ in nodes]
        out = []
        for s in index:
            i = bisect.bisect_right(times, (s.start_ns + s.end_ns) // 2) - 1
            name = nodes[i][1] if i >= 0 and nodes[i][1].lower() != "none" else ""
            out.append(SweepInfo(s.sweep_id, name, s.start_ns, s.end_ns, s.pattern))
        return out

    # -- sweeps ---------------------------------------------------------------------------

    def static_transforms(self) -> list[tuple[str, str, np.ndarray]]:
        """Every (parent, child, T_parent_child) on the static tf topics."""
        if self._static is None:
            out: list[tuple[str, str, np.ndarray]] = []
            try:
                for con, _t, raw in self._messages(self.choice.tf_static):
                    for t in self._deser(raw, con).transforms:
                        out.append(
                            (str(t.header.frame_id), str(t.child_frame_id), transform_matrix(t.transform))
                        )
            except RecordingError:
                pass
            self._static = out
        return list(self._static)

    def unaccounted_damage(self) -> list[DamageLike]:
        """Corrupt parts that belong to no known sweep (rosbags reports none separately)."""
        return []

    def sweeps(self, sweep_ids: set[int] | None = None) -> Iterator[Sweep]:
        """The sweeps asked for (all by default), in time order. A break in the file ends the
        stream with RecordingError after the sweeps before it."""
        wanted = None if sweep_ids is None else {int(i) for i in sweep_ids}
        for info in self.sweep_index():
            if wanted is None or info.sweep_id in wanted:
                yield self._read(info)
        if self.truncation is not None:
            raise RecordingError(self.truncation)

    def read_sweep(self, sweep_id: int) -> Sweep:
        for info in self.sweep_index():
            if info.sweep_id == int(sweep_id):
                return self._read(info)
        raise RecordingError(
            f"{self.path}: no sweep {sweep_id} (the recording has {len(self.sweep_index())} sweeps)"
        )

    def _read(self, info: SweepInfo) -> Sweep:
        ch = self.choice
        lo, hi = info.start_ns - self._margin_ns, info.end_ns + self._margin_ns + 1
        colours: dict[int, tuple[Any, Any]] = {}
        depths: dict[int, tuple[Any, Any]] = {}
        infos: dict[int, Any] = {}
        dinfos: dict[int, Any] = {}
        tf = TFBuffer(self.tf_tolerance_ns, self.tf_max_interp_gap_ns)
        for parent, child, m in self.static_transforms():
            tf.set_static(parent, child, m)
        topics = [ch.colour, ch.depth, ch.info, *ch.tf]
        if ch.depth_info and ch.depth_info != ch.info:
            topics.append(ch.depth_info)
        pad = self.pair_tolerance_ns
        for con, _t, raw in self._messages(topics, lo, hi):
            m = self._deser(raw, con)
            if con.topic in ch.tf:
                for t in m.transforms:
                    tr, q = t.transform.translation, t.transform.rotation
                    tf.add(
                        str(t.header.frame_id),
                        str(t.child_frame_id),
                        _stamp(t.header),
                        np.array([tr.x, tr.y, tr.z]),
                        np.array([q.x, q.y, q.z, q.w]),
                    )
                continue
            s = _stamp(m.header)
            if con.topic == ch.colour and info.start_ns <= s <= info.end_ns:
                colours[s] = (con, m)
            elif con.topic == ch.depth and info.start_ns - pad <= s <= info.end_ns + pad:
                depths[s] = (con, m)
            if con.topic == ch.info:
                infos[s] = m
            if con.topic == ch.depth_info:
                dinfos[s] = m
        sweep = Sweep(info.sweep_id, info.waypoint, info.start_ns, info.end_ns, pattern=info.pattern)
        stamps = sorted(colours)
        if info.sweep_id in self._stops:
            stamps = [s for s in self._stops[info.sweep_id] if s in colours]
        if not stamps:
            sweep.warnings.append(
                f"sweep {info.sweep_id}: no colour frames between t={info.start_ns / 1e9:.3f} "
                f"and t={info.end_ns / 1e9:.3f}"
            )
        for idx, s in enumerate(stamps):
            fr = self._frame(s, idx, colours[s], depths, infos, dinfos, tf, sweep.warnings)
            if fr is not None:
                sweep.frames.append(fr)
        return sweep

    def _nearest(self, table: dict[int, Any], stamp: int, tol: int | None = None) -> Any:
        hit = table.get(stamp)
        if hit is not None:
            return hit
        tol = self.pair_tolerance_ns if tol is None else tol
        best = min(table, key=lambda s: abs(s - stamp), default=None)
        if best is None or abs(best - stamp) > tol:
            return None
        return table[best]

    def _latest(self, table: dict[int, Any], stamp: int) -> Any:
        return self._nearest(table, stamp) or self._nearest(table, stamp, tol=1 << 62)

    def _frame(
        self,
        stamp: int,
        idx: int,
        colour: tuple[Any, Any],
        depths: dict[int, Any],
        infos: dict[int, Any],
        dinfos: dict[int, Any],
        tf: TFBuffer,
        warnings: list[str],
    ) -> Frame | None:
        ch = self.choice
        t_s = f"frame {idx} (t={stamp / 1e9:.3f})"
        dep = self._nearest(depths, stamp)
        if dep is None:
            warnings.append(f"{t_s}: no depth image within {self.pair_tolerance_ns / 1e6:.0f} ms, skipped")
            return None
        inf = self._latest(infos, stamp)
        if inf is None:
            warnings.append(f"{t_s}: no camera_info on {ch.info}, skipped")
            return None
        cframe = str(colour[1].header.frame_id)
        pose = tf.lookup(self.map_frame, cframe, stamp)
        if pose is None:
            warnings.append(f"{t_s}: {tf.why_missing(self.map_frame, cframe, stamp)}, skipped")
            return None
        k = _intrinsics(inf)
        try:
            rgb = self._colour(*colour)
            depth = self._depth(*dep)
        except images.ImageDecodeError as e:
            warnings.append(f"{t_s}: {e}, skipped")
            return None
        dframe = str(dep[1].header.frame_id)
        if (k.width, k.height) != (rgb.shape[1], rgb.shape[0]):
            warnings.append(
                f"{t_s}: colour {rgb.shape[1]}x{rgb.shape[0]} but camera_info {k.width}x{k.height}, skipped"
            )
            return None
        if dframe != cframe or depth.shape != rgb.shape[:2]:
            dinf = self._latest(dinfos, _stamp(dep[1].header)) if ch.depth_info else None
            if dinf is None:
                if dframe == cframe:
                    warnings.append(
                        f"{t_s}: depth {depth.shape[1]}x{depth.shape[0]} differs from colour "
                        f"{rgb.shape[1]}x{rgb.shape[0]} and has no camera_info of its own, skipped"
                    )
                    return None
                warnings.append(
                    f"{t_s}: depth on {dframe} (not {cframe}) has no camera_info of its own, skipped"
                )
                return None
            kd = _intrinsics(dinf)
            if (kd.width, kd.height) != (depth.shape[1], depth.shape[0]):
                warnings.append(
                    f"{t_s}: depth {depth.shape[1]}x{depth.shape[0]} but its camera_info "
                    f"{kd.width}x{kd.height}, skipped"
                )
                return None
            T = np.eye(4) if dframe == cframe else tf.lookup(cframe, dframe, stamp)
            if T is None:
                warnings.append(f"{t_s}: {tf.why_missing(cframe, dframe, stamp)}, skipped")
                return None
            depth = reproject_depth(depth, kd, k, T)
        return Frame(stamp, rgb, depth, k, pose, index=idx, camera_frame=cframe)

    def _colour(self, con: Any, m: Any) -> np.ndarray:
        try:
            if con.msgtype == _COMPRESSED:
                return images.color_from_compressed(m.format, m.data)
            return images.color_from_image(m.encoding, int(m.height), int(m.width), int(m.step), m.data)
        except images.UnknownEncodingError as e:
            raise RecordingError(f"{self.path}: {e} on topic {con.topic}") from None

    def _depth(self, con: Any, m: Any) -> np.ndarray:
        try:
            if con.msgtype == _COMPRESSED:
                return images.depth_from_compressed(m.format, m.data)
            return images.depth_from_image(
                m.encoding, int(m.height), int(m.width), int(m.step), int(m.is_bigendian), m.data
            )
        except images.UnknownEncodingError as e:
            raise RecordingError(f"{self.path}: {e} on topic {con.topic}") from None

    def read_map(self) -> OccupancyMap | None:
        """The last occupancy grid on the map topic, or None."""
        last = None
        try:
            for con, _t, raw in self._messages([self.choice.map] if self.choice.map else []):
                last = self._deser(raw, con)
        except RecordingError:
            pass
        if last is None:
            return None
        try:
            info = last.info
            grid = np.asarray(last.data, np.int8).reshape(int(info.height), int(info.width)).copy()
            return OccupancyMap(
                grid, float(info.resolution), (float(info.origin.position.x), float(info.origin.position.y))
            )
        except Exception as e:  # noqa: BLE001
            raise self._fail(f"bad occupancy grid on {self.choice.map}", e) from None

    def __enter__(self) -> RosbagsReader:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        try:
            self._reader.close()
        except Exception:  # noqa: BLE001
            pass
