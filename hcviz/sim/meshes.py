"""Triangle meshes of the simulated office: walls, floor, tables, surfaces, chairs, people, clutter.

Every builder returns a :class:`Mesh`: numpy vertices and triangles plus, per triangle, a base
colour (linear RGB in [0, 1]) and two texture amplitudes (low / high spatial frequency), and the
object's semantic ``kind`` ("wall", "floor", "ceiling", "table", "surface", "chair", "person",
"clutter") and ``obj_id`` (the world's table / chair / person id, or a made-up one).
Primitives come from Open3D (legacy ``TriangleMesh.create_*``), are cached in unit form and are
placed with numpy, so rebuilding the dynamic part of a scene per sweep is cheap.

Conventions (map frame, z up, floor at z = 0):

* A chair's (x, y) is the centre of its seat; its ``yaw`` is the direction a seated person faces
  (the backrest is behind, at -yaw).
* A person's (x, y) is the point between the feet (standing) or the hips (sitting); ``yaw`` is the
  direction they face. A sitting person is placed on the seat of their chair, legs forward.
"""

from __future__ import annotations

import colorsys
import functools
import hashlib
from dataclasses import dataclass, field
from typing import cast

import numpy as np
import open3d as o3d
import shapely
from shapely.geometry import MultiPoint, Point, Polygon

from hcviz.geometry import rot_z
from hcviz.sim.world import Surface, Table, Wall, World


def o3d_tensor(a: np.ndarray) -> o3d.core.Tensor:
    """``o3d.core.Tensor(a)``: a copy of a numpy array, its dtype kept, on the CPU."""
    # open3d's generated stub lists dtype and device as required; at runtime they default to the
    # array's dtype and CPU:0
    t: o3d.core.Tensor = o3d.core.Tensor(a)  # type: ignore[call-overload]
    return t


KINDS = ("wall", "floor", "ceiling", "table", "surface", "chair", "person", "clutter")
CHAIR_STYLES = ("office", "four_leg", "sled", "stool_back")
TRAINING_CHAIR_STYLES = (*CHAIR_STYLES, "armchair", "stool")
"""The detector's training scenes add upholstered armchairs and backless stools (never in recordings)."""


# --------------------------------------------------------------------------------------- meshes


@dataclass
class Mesh:
    """One object's triangles with per-triangle material; ``kind`` and ``obj_id`` name it."""

    vertices: np.ndarray
    """(N, 3) float32, map frame."""
    triangles: np.ndarray
    """(M, 3) int32."""
    colors: np.ndarray
    """(M, 3) float32 linear RGB base colour per triangle."""
    texture: np.ndarray
    """(M, 2) float32 texture amplitudes (low-, high-frequency) per triangle."""
    kind: str
    obj_id: str
    meta: dict[str, object] = field(default_factory=dict)

    def to_legacy(self) -> o3d.geometry.TriangleMesh:
        """An Open3D legacy mesh (vertex colours averaged from the triangle colours)."""
        m = o3d.geometry.TriangleMesh(
            o3d.utility.Vector3dVector(self.vertices.astype(np.float64)),
            o3d.utility.Vector3iVector(self.triangles.astype(np.int32)),
        )
        vc = np.zeros((len(self.vertices), 3))
        cnt = np.zeros(len(self.vertices))
        for k in range(3):
            np.add.at(vc, self.triangles[:, k], self.colors)
            np.add.at(cnt, self.triangles[:, k], 1.0)
        m.vertex_colors = o3d.utility.Vector3dVector(np.clip(vc / np.maximum(cnt, 1)[:, None], 0, 1))
        m.compute_vertex_normals()
        return m

    def to_tensor(self) -> o3d.t.geometry.TriangleMesh:
        """An Open3D tensor mesh (what RaycastingScene takes)."""
        m = o3d.t.geometry.TriangleMesh()
        m.vertex.positions = o3d_tensor(self.vertices.astype(np.float32))
        m.triangle.indices = o3d_tensor(self.triangles.astype(np.int32))
        return m

    @property
    def n_triangles(self) -> int:
        return int(len(self.triangles))


