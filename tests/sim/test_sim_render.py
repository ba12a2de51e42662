"""The RGB-D renderer and the meshes on a hand-made room (no world file, no dynamics)."""

from __future__ import annotations

import numpy as np
import pytest

from hcviz.geometry import R_LINK_OPTICAL, CameraIntrinsics, make_pose, rot_y, rot_z, transform_points
from hcviz.sim.dynamics import ChairState, PersonState, SceneState
from hcviz.sim.meshes import chair_mesh, chair_style, person_look, person_mesh, static_meshes
from hcviz.sim.render import OfficeRenderer
from hcviz.sim.world import Room, Surface, Table, Wall, World, rect

K = CameraIntrinsics.xtion(160, 120)
T_NOON = 1772452800.0  # 2026-03-02 12:00 UTC


def room_world() -> World:
    """A 6 m x 6 m room centred on the origin; a desk in the +y half; a safebox in the -y half."""
    walls = [Wall(-3, -3, 3, -3), Wall(3, -3, 3, 3), Wall(3, 3, -3, 3), Wall(-3, 3, -3, -3)]
    desk = Table("desk1", "R", "desk", rect(-0.8, 1.5, 0.8, 2.3), 0.74)
    safe = Surface("safe1", "R", "safebox", rect(1.5, -2.4, 2.1, -1.8), 0.8)
    return World("test-room", [Room("R", "office", rect(-3, -3, 3, 3))], walls, [desk], [safe])


def cam(x: float, y: float, z: float, yaw_deg: float, tilt_deg: float) -> np.ndarray:
    """T_map_camera (optical) for a camera at (x, y, z) looking along yaw, tilt positive up."""
    R = rot_z(np.radians(yaw_deg)) @ rot_y(-np.radians(tilt_deg))
    return make_pose(R, [x, y, z]) @ make_pose(R_LINK_OPTICAL, [0, 0, 0])


def state(chairs=(), people=()) -> SceneState:
    return SceneState(T_NOON, tuple(chairs), tuple(people))


@pytest.fixture(scope="module")
def renderer() -> OfficeRenderer:
    r = OfficeRenderer(room_world(), K, seed=3, clutter=False)
    r.set_state(state([ChairState("c1", 0.0, 1.2, np.pi / 2, "desk1", None)]))
    return r


def test_wall_depth_known_distance(renderer: OfficeRenderer) -> None:
    # looking at the +x wall (inner face at x = 2.95) from the origin, level
    T = cam(0.0, 0.0, 1.5, 0.0, 0.0)
    ideal = renderer.render(T, noise=False)
    centre = ideal.depth[50:70, 70:90]
    assert np.allclose(centre, 2.95, atol=1e-3)
    noisy = renderer.render(T, rng=np.random.default_rng(0))
    c = noisy.depth[40:80, 60:100]
    ok = np.isfinite(c)
    assert ok.mean() > 0.85
    err = c[ok] - 2.95
    assert abs(np.median(err)) < 0.015
    # structured-light noise at ~3 m: a centimetre or so, and depth takes few distinct values (quantised)
    assert 0.002 < err.std() < 0.03
    assert len(np.unique(c[ok])) < 12
    assert noisy.depth.dtype == np.float32 and noisy.color.dtype == np.uint8
    assert noisy.color.shape == (K.height, K.width, 3)


def test_tabletop_backprojects_to_horizontal_plane(renderer: OfficeRenderer) -> None:
    T = cam(0.0, 0.0, 1.7, 90.0, -30.0)
    res = renderer.render(T, rng=np.random.default_rng(1))
    inst_table = [i for i, (k, o) in res.labels.items() if (k, o) == ("table", "desk1")]
    assert inst_table
    mask = (res.instance == inst_table[0]) & np.isfinite(res.depth)
    assert mask.sum() > 300
    d = np.where(mask, res.depth, np.nan)
    pts = transform_points(T, K.backproject(d))
    top = pts[np.abs(pts[:, 2] - 0.74) < 0.05]
    assert len(top) > 0.8 * len(pts)  # the legs are a small part; the top dominates
    assert abs(np.median(top[:, 2]) - 0.74) < 0.01
    # plane fit: normal within 3 degrees of vertical
    c = top - top.mean(axis=0)
    normal = np.linalg.svd(c, full_matrices=False)[2][-1]
    assert np.degrees(np.arccos(abs(normal[2]))) < 3.0
    # and the points lie over the table's polygon
    assert (top[:, 0] > -0.85).all() and (top[:, 0] < 0.85).all()
    assert (top[:, 1] > 1.45).all() and (top[:, 1] < 2.35).all()


