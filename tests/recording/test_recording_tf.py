"""The TF buffer: chains, interpolation, tolerance, disconnected frames."""

from __future__ import annotations

import numpy as np

from hcviz.geometry import make_pose, matrix_to_quat_xyzw, rot_x, rot_z
from hcviz.recording.tf import TFBuffer, slerp_xyzw

S = 1_000_000_000


def test_chain_through_static_and_dynamic_edges() -> None:
    b = TFBuffer()
    a = make_pose(rot_z(0.3), [1.0, 2.0, 0.0])
    c = make_pose(rot_x(0.2), [0.0, 0.1, 1.2])
    d = make_pose(rot_z(-1.0), [0.05, 0.0, 0.0])
    b.add_matrix("map", "odom", 10 * S, a)
    b.add_matrix("odom", "base", 10 * S, c)
    b.set_static("base", "cam", d)
    np.testing.assert_allclose(b.lookup("map", "cam", 10 * S), a @ c @ d, atol=1e-12)
    np.testing.assert_allclose(b.lookup("cam", "map", 10 * S), np.linalg.inv(a @ c @ d), atol=1e-12)
    np.testing.assert_allclose(b.lookup("odom", "cam", 10 * S), c @ d, atol=1e-12)
    assert b.lookup("map", "nowhere", 10 * S) is None
    b.set_static("other_root", "x", np.eye(4))
    assert b.lookup("map", "x", 10 * S) is None
    assert "not connected" in b.why_missing("map", "x", 10 * S)


def test_interpolation_and_tolerance() -> None:
    b = TFBuffer(tolerance_ns=S // 2, max_interp_gap_ns=2 * S)
    b.add_matrix("map", "base", 0, make_pose(rot_z(0.0), [0.0, 0.0, 0.0]))
    b.add_matrix("map", "base", 2 * S, make_pose(rot_z(1.0), [2.0, 0.0, 0.0]))
    mid = b.lookup("map", "base", S)
    np.testing.assert_allclose(mid, make_pose(rot_z(0.5), [1.0, 0.0, 0.0]), atol=1e-12)
    # beyond the last sample: the latest one within the tolerance, else nothing
    np.testing.assert_allclose(b.lookup("map", "base", 2 * S + S // 4)[:3, 3], [2.0, 0.0, 0.0])
    assert b.lookup("map", "base", 3 * S) is None
    assert "no transform map -> base" in b.why_missing("map", "base", 3 * S)
    # samples too far apart are not interpolated
    b.add_matrix("map", "base", 10 * S, make_pose(np.eye(3), [9.0, 0.0, 0.0]))
    assert b.lookup("map", "base", 6 * S) is None
    # out-of-order insertion keeps the history sorted
    b.add_matrix("map", "base", S, make_pose(np.eye(3), [5.0, 0.0, 0.0]))
    np.testing.assert_allclose(b.lookup("map", "base", S)[:3, 3], [5.0, 0.0, 0.0])
    b.prune_before(9 * S)
    assert b.lookup("map", "base", S) is None
    np.testing.assert_allclose(b.lookup("map", "base", 10 * S)[:3, 3], [9.0, 0.0, 0.0])


def test_slerp_takes_the_short_way() -> None:
    q0 = matrix_to_quat_xyzw(rot_z(0.1))
    q1 = -matrix_to_quat_xyzw(rot_z(0.3))  # same rotation, other hemisphere
    q = slerp_xyzw(q0, q1, 0.5)
    np.testing.assert_allclose(abs(np.dot(q, matrix_to_quat_xyzw(rot_z(0.2)))), 1.0, atol=1e-12)