class MeshBuilder:
    """Accumulates placed primitives (boxes, cylinders, spheres, capsules, prisms) into one Mesh."""

    def __init__(self) -> None:
        self.v: list[np.ndarray] = []
        self.t: list[np.ndarray] = []
        self.c: list[np.ndarray] = []
        self.x: list[np.ndarray] = []
        self.n = 0

    def add(self, verts: np.ndarray, tris: np.ndarray, color, tex=(0.08, 0.04)) -> None:
        self.v.append(np.asarray(verts, dtype=np.float32))
        self.t.append(np.asarray(tris, dtype=np.int32) + self.n)
        m = len(tris)
        self.c.append(np.broadcast_to(np.asarray(color, dtype=np.float32), (m, 3)))
        self.x.append(np.broadcast_to(np.asarray(tex, dtype=np.float32), (m, 2)))
        self.n += len(verts)

    def box(self, center, size, color, yaw: float = 0.0, tex=(0.08, 0.04), R=None) -> None:
        v, t = _unit("box")
        rot = rot_z(yaw) if R is None else R
        self.add((v * np.asarray(size)) @ rot.T + np.asarray(center), t, color, tex)

    def cylinder(self, a, b, radius: float, color, tex=(0.06, 0.03), res: int = 8) -> None:
        """A capped cylinder from point a to point b."""
        a, b = np.asarray(a, float), np.asarray(b, float)
        axis = b - a
        length = float(np.linalg.norm(axis))
        v, t = _unit("cylinder", res)
        R = _rot_from_z(axis / max(length, 1e-9))
        self.add((v * [radius, radius, length]) @ R.T + (a + b) / 2, t, color, tex)

    def sphere(self, c, radius, color, tex=(0.06, 0.03), scale=(1.0, 1.0, 1.0)) -> None:
        v, t = _unit("sphere")
        self.add(v * radius * np.asarray(scale) + np.asarray(c), t, color, tex)

    def capsule(self, a, b, radius: float, color, tex=(0.06, 0.03)) -> None:
        self.cylinder(a, b, radius, color, tex)
        self.sphere(a, radius, color, tex)
        self.sphere(b, radius, color, tex)

    def prism(self, polygon, z0: float, z1: float, color, tex=(0.08, 0.04)) -> None:
        """A vertical prism over a convex polygon, from z0 to z1."""
        v, t = prism_mesh(polygon, z0, z1)
        self.add(v, t, color, tex)

    def build(self, kind: str, obj_id: str, **meta) -> Mesh:
        if not self.v:
            z = np.zeros((0, 3), np.float32)
            return Mesh(z, np.zeros((0, 3), np.int32), z, np.zeros((0, 2), np.float32), kind, obj_id, meta)
        return Mesh(
            np.concatenate(self.v),
            np.concatenate(self.t),
            np.ascontiguousarray(np.concatenate(self.c)),
            np.ascontiguousarray(np.concatenate(self.x)),
            kind,
            obj_id,
            meta,
        )


@functools.cache
def _unit(name: str, res: int = 8) -> tuple[np.ndarray, np.ndarray]:
    """Unit primitives centred at the origin: box 1×1×1, cylinder r=1 h=1 along z, sphere r=1."""
    if name == "box":
        m = o3d.geometry.TriangleMesh.create_box(1.0, 1.0, 1.0)
        m.translate((-0.5, -0.5, -0.5))
    elif name == "cylinder":
        m = o3d.geometry.TriangleMesh.create_cylinder(1.0, 1.0, res, 1)
    else:
        m = o3d.geometry.TriangleMesh.create_sphere(1.0, 4)
    v = np.asarray(m.vertices, dtype=np.float64).copy()
    t = np.asarray(m.triangles, dtype=np.int32).copy()
    v.setflags(write=False)
    t.setflags(write=False)
    return v, t


def _rot_from_z(d: np.ndarray) -> np.ndarray:
    """A rotation taking +z to unit vector d."""
    z = np.array([0.0, 0.0, 1.0])
    c = float(np.dot(z, d))
    if c > 1 - 1e-9:
        return np.eye(3)
    if c < -1 + 1e-9:
        return np.diag([1.0, -1.0, -1.0])
    ax = np.cross(z, d)
    s = np.linalg.norm(ax)
    k = ax / s
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    R: np.ndarray = np.eye(3) + s * K + (1 - c) * K @ K
    return R


def prism_mesh(polygon, z0: float, z1: float) -> tuple[np.ndarray, np.ndarray]:
    """Vertices and triangles of a closed vertical prism over a convex polygon."""
    p = np.asarray(polygon, dtype=np.float64)
    if len(p) > 1 and np.allclose(p[0], p[-1]):
        p = p[:-1]
    n = len(p)
    bot = np.column_stack([p, np.full(n, z0)])
    top = np.column_stack([p, np.full(n, z1)])
    v = np.vstack([bot, top])
    tris = []
    for i in range(1, n - 1):
        tris.append((0, i + 1, i))
        tris.append((n, n + i, n + i + 1))
    for i in range(n):
        j = (i + 1) % n
        tris.append((i, j, n + j))
        tris.append((i, n + j, n + i))
    return v, np.asarray(tris, dtype=np.int32)


def _flat_mesh(poly: Polygon, z: float) -> tuple[np.ndarray, np.ndarray]:
    """A horizontal triangulated (possibly non-convex) polygon at height z."""
    tri = shapely.constrained_delaunay_triangles(poly)
    vs, ts = [], []
    for k, g in enumerate(tri.geoms):
        c = np.asarray(cast(Polygon, g).exterior.coords)[:3]  # the pieces are triangles
        vs.append(np.column_stack([c, np.full(3, z)]))
        ts.append((3 * k, 3 * k + 1, 3 * k + 2))
    if not vs:
        return np.zeros((0, 3)), np.zeros((0, 3), np.int32)
    return np.vstack(vs), np.asarray(ts, dtype=np.int32)