def test_instance_labels_cover_the_chair(renderer: OfficeRenderer) -> None:
    T = cam(0.0, -0.6, 1.7, 90.0, -30.0)
    res = renderer.render(T, rng=np.random.default_rng(2))
    boxes = renderer.boxes(res)
    chairs = [b for b in boxes if b["kind"] == "chair"]
    assert len(chairs) == 1 and chairs[0]["id"] == "c1"
    b = chairs[0]
    inst = b["instance"]
    ys, xs = np.nonzero(res.instance == inst)
    assert b["visible_pixels"] == len(xs) > 200
    assert b["box"] == [xs.min(), ys.min(), xs.max(), ys.max()]
    # the chair's pixels back-project into the chair's footprint (0.5 m around its seat centre)
    d = np.where(res.instance == inst, res.depth, np.nan)
    pts = transform_points(T, K.backproject(d))
    assert len(pts) > 100
    assert np.percentile(np.abs(pts[:, 0] - 0.0), 95) < 0.4
    assert np.percentile(np.abs(pts[:, 1] - 1.2), 95) < 0.4
    assert pts[:, 2].max() < 1.1


def test_occlusion_fraction() -> None:
    r = OfficeRenderer(room_world(), K, seed=0, clutter=False)
    # the chair behind a standing person: partly occluded
    r.set_state(
        state(
            [ChairState("c1", 0.0, 1.2, -np.pi / 2, "desk1", None)],
            [PersonState("p1", 0.25, 0.5, -np.pi / 2, "standing", None, "walking")],
        )
    )
    T = cam(0.0, -0.8, 1.7, 90.0, -20.0)
    res = r.render(T, rng=np.random.default_rng(0))
    by_id = {b["id"]: b for b in r.boxes(res, occlusion=True)}
    assert by_id["p1"]["occluded"] < 0.1
    assert 0.3 < by_id["c1"]["occluded"] < 0.8


def test_determinism() -> None:
    w = room_world()
    st = state([ChairState("c1", 0.5, 1.0, 1.0, "desk1", None)])
    T = cam(0.0, -0.5, 1.7, 80.0, -30.0)
    a, b = OfficeRenderer(w, K, seed=5), OfficeRenderer(w, K, seed=5)
    a.set_state(st)
    b.set_state(st)
    ra, rb = a.render(T, rng=np.random.default_rng(9)), b.render(T, rng=np.random.default_rng(9))
    assert np.array_equal(ra.color, rb.color)
    assert np.array_equal(ra.depth, rb.depth, equal_nan=True)
    assert np.array_equal(ra.instance, rb.instance)
    rc = a.render(T, rng=np.random.default_rng(10))
    assert np.array_equal(ra.instance, rc.instance)  # same geometry
    assert not np.array_equal(ra.depth, rc.depth, equal_nan=True)  # different noise
    assert not np.array_equal(ra.color, rc.color)
    c = OfficeRenderer(w, K, seed=6)  # another seed: other materials, other clutter
    c.set_state(st)
    assert not np.array_equal(c.render(T, rng=np.random.default_rng(9)).color, ra.color)


