"""A small TF buffer: resolve a transform between two frames at a time through any chain.

Each child frame has one parent (a tree, as in ROS tf2). Static edges hold for all time. A dynamic
edge is looked up at a stamp by interpolating (slerp / lerp) between the two samples that bracket
it when they are at most ``max_interp_gap_ns`` apart; otherwise the nearest sample within
``tolerance_ns`` (the latest before the stamp preferred) is taken; otherwise the lookup fails.
"""

from __future__ import annotations

import bisect
from dataclasses import dataclass, field

import numpy as np

from hcviz.geometry import matrix_to_quat_xyzw, quat_xyzw_to_matrix


def slerp_xyzw(q0: np.ndarray, q1: np.ndarray, a: float) -> np.ndarray:
    """Spherical interpolation between unit quaternions (x, y, z, w)."""
    d = float(np.dot(q0, q1))
    if d < 0.0:
        q1, d = -q1, -d
    if d > 0.9995:
        q = q0 + a * (q1 - q0)
        near: np.ndarray = q / np.linalg.norm(q)
        return near
    th = np.arccos(min(d, 1.0))
    s = np.sin(th)
    far: np.ndarray = (np.sin((1 - a) * th) * q0 + np.sin(a * th) * q1) / s
    return far


@dataclass
class _Edge:
    parent: str
    stamps: list[int] = field(default_factory=list)
    trans: list[np.ndarray] = field(default_factory=list)
    quats: list[np.ndarray] = field(default_factory=list)
    static: np.ndarray | None = None


def _pose(t: np.ndarray, q: np.ndarray) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3] = quat_xyzw_to_matrix(q)
    m[:3, 3] = t
    return m


class TFBuffer:
    """Transforms ``T_parent_child`` over time; :meth:`lookup` chains them."""

    def __init__(self, tolerance_ns: int = 500_000_000, max_interp_gap_ns: int = 2_000_000_000) -> None:
        self.tolerance_ns = int(tolerance_ns)
        self.max_interp_gap_ns = int(max_interp_gap_ns)
        self._edges: dict[str, _Edge] = {}

    @property
    def frames(self) -> set[str]:
        """Every frame named by an edge."""
        out = set(self._edges)
        out.update(e.parent for e in self._edges.values())
        return out

    def _edge(self, parent: str, child: str) -> _Edge:
        e = self._edges.get(child)
        if e is None or e.parent != parent:
            # A re-parented frame starts a fresh history (tf2 keeps one parent per child).
            e = _Edge(parent)
            self._edges[child] = e
        return e

    def set_static(self, parent: str, child: str, matrix: np.ndarray) -> None:
        """Add a static transform (valid at every time)."""
        self._edge(parent, child).static = np.asarray(matrix, dtype=np.float64)

    def add(
        self, parent: str, child: str, stamp_ns: int, translation: np.ndarray, quat_xyzw: np.ndarray
    ) -> None:
        """Add a dynamic sample of T_parent_child at ``stamp_ns``."""
        e = self._edge(parent, child)
        e.static = None
        t = np.asarray(translation, dtype=np.float64)
        q = np.asarray(quat_xyzw, dtype=np.float64)
        stamp_ns = int(stamp_ns)
        if not e.stamps or stamp_ns > e.stamps[-1]:
            e.stamps.append(stamp_ns)
            e.trans.append(t)
            e.quats.append(q)
            return
        i = bisect.bisect_left(e.stamps, stamp_ns)
        if i < len(e.stamps) and e.stamps[i] == stamp_ns:
            e.trans[i], e.quats[i] = t, q
        else:
            e.stamps.insert(i, stamp_ns)
            e.trans.insert(i, t)
            e.quats.insert(i, q)

    def add_matrix(self, parent: str, child: str, stamp_ns: int, matrix: np.ndarray) -> None:
        """Add a dynamic sample given as a 4x4 matrix."""
        m = np.asarray(matrix, dtype=np.float64)
        self.add(parent, child, stamp_ns, m[:3, 3], matrix_to_quat_xyzw(m[:3, :3]))

    def prune_before(self, stamp_ns: int) -> None:
        """Forget dynamic samples older than ``stamp_ns`` (keeps the last one before it)."""
        for e in self._edges.values():
            i = bisect.bisect_left(e.stamps, int(stamp_ns)) - 1
            if i > 0:
                del e.stamps[:i], e.trans[:i], e.quats[:i]

    def _edge_at(self, e: _Edge, stamp_ns: int) -> np.ndarray | None:
        if e.static is not None:
            return e.static
        st = e.stamps
        if not st:
            return None
        i = bisect.bisect_left(st, stamp_ns)
        if i < len(st) and st[i] == stamp_ns:
            return _pose(e.trans[i], e.quats[i])
        if 0 < i < len(st) and st[i] - st[i - 1] <= self.max_interp_gap_ns:
            a = (stamp_ns - st[i - 1]) / (st[i] - st[i - 1])
            t = (1 - a) * e.trans[i - 1] + a * e.trans[i]
            return _pose(t, slerp_xyzw(e.quats[i - 1], e.quats[i], a))
        if i > 0 and stamp_ns - st[i - 1] <= self.tolerance_ns:
            return _pose(e.trans[i - 1], e.quats[i - 1])
        if i < len(st) and st[i] - stamp_ns <= self.tolerance_ns:
            return _pose(e.trans[i], e.quats[i])
        return None

    def _to_root(self, frame: str, stamp_ns: int) -> tuple[str, np.ndarray] | None:
        t = np.eye(4)
        seen = {frame}
        while frame in self._edges:
            e = self._edges[frame]
            m = self._edge_at(e, stamp_ns)
            if m is None:
                return None
            t = m @ t
            frame = e.parent
            if frame in seen:  # a cycle: not a tree
                return None
            seen.add(frame)
        return frame, t

    def lookup(self, target: str, source: str, stamp_ns: int) -> np.ndarray | None:
        """``T_target_source`` at ``stamp_ns`` (maps points in ``source`` to ``target``), or None
        when the frames are not connected or an edge has no sample close enough in time."""
        a = self._to_root(source, int(stamp_ns))
        b = self._to_root(target, int(stamp_ns))
        if a is None or b is None or a[0] != b[0]:
            return None
        t: np.ndarray = np.linalg.inv(b[1]) @ a[1]
        return t

    def why_missing(self, target: str, source: str, stamp_ns: int) -> str:
        """A short explanation of why :meth:`lookup` fails."""
        for frame in (source, target):
            f = frame
            seen = {f}
            while f in self._edges:
                e = self._edges[f]
                if self._edge_at(e, int(stamp_ns)) is None:
                    near = ""
                    if e.stamps:
                        i = bisect.bisect_left(e.stamps, int(stamp_ns))
                        gaps = [
                            abs(e.stamps[j] - int(stamp_ns)) for j in (i - 1, i) if 0 <= j < len(e.stamps)
                        ]
                        near = f", nearest sample {min(gaps) / 1e9:.3f} s away"
                    return f"no transform {e.parent} -> {f} near t={stamp_ns / 1e9:.3f}{near}"
                f = e.parent
                if f in seen:
                    return f"TF cycle through {f}"
                seen.add(f)
        ra = self._to_root(source, int(stamp_ns))
        rb = self._to_root(target, int(stamp_ns))
        roots = (ra[0] if ra else source, rb[0] if rb else target)
        return f"frames {target} and {source} are not connected (roots {roots[1]} and {roots[0]})"