# ------------------------------------------------------------------------------------ materials


def stable_rng(*keys) -> np.random.Generator:
    """A generator seeded from any hashable keys (stable across processes and Python runs)."""
    h = hashlib.blake2b(repr(keys).encode(), digest_size=16).digest()
    return np.random.default_rng(int.from_bytes(h, "little"))


def _srgb_to_linear(c) -> np.ndarray:
    c = np.asarray(c, dtype=np.float64)
    out: np.ndarray = np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)
    return out


def random_color(rng: np.random.Generator, family: str = "any") -> np.ndarray:
    """A random linear-RGB colour of a material family (wide variation within each)."""
    if family == "wood":
        h, s, v = rng.uniform(0.04, 0.12), rng.uniform(0.3, 0.75), rng.uniform(0.25, 0.85)
    elif family == "metal":
        h, s, v = rng.uniform(0, 1), rng.uniform(0.0, 0.15), rng.uniform(0.1, 0.85)
    elif family == "laminate":
        h, s, v = rng.uniform(0, 1), rng.uniform(0.0, 0.2), rng.uniform(0.55, 0.95)
    elif family == "wall":
        h, s, v = rng.uniform(0, 1), rng.uniform(0.0, 0.25), rng.uniform(0.6, 0.95)
    elif family == "floor":
        h, s, v = rng.uniform(0, 1), rng.uniform(0.0, 0.45), rng.uniform(0.2, 0.7)
    elif family == "skin":
        h, s, v = rng.uniform(0.03, 0.09), rng.uniform(0.25, 0.6), rng.uniform(0.3, 0.95)
    elif family == "dark":
        h, s, v = rng.uniform(0, 1), rng.uniform(0.0, 0.5), rng.uniform(0.05, 0.3)
    elif family == "fabric":
        h, s, v = rng.uniform(0, 1), rng.uniform(0.1, 0.9), rng.uniform(0.12, 0.9)
    else:
        h, s, v = rng.uniform(0, 1), rng.uniform(0.0, 1.0), rng.uniform(0.1, 0.95)
    return _srgb_to_linear(colorsys.hsv_to_rgb(h, s, v)).astype(np.float32)


def color_of_any(rng: np.random.Generator, families: tuple[str, ...]) -> np.ndarray:
    """A random colour of one of ``families`` (each equally likely)."""
    return random_color(rng, families[int(rng.integers(len(families)))])


# ------------------------------------------------------------------------------- static builders


def wall_mesh(wall: Wall, obj_id: str, rng: np.random.Generator) -> Mesh:
    """A wall segment as a box of its height and thickness."""
    a, b = np.array([wall.x0, wall.y0]), np.array([wall.x1, wall.y1])
    d = b - a
    length = float(np.linalg.norm(d))
    b_ = MeshBuilder()
    yaw = float(np.arctan2(d[1], d[0]))
    mid = (a + b) / 2
    b_.box(
        (mid[0], mid[1], wall.height / 2),
        (length + wall.thickness, wall.thickness, wall.height),
        random_color(rng, "wall"),
        yaw,
        tex=(rng.uniform(0.02, 0.1), rng.uniform(0.01, 0.05)),
    )
    return b_.build("wall", obj_id)


def floor_meshes(world: World, rng: np.random.Generator) -> list[Mesh]:
    """One floor polygon per room (own colour) over a base slab, and a ceiling at wall height."""
    out = []
    xmin, ymin, xmax, ymax = world.bounds()
    m = 1.0
    base = MeshBuilder()
    base.box(
        ((xmin + xmax) / 2, (ymin + ymax) / 2, -0.03),
        (xmax - xmin + 2 * m, ymax - ymin + 2 * m, 0.05),
        random_color(rng, "floor"),
        tex=(0.1, 0.05),
    )
    out.append(base.build("floor", "floor"))
    for room in world.rooms:
        poly = Polygon(room.polygon)
        if not poly.is_valid or poly.area <= 0:
            continue
        v, t = _flat_mesh(poly, 0.0)
        if len(t):
            b = MeshBuilder()
            b.add(v, t, random_color(rng, "floor"), (rng.uniform(0.03, 0.2), rng.uniform(0.02, 0.15)))
            out.append(b.build("floor", f"floor:{room.name}"))
    h = max((w.height for w in world.walls), default=2.5)
    ceil = MeshBuilder()
    ceil.box(
        ((xmin + xmax) / 2, (ymin + ymax) / 2, h + 0.025),
        (xmax - xmin + 2 * m, ymax - ymin + 2 * m, 0.05),
        random_color(rng, "wall"),
        tex=(0.03, 0.02),
    )
    out.append(ceil.build("ceiling", "ceiling"))
    return out