def test_sitting_person_sits_on_the_seat() -> None:
    style = chair_style("c7", 0)
    chair = chair_mesh("c7", 1.0, 2.0, 0.7, style)
    look = person_look("p7", 0)
    sitter = person_mesh("p7", 1.0, 2.0, 0.7, "sitting", look, seat_height=style.seat_height)
    v = sitter.vertices
    near = np.hypot(v[:, 0] - 1.0, v[:, 1] - 2.0) < 0.15
    above = v[near & (v[:, 2] > 0.25)]
    # the lowest body point over the seat rests on it (within 2 cm), not inside the chair
    assert abs(above[:, 2].min() - style.seat_height) < 0.02
    # the knees are forward (along yaw 0.7): the thighs reach ~0.3 m in front of the seat centre
    fwd = (v[:, 0] - 1.0) * np.cos(0.7) + (v[:, 1] - 2.0) * np.sin(0.7)
    knees = v[(v[:, 2] > style.seat_height) & (v[:, 2] < style.seat_height + 0.2)]
    kf = (knees[:, 0] - 1.0) * np.cos(0.7) + (knees[:, 1] - 2.0) * np.sin(0.7)
    assert kf.max() > 0.3
    assert fwd.min() > -0.45
    # seated head well below a standing one; feet on the floor
    standing = person_mesh("p7", 1.0, 2.0, 0.7, "standing", look)
    assert abs(standing.vertices[:, 2].max() - look.height) < 0.06
    assert sitter.vertices[:, 2].max() < look.height - 0.3
    assert abs(sitter.vertices[:, 2].min()) < 0.01 and abs(standing.vertices[:, 2].min()) < 0.01
    # chair seat top at the style's seat height
    assert chair.kind == "chair" and sitter.kind == "person"


def test_people_heights_and_styles_vary() -> None:
    heights = [person_look(f"p{i}", 0).height for i in range(40)]
    assert 1.55 <= min(heights) and max(heights) <= 1.95 and np.std(heights) > 0.05
    styles = {chair_style(f"c{i}", 0).style for i in range(40)}
    assert len(styles) >= 3
    seats = [chair_style(f"c{i}", 0).seat_color for i in range(40)]
    assert np.std(np.asarray(seats), axis=0).min() > 0.05  # no single chair colour


def test_static_meshes_kinds_and_clutter() -> None:
    w = room_world()
    meshes = static_meshes(w, seed=0, clutter=True)
    kinds = {m.kind for m in meshes}
    assert {"wall", "floor", "table", "surface", "clutter"} <= kinds
    table = next(m for m in meshes if m.kind == "table")
    # legs: the table mesh reaches the floor, its top at the table height
    assert table.vertices[:, 2].min() < 0.01 and abs(table.vertices[:, 2].max() - 0.74) < 1e-5
    safe = next(m for m in meshes if m.kind == "surface")
    assert abs(safe.vertices[:, 2].max() - 0.8) < 1e-5
    legacy = table.to_legacy()
    assert len(legacy.triangles) == table.n_triangles


def test_no_depth_beyond_max_range() -> None:
    walls = [Wall(-1, -1, 14, -1), Wall(14, -1, 14, 1), Wall(14, 1, -1, 1), Wall(-1, 1, -1, -1)]
    w = World("corridor", [Room("C", "corridor", rect(-1, -1, 14, 1))], walls, [])
    r = OfficeRenderer(w, K, seed=0, clutter=False)
    r.set_state(state())
    res = r.render(cam(0.0, 0.0, 1.2, 0.0, 0.0), rng=np.random.default_rng(0))
    d = res.depth[np.isfinite(res.depth)]
    assert d.max() <= 8.0 and d.min() >= 0.45
    assert np.isnan(res.depth[K.height // 2, K.width // 2])  # the far wall is 13.95 m away
    assert np.isfinite(res.true_depth[K.height // 2, K.width // 2])


@pytest.mark.parametrize("stride", [2, 3])
def test_full_resolution_matches_exact_raycast(stride: int) -> None:
    """The cell plane-fill is exact: compare against a brute-force full-resolution cast."""
    import open3d as o3d

    r = OfficeRenderer(room_world(), K, seed=1, clutter=True, stride=stride)
    r.set_state(
        state(
            [ChairState("c1", 0.3, 1.1, 2.0, "desk1", None)],
            [PersonState("p1", -0.5, 0.8, 0.0, "standing", None, "desk")],
        )
    )
    T = cam(0.1, -0.4, 1.7, 85.0, -25.0)
    res = r.render(T, noise=False)
    rays = r._rays(T, r._rays_opt)
    hit = r._scene.cast_rays(o3d.core.Tensor(rays))
    exact = hit["t_hit"].numpy().reshape(K.height, K.width)
    both = np.isfinite(exact) & np.isfinite(res.true_depth)
    assert (np.isfinite(exact) == np.isfinite(res.true_depth)).mean() > 0.998
    close = np.abs(exact[both] - res.true_depth[both]) < 5e-3
    assert close.mean() > 0.998