def table_mesh(table: Table, rng: np.random.Generator) -> Mesh:
    """A table: a top slab over its convex polygon at ``height`` and 4 legs (a pedestal if round).

    Counters and kitchen counters get a cabinet body under the top instead of legs.
    """
    poly = cast(Polygon, Polygon(table.polygon).convex_hull)  # the hull of a polygon with an area
    top_c = random_color(rng, "wood") if rng.random() < 0.5 else random_color(rng, "laminate")
    leg_c = color_of_any(rng, ("metal", "dark", "wood"))
    thick = float(rng.uniform(0.025, 0.045))
    b = MeshBuilder()
    b.prism(
        np.asarray(poly.exterior.coords),
        table.height - thick,
        table.height,
        top_c,
        tex=(rng.uniform(0.03, 0.15), rng.uniform(0.02, 0.1)),
    )
    z_leg = table.height - thick
    if table.kind == "counter":
        body = poly.buffer(-0.04)
        if body.is_empty or body.geom_type != "Polygon":
            body = poly
        b.prism(
            np.asarray(body.exterior.coords),
            0.0,
            z_leg,
            color_of_any(rng, ("laminate", "wood", "any")),
            tex=(0.05, 0.03),
        )
        return b.build("table", table.id)
    coords = np.asarray(poly.exterior.coords)[:-1]
    if len(coords) > 6:  # round / many-sided: a pedestal
        c = np.asarray(poly.centroid.coords[0])
        b.cylinder((c[0], c[1], 0.0), (c[0], c[1], z_leg), 0.04, leg_c)
        b.cylinder((c[0], c[1], 0.0), (c[0], c[1], 0.03), min(0.3, np.sqrt(poly.area) * 0.3), leg_c)
    else:
        # the minimum rectangle of a polygon with an area is a polygon
        rect = (
            np.asarray(cast(Polygon, poly.minimum_rotated_rectangle).exterior.coords)[:-1]
            if len(coords) != 4
            else coords
        )
        cen = rect.mean(axis=0)
        r = float(rng.uniform(0.02, 0.035))
        for p in rect:
            d = cen - p
            dn = d / max(np.linalg.norm(d), 1e-9)
            q = p + dn * 0.08
            if rng.random() < 0.5:
                b.cylinder((q[0], q[1], 0.0), (q[0], q[1], z_leg), r, leg_c)
            else:
                b.box((q[0], q[1], z_leg / 2), (2 * r, 2 * r, z_leg), leg_c)
    return b.build("table", table.id)


def surface_mesh(surface: Surface, rng: np.random.Generator) -> Mesh:
    """A flat non-table surface: a solid box (safebox, cabinet, shelf) or a low coffee table."""
    poly = cast(Polygon, Polygon(surface.polygon).convex_hull)  # the hull of a polygon with an area
    coords = np.asarray(poly.exterior.coords)
    b = MeshBuilder()
    if surface.kind == "coffee_table":
        top_c = color_of_any(rng, ("wood", "laminate", "dark"))
        b.prism(coords, surface.height - 0.03, surface.height, top_c, tex=(0.08, 0.05))
        inner = poly.buffer(-0.06)
        base = inner if not inner.is_empty and inner.geom_type == "Polygon" else poly
        # the minimum rectangle of a polygon with an area is a polygon
        legs = np.asarray(cast(Polygon, base.minimum_rotated_rectangle).exterior.coords)[:-1]
        for p in legs:
            b.box((p[0], p[1], (surface.height - 0.03) / 2), (0.04, 0.04, surface.height - 0.03), top_c)
    else:
        fam = {
            "safebox": ("metal", "dark"),
            "cabinet": ("laminate", "wood", "metal"),
            "shelf": ("wood", "laminate"),
        }.get(surface.kind, ("any",))
        b.prism(coords, 0.0, surface.height, color_of_any(rng, fam), tex=(0.05, 0.03))
    return b.build("surface", surface.id)


def clutter_meshes(
    world: World, rng: np.random.Generator, n_floor: int | None = None, on_tables: bool = True
) -> list[Mesh]:
    """Random clutter for domain randomisation: boxes, bins and plants on free floor near walls,
    and monitors / laptops / papers on some tables (never covering most of a top)."""
    out: list[Mesh] = []
    blocked = [Polygon(t.polygon).buffer(0.35) for t in world.tables]
    blocked += [Polygon(s.polygon).buffer(0.25) for s in world.surfaces]
    blocked += [Point(c.x, c.y).buffer(0.6) for c in world.chairs]
    blocked += [Point(w.x, w.y).buffer(0.9) for w in world.waypoints]
    blocked_u = shapely.union_all(blocked) if blocked else Polygon()
    walls = [shapely.LineString([(w.x0, w.y0), (w.x1, w.y1)]) for w in world.walls]
    walls_u = shapely.union_all(walls) if walls else None
    rooms = [Polygon(r.polygon) for r in world.rooms if Polygon(r.polygon).is_valid]
    if n_floor is None:
        n_floor = int(sum(r.area for r in rooms) / 12.0) + 2
    placed: list[Polygon] = []
    k = 0
    for _ in range(n_floor * 30):
        if k >= n_floor or not rooms:
            break
        room = rooms[int(rng.integers(len(rooms)))]
        x0, y0, x1, y1 = room.bounds
        p = Point(rng.uniform(x0, x1), rng.uniform(y0, y1))
        kind = ("box", "bin", "plant")[int(rng.integers(3))]
        rad = {"box": 0.35, "bin": 0.2, "plant": 0.3}[kind]
        foot = p.buffer(rad)
        if not room.buffer(-0.12).contains(foot) or foot.intersects(blocked_u):
            continue
        if walls_u is not None and p.distance(walls_u) > 1.2 and rng.random() < 0.7:
            continue  # mostly along walls
        if any(foot.intersects(q) for q in placed):
            continue
        placed.append(foot)
        out.append(_clutter_object(kind, p.x, p.y, rng, f"clutter{k}"))
        k += 1
    if on_tables:
        for t in world.tables:
            if rng.random() < 0.35:
                continue
            poly = Polygon(t.polygon)
            inner = poly.buffer(-0.15)
            if inner.is_empty or inner.geom_type != "Polygon":
                continue
            for _ in range(int(rng.integers(1, 3))):
                x0, y0, x1, y1 = inner.bounds
                p = Point(rng.uniform(x0, x1), rng.uniform(y0, y1))
                if not inner.contains(p):
                    continue
                out.append(_table_object(p.x, p.y, t.height, rng, f"clutter{k}"))
                k += 1
    return out


def _clutter_object(kind: str, x: float, y: float, rng: np.random.Generator, obj_id: str) -> Mesh:
    b = MeshBuilder()
    yaw = float(rng.uniform(0, np.pi))
    if kind == "box":
        for _ in range(int(rng.integers(1, 3))):
            sx, sy, sz = rng.uniform(0.25, 0.6), rng.uniform(0.25, 0.5), rng.uniform(0.15, 0.5)
            z = 0.0 if not b.v else float(max(v[:, 2].max() for v in b.v))
            b.box(
                (x, y, z + sz / 2),
                (sx, sy, sz),
                color_of_any(rng, ("wood", "any", "laminate")),
                yaw + rng.uniform(-0.3, 0.3),
                tex=(0.1, 0.06),
            )
    elif kind == "bin":
        h = rng.uniform(0.3, 0.7)
        b.cylinder((x, y, 0.0), (x, y, h), rng.uniform(0.12, 0.2), random_color(rng, "any"), res=10)
    else:
        h = rng.uniform(0.25, 0.45)
        b.cylinder((x, y, 0.0), (x, y, h), rng.uniform(0.1, 0.18), color_of_any(rng, ("any", "dark")), res=10)
        green = rng.uniform(0.25, 0.42)
        for _ in range(int(rng.integers(3, 7))):
            c = (x + rng.normal(0, 0.12), y + rng.normal(0, 0.12), h + rng.uniform(0.1, 0.9))
            col = _srgb_to_linear(
                colorsys.hsv_to_rgb(
                    green + rng.normal(0, 0.03), rng.uniform(0.4, 0.9), rng.uniform(0.15, 0.6)
                )
            ).astype(np.float32)
            b.sphere(c, rng.uniform(0.1, 0.22), col, tex=(0.2, 0.2), scale=(1, 1, rng.uniform(0.7, 1.4)))
    return b.build("clutter", obj_id, clutter=kind)


def _table_object(x: float, y: float, z: float, rng: np.random.Generator, obj_id: str) -> Mesh:
    b = MeshBuilder()
    yaw = float(rng.uniform(-np.pi, np.pi))
    r = rng.random()
    if r < 0.4:  # monitor on a stand
        w, h = rng.uniform(0.45, 0.65), rng.uniform(0.3, 0.4)
        dark = random_color(rng, "dark")
        b.box((x, y, z + 0.01), (0.2, 0.18, 0.02), dark, yaw)
        b.box((x, y, z + 0.12), (0.04, 0.04, 0.22), dark, yaw)
        b.box((x, y, z + 0.12 + h / 2), (0.03, w, h), dark, yaw, tex=(0.02, 0.01))
    elif r < 0.7:  # laptop / papers / books: low boxes
        b.box(
            (x, y, z + 0.015),
            (rng.uniform(0.2, 0.35), rng.uniform(0.2, 0.3), 0.03),
            random_color(rng, "any"),
            yaw,
        )
    else:  # mug / bottle
        hh = rng.uniform(0.1, 0.28)
        b.cylinder((x, y, z), (x, y, z + hh), rng.uniform(0.03, 0.05), random_color(rng, "any"), res=8)
    return b.build("clutter", obj_id, clutter="table_object")


def static_meshes(world: World, seed: int = 0, clutter: bool = True) -> list[Mesh]:
    """Every static mesh of a world: walls, floor, ceiling, tables, surfaces and (optionally) clutter."""
    rng = stable_rng("static", seed, world.name)
    meshes: list[Mesh] = []
    for i, w in enumerate(world.walls):
        meshes.append(wall_mesh(w, f"wall{i}", rng))
    meshes += floor_meshes(world, rng)
    for t in world.tables:
        meshes.append(table_mesh(t, stable_rng("table", seed, t.id)))
    for s in world.surfaces:
        meshes.append(surface_mesh(s, stable_rng("surface", seed, s.id)))
    if clutter:
        meshes += clutter_meshes(world, stable_rng("clutter", seed, world.name))
    return meshes


# ---------------------------------------------------------------------------------------- chairs


@dataclass(frozen=True)
class ChairStyle:
    """How one chair looks (stable per chair id and seed)."""

    style: str
    seat_height: float
    seat_width: float
    seat_depth: float
    back_height: float
    seat_color: tuple[float, float, float]
    frame_color: tuple[float, float, float]
    back_color: tuple[float, float, float]
    armrests: bool


def chair_style(chair_id: str, seed: int = 0, styles: tuple[str, ...] = CHAIR_STYLES) -> ChairStyle:
    """The style of a chair: one of ``styles`` with random sizes and colours."""
    rng = stable_rng("chair", seed, chair_id)
    style = styles[int(rng.integers(len(styles)))]
    seat = random_color(rng, "fabric")
    back = seat if rng.random() < 0.7 else random_color(rng, "any")
    frame = color_of_any(rng, ("metal", "dark", "wood", "any"))
    return ChairStyle(
        style=style,
        seat_height=float(rng.uniform(0.42, 0.5)) if style != "stool" else float(rng.uniform(0.45, 0.78)),
        seat_width=float(rng.uniform(0.42, 0.52)) * (1.3 if style == "armchair" else 1.0),
        seat_depth=float(rng.uniform(0.4, 0.5)),
        back_height=float(rng.uniform(0.3, 0.55))
        if style != "stool_back"
        else float(rng.uniform(0.15, 0.25)),
        seat_color=tuple(seat),
        frame_color=tuple(frame),
        back_color=tuple(back),
        armrests=bool(style == "office" and rng.random() < 0.6),
    )


def chair_mesh(chair_id: str, x: float, y: float, yaw: float, style: ChairStyle) -> Mesh:
    """A chair at (x, y) facing ``yaw``: seat, backrest, and a 5-star base or 4 legs or a sled."""
    b = MeshBuilder()
    R = rot_z(yaw)
    o = np.array([x, y, 0.0])

    def P(px, py, pz):  # local (forward, left, up) → map
        return o + R @ np.array([px, py, pz])

    s = style
    sh, sw, sd = s.seat_height, s.seat_width, s.seat_depth
    th = 0.06
    if s.style in ("armchair", "stool"):
        _soft_chair(b, P, s, yaw)
        return b.build("chair", chair_id, style=s.style, seat_height=sh)
    b.box(P(0, 0, sh - th / 2), (sd, sw, th), s.seat_color, yaw, tex=(0.1, 0.12))
    # backrest behind the seat
    bx = -sd / 2 - 0.03
    b.box(
        P(bx, 0, sh + 0.05 + s.back_height / 2),
        (0.05, sw * 0.95, s.back_height),
        s.back_color,
        yaw,
        tex=(0.1, 0.12),
    )
    if s.style == "office":
        col_h = sh - th
        b.cylinder(P(0, 0, 0.08), P(0, 0, col_h), 0.025, s.frame_color)
        for k in range(5):
            a = 2 * np.pi * k / 5 + 0.3
            tip = P(0.3 * np.cos(a), 0.3 * np.sin(a), 0.05)
            b.cylinder(P(0, 0, 0.08), tip, 0.018, s.frame_color, res=6)
            b.sphere(tip - np.array([0, 0, 0.025]), 0.025, s.frame_color)
        b.box(P(bx - 0.01, 0, sh + 0.03), (0.03, 0.06, 0.14), s.frame_color, yaw)
        if s.armrests:
            for side in (-1, 1):
                b.box(P(-0.02, side * (sw / 2 + 0.03), sh + 0.2), (sd * 0.6, 0.05, 0.03), s.frame_color, yaw)
                b.box(P(-0.05, side * (sw / 2 + 0.03), sh + 0.1), (0.04, 0.03, 0.2), s.frame_color, yaw)
    elif s.style == "sled":
        for side in (-1, 1):
            yy = side * (sw / 2 - 0.02)
            b.cylinder(P(sd / 2, yy, 0.01), P(-sd / 2, yy, 0.01), 0.012, s.frame_color, res=6)
            b.cylinder(P(sd / 2, yy, 0.01), P(sd / 2 - 0.05, yy, sh - th), 0.012, s.frame_color, res=6)
            b.cylinder(
                P(-sd / 2, yy, 0.01), P(bx, yy, sh + 0.05 + s.back_height), 0.012, s.frame_color, res=6
            )
    else:  # four legs
        r = 0.018 if s.style == "four_leg" else 0.014
        for fx in (-1, 1):
            for fy in (-1, 1):
                top = P(fx * (sd / 2 - 0.04), fy * (sw / 2 - 0.04), sh - th)
                bot = P(fx * (sd / 2 - 0.02), fy * (sw / 2 - 0.02), 0.0)
                b.cylinder(bot, top, r, s.frame_color, res=6)
        if s.style == "four_leg":
            for fy in (-1, 1):
                b.cylinder(
                    P(-sd / 2 + 0.02, fy * (sw / 2 - 0.04), sh - th),
                    P(bx, fy * (sw / 2 - 0.04), sh + 0.05 + s.back_height),
                    0.012,
                    s.frame_color,
                    res=6,
                )
    return b.build("chair", chair_id, style=s.style, seat_height=sh)


def _soft_chair(b: MeshBuilder, P, s: ChairStyle, yaw: float) -> None:
    """An upholstered armchair (thick seat, back and arms on short legs) or a round backless stool."""
    sh, sw, sd = s.seat_height, s.seat_width, s.seat_depth
    if s.style == "stool":
        r = 0.17 + 0.05 * (sw - 0.42) / 0.1
        b.cylinder(P(0, 0, sh - 0.05), P(0, 0, sh), r, s.seat_color, res=12)
        for k in range(4 if sh < 0.6 else 3):
            a = 2 * np.pi * k / (4 if sh < 0.6 else 3)
            b.cylinder(
                P(0.7 * r * np.cos(a), 0.7 * r * np.sin(a), sh - 0.05),
                P(r * np.cos(a), r * np.sin(a), 0.0),
                0.014,
                s.frame_color,
                res=6,
            )
        if sh > 0.6:  # a foot ring on bar stools
            for k in range(4):
                a0, a1 = 2 * np.pi * k / 4, 2 * np.pi * (k + 1) / 4
                z = 0.3
                b.cylinder(
                    P(0.85 * r * np.cos(a0), 0.85 * r * np.sin(a0), z),
                    P(0.85 * r * np.cos(a1), 0.85 * r * np.sin(a1), z),
                    0.01,
                    s.frame_color,
                    res=6,
                )
        return
    cushion = 0.16
    legs = max(0.05, sh - cushion)
    b.box(P(0, 0, legs + cushion / 2), (sd + 0.1, sw, cushion), s.seat_color, yaw, tex=(0.12, 0.15))
    b.box(
        P(-sd / 2 - 0.05, 0, legs + cushion + s.back_height / 2 + 0.05),
        (0.16, sw, s.back_height + 0.25),
        s.back_color,
        yaw,
        tex=(0.12, 0.15),
    )
    for side in (-1, 1):
        b.box(
            P(0, side * (sw / 2 + 0.07), legs + 0.2),
            (sd + 0.1, 0.14, 0.4 if legs < 0.3 else 0.3),
            s.seat_color,
            yaw,
            tex=(0.12, 0.15),
        )
        for fx in (-1, 1):
            b.cylinder(
                P(fx * sd / 2, side * sw / 2, 0.0),
                P(fx * sd / 2, side * sw / 2, legs),
                0.02,
                s.frame_color,
                res=6,
            )


# ---------------------------------------------------------------------------------------- people


@dataclass(frozen=True)
class PersonLook:
    """How one person looks: height, build and clothes (clothes may change per day)."""

    height: float
    build: float
    skin: tuple[float, float, float]
    hair: tuple[float, float, float]
    shirt: tuple[float, float, float]
    trousers: tuple[float, float, float]
    shoes: tuple[float, float, float]
    arm_swing: float


def person_look(person_id: str, seed: int = 0, day: int = 0) -> PersonLook:
    """Height 1.55–1.95 m and build are stable per person; the clothes change from day to day."""
    rng = stable_rng("person", seed, person_id)
    height = float(np.clip(rng.normal(1.75, 0.1), 1.55, 1.95))
    build = float(rng.uniform(0.85, 1.2))
    skin, hair = random_color(rng, "skin"), color_of_any(rng, ("dark", "wood", "metal"))
    crng = stable_rng("clothes", seed, person_id, day)
    return PersonLook(
        height=height,
        build=build,
        skin=tuple(skin),
        hair=tuple(hair),
        shirt=tuple(random_color(crng, "fabric")),
        trousers=tuple(color_of_any(crng, ("fabric", "dark"))),
        shoes=tuple(random_color(crng, "dark")),
        arm_swing=float(crng.uniform(-0.25, 0.25)),
    )


def person_mesh(
    person_id: str,
    x: float,
    y: float,
    yaw: float,
    posture: str,
    look: PersonLook,
    *,
    seat_height: float = 0.46,
    activity: str = "",
) -> Mesh:
    """An articulated person (capsules and boxes) standing or sitting, facing ``yaw``.

    Sitting: the hips rest on a seat of ``seat_height`` centred at (x, y), thighs forward along
    ``yaw``, shins down to the floor, forearms forward as if at a desk.
    """
    h, w = look.height, look.build
    s = h / 1.75
    R = rot_z(yaw)
    o = np.array([x, y, 0.0])

    def P(px, py, pz):
        return o + R @ np.array([px, py, pz])

    b = MeshBuilder()
    r_thigh, r_shin, r_uarm, r_farm = 0.07 * s * w, 0.05 * s * w, 0.045 * s * w, 0.036 * s * w
    hip_w = 0.09 * s * w
    sh_w = 0.19 * s * w
    thigh, shin = 0.43 * s, 0.44 * s
    uarm, farm = 0.3 * s, 0.27 * s
    torso_len = 0.5 * s
    head_r = 0.105 * s
    fabric = (0.12, 0.18)
    if posture == "sitting":
        hip_z = seat_height + r_thigh
        hx = -0.08
        hip_c = P(hx, 0, hip_z)
        for side in (-1, 1):
            hip = P(hx, side * hip_w, hip_z)
            knee = P(hx + thigh, side * hip_w * 1.1, hip_z + 0.02)
            ankle = P(hx + thigh + 0.05, side * hip_w * 1.1, 0.09)
            b.capsule(hip, knee, r_thigh, look.trousers, fabric)
            b.capsule(knee, ankle, r_shin, look.trousers, fabric)
            b.box(ankle + R @ np.array([0.06, 0, -0.05]), (0.25 * s, 0.09 * s, 0.08), look.shoes, yaw)
        recline = 0.1
        up = np.array([-np.sin(recline), 0.0, np.cos(recline)])
    else:
        hip_z = (thigh + shin) + 0.08 * s
        hip_c = P(0, 0, hip_z)
        walk = activity in ("walking", "walk")
        for side in (-1, 1):
            stride = 0.25 * side if walk else 0.03 * side * look.arm_swing
            hip = P(0, side * hip_w, hip_z)
            knee = P(stride * 0.5, side * hip_w, hip_z - thigh)
            ankle = P(stride, side * hip_w * 1.05, 0.09)
            b.capsule(hip, knee, r_thigh, look.trousers, fabric)
            b.capsule(knee, ankle, r_shin, look.trousers, fabric)
            b.box(ankle + R @ np.array([0.06, 0, -0.05]), (0.25 * s, 0.09 * s, 0.08), look.shoes, yaw)
        up = np.array([0.0, 0.0, 1.0])
    # torso: pelvis box + chest capsule
    Rw = R
    up_w = Rw @ up
    b.box(
        hip_c + up_w * 0.06 * s,
        (0.2 * s * w, 2 * hip_w + 0.12 * s, 0.16 * s),
        look.trousers,
        yaw,
        fabric,
        R=Rw @ _rot_from_z(up),
    )
    chest_lo = hip_c + up_w * 0.14 * s
    chest_hi = hip_c + up_w * (torso_len - 0.06 * s)
    b.box(
        (chest_lo + chest_hi) / 2,
        (0.22 * s * w, 2 * sh_w, float(np.linalg.norm(chest_hi - chest_lo)) + 0.1 * s),
        look.shirt,
        yaw,
        fabric,
        R=Rw @ _rot_from_z(up),
    )
    neck = hip_c + up_w * torso_len
    b.cylinder(neck - up_w * 0.02, neck + up_w * 0.08 * s, 0.05 * s, look.skin)
    head_c = neck + up_w * (0.08 * s + head_r)
    b.sphere(head_c, head_r, look.skin, tex=(0.05, 0.05), scale=(1.0, 0.9, 1.15))
    b.sphere(
        head_c + up_w * 0.03 * s - Rw @ np.array([0.02, 0, 0]),
        head_r * 1.03,
        look.hair,
        tex=(0.1, 0.2),
        scale=(1.0, 0.92, 0.9),
    )
    # arms
    for side in (-1, 1):
        shoulder = neck - up_w * 0.05 * s + Rw @ np.array([0, side * sh_w, 0])
        if posture == "sitting":
            elbow = shoulder - up_w * uarm + Rw @ np.array([0.08 * s, side * 0.02, 0])
            wrist = elbow + Rw @ np.array([farm, -side * 0.04, 0.03])
        else:
            sw_ = look.arm_swing * side + (0.35 * side if activity in ("walking", "walk") else 0.0)
            elbow = shoulder + Rw @ np.array([np.sin(sw_) * uarm, side * 0.04, -np.cos(sw_) * uarm])
            wrist = elbow + Rw @ np.array([np.sin(sw_ + 0.2) * farm, side * 0.02, -np.cos(sw_ + 0.2) * farm])
        b.capsule(shoulder, elbow, r_uarm, look.shirt, fabric)
        b.capsule(elbow, wrist, r_farm, look.shirt if h > 1.7 else look.skin, fabric)
        b.sphere(
            wrist + (wrist - elbow) / max(np.linalg.norm(wrist - elbow), 1e-9) * 0.06 * s,
            0.045 * s,
            look.skin,
        )
    return b.build("person", person_id, posture=posture, height=h)


def footprint(mesh: Mesh) -> Polygon:
    """Convex floor footprint of a mesh (the xy hull of its vertices)."""
    # a mesh is a solid: the xy hull of its vertices has an area
    return cast(Polygon, MultiPoint(mesh.vertices[:, :2].astype(np.float64)).convex_hull)
