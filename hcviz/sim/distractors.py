"""Hard negatives and appearance variety for the detector's training frames (never in recordings).

The built-in detector, trained on the plain simulated office, took real pictures, windows,
bookshelves, cabinets, a globe, a fan and a teddy bear for people (issue 14). This module adds
those things to a training scene, as meshes of kind ``"clutter"`` (so they are never labelled):

* on the walls: framed pictures and posters (a grid of coloured cells, a few large blobs or
  stripes), windows (bright panes behind dark mullions), wall screens and whiteboards;
* on the floor, along the walls: bookshelves full of books, coat racks with coats hanging on
  them, globes on a stand, floor lamps, standing fans, toys (a teddy-like cluster of spheres),
  potted plants;

and, in image space, :func:`retexture` paints procedural textures (stripes, checks, tiles, wood
grain, smooth noise) over whole instances (walls, floors, furniture, clothes), and
:func:`camera_effects` adds exposure errors, colour casts, motion blur and JPEG artefacts.

Recordings never use any of this: the simulator's worlds look as before.
"""

from __future__ import annotations

import colorsys
from typing import cast

import cv2
import numpy as np
import shapely
from shapely.geometry import LineString, Point, Polygon
from shapely.ops import nearest_points

from hcviz.geometry import rot_z
from hcviz.sim.meshes import Mesh, MeshBuilder, color_of_any, random_color
from hcviz.sim.world import World

FLOOR_DISTRACTORS: tuple[str, ...] = ("bookshelf", "coat_rack", "globe", "floor_lamp", "fan", "toy", "plant")
WALL_DISTRACTORS: tuple[str, ...] = ("picture", "poster", "window", "screen", "whiteboard")


def _hsv(h: float, s: float, v: float) -> np.ndarray:
    rgb = np.asarray(colorsys.hsv_to_rgb(h % 1.0, s, v), np.float64)
    return np.where(rgb <= 0.04045, rgb / 12.92, ((rgb + 0.055) / 1.055) ** 2.4).astype(np.float32)


def _panel(
    b: MeshBuilder,
    origin: np.ndarray,
    along: np.ndarray,
    normal: np.ndarray,
    width: float,
    height: float,
    z0: float,
    colours: np.ndarray,
    depth: float = 0.01,
) -> None:
    """A flat panel on a wall made of ``colours.shape[:2]`` (rows × cols) coloured cells."""
    rows, cols = colours.shape[:2]
    yaw = float(np.arctan2(along[1], along[0]))
    cw, ch = width / cols, height / rows
    for r in range(rows):
        for c in range(cols):
            centre = origin + along * (-width / 2 + (c + 0.5) * cw) + normal * depth
            b.box(
                (centre[0], centre[1], z0 + height - (r + 0.5) * ch),
                (cw, 0.01, ch),
                colours[r, c],
                yaw,
                tex=(0.02, 0.02),
            )


def _picture_cells(kind: str, rng: np.random.Generator, rows: int, cols: int) -> np.ndarray:
    """Cell colours of a picture, a poster, a window, a screen or a whiteboard."""
    yy, xx = np.mgrid[0:rows, 0:cols] / np.array([max(rows - 1, 1), max(cols - 1, 1)])[:, None, None]
    if kind == "window":
        sky = _hsv(rng.uniform(0.5, 0.65), rng.uniform(0.0, 0.4), rng.uniform(0.8, 1.0))
        out = np.broadcast_to(sky, (rows, cols, 3)).copy()
        if rng.random() < 0.5:  # a building or trees outside in the lower part
            out[yy > rng.uniform(0.4, 0.8)] = random_color(rng, "any") * 0.6
        out[:, cols // 2] = random_color(rng, "dark")  # mullions
        out[rows // 2, :] = random_color(rng, "dark")
        return out
    if kind == "whiteboard":
        out = np.full((rows, cols, 3), _hsv(0, 0, rng.uniform(0.85, 0.98)), np.float32)
        for _ in range(int(rng.integers(2, 6))):  # marker scribbles
            r, c = int(rng.integers(rows)), int(rng.integers(cols))
            out[r, c : c + int(rng.integers(1, 4))] = _hsv(rng.uniform(0, 1), 0.8, 0.4)
        return out
    if kind == "screen":
        base = random_color(rng, "dark")
        out = np.broadcast_to(base, (rows, cols, 3)).copy()
        for _ in range(int(rng.integers(1, 4))):  # windows on the screen
            r0, c0 = int(rng.integers(rows)), int(rng.integers(cols))
            out[r0 : r0 + int(rng.integers(1, rows)), c0 : c0 + int(rng.integers(1, cols))] = random_color(
                rng
            )
        return out
    style = rng.integers(3)
    if style == 0:  # blobs: a painting
        out = np.zeros((rows, cols, 3), np.float32)
        weight = np.zeros((rows, cols, 1), np.float32)
        for _ in range(int(rng.integers(2, 6))):
            cx, cy, s = rng.uniform(0, 1), rng.uniform(0, 1), rng.uniform(0.15, 0.5)
            w = np.exp(-((xx - cx) ** 2 + (yy - cy) ** 2) / (2 * s * s))[:, :, None]
            out += w * random_color(rng)
            weight += w
        painting: np.ndarray = (out / np.maximum(weight, 1e-6)).astype(np.float32)
        return painting
    if style == 1:  # stripes or bands: a poster
        n = int(rng.integers(2, 6))
        cols_ = [random_color(rng) for _ in range(n)]
        t = yy if rng.random() < 0.5 else xx
        return np.stack([cols_[int(min(v * n, n - 1))] for v in t.ravel()]).reshape(rows, cols, 3)
    # a random mosaic (a photo seen from afar)
    small = rng.random((max(2, rows // 2), max(2, cols // 2), 3)).astype(np.float32)
    return cv2.resize(small, (cols, rows), interpolation=cv2.INTER_LINEAR) ** 2.2


def _wall_object(kind: str, p: np.ndarray, along: np.ndarray, normal: np.ndarray, rng, obj_id: str) -> Mesh:
    b = MeshBuilder()
    if kind == "window":
        w, h, z0 = rng.uniform(0.8, 2.0), rng.uniform(0.9, 1.5), rng.uniform(0.7, 1.1)
    elif kind == "whiteboard":
        w, h, z0 = rng.uniform(1.0, 2.0), rng.uniform(0.8, 1.2), rng.uniform(0.8, 1.1)
    elif kind == "screen":
        w = rng.uniform(0.8, 1.5)
        h, z0 = w * 0.56, rng.uniform(1.0, 1.5)
    else:
        w, h = rng.uniform(0.3, 1.2), rng.uniform(0.4, 1.3)
        z0 = rng.uniform(0.9, 1.9 - min(h, 0.9))
    rows, cols = int(np.clip(h / 0.08, 3, 14)), int(np.clip(w / 0.08, 3, 14))
    cells = _picture_cells(kind, rng, rows, cols)
    frame = random_color(rng, "dark") if rng.random() < 0.6 else random_color(rng, "any")
    yaw = float(np.arctan2(along[1], along[0]))
    fw = 0.03 if kind in ("picture", "poster") else 0.05
    b.box(
        (p[0] + normal[0] * 0.005, p[1] + normal[1] * 0.005, z0 + h / 2),
        (w + 2 * fw, 0.01, h + 2 * fw),
        frame,
        yaw,
    )
    _panel(b, p, along, normal, w, h, z0, cells, depth=0.012)
    return b.build("clutter", obj_id, clutter=kind)


def _floor_object(kind: str, x: float, y: float, yaw: float, rng: np.random.Generator, obj_id: str) -> Mesh:
    b = MeshBuilder()
    R = rot_z(yaw)
    o = np.array([x, y, 0.0])

    def P(fx: float, fy: float, fz: float) -> np.ndarray:
        p: np.ndarray = o + R @ np.array([fx, fy, fz])
        return p

    if kind == "bookshelf":
        w, d, h = rng.uniform(0.6, 1.6), rng.uniform(0.25, 0.4), rng.uniform(0.9, 2.1)
        wood = color_of_any(rng, ("wood", "laminate", "dark"))
        n_shelves = max(2, int(h / 0.35))
        for side in (-1, 1):
            b.box(P(0, side * w / 2, h / 2), (d, 0.02, h), wood, yaw)
        b.box(P(-d / 2, 0, h / 2), (0.01, w, h), wood, yaw)
        for k in range(n_shelves + 1):
            z = k * h / n_shelves
            b.box(P(0, 0, z + 0.01), (d, w, 0.02), wood, yaw)
            if k == n_shelves:
                break
            yy = -w / 2 + 0.03
            while yy < w / 2 - 0.05 and rng.random() < 0.97:
                bw = rng.uniform(0.02, 0.06)
                bh = rng.uniform(0.5, 0.9) * h / n_shelves
                b.box(
                    P(rng.uniform(-0.03, 0.02), yy + bw / 2, z + 0.02 + bh / 2),
                    (d * 0.8, bw, bh),
                    random_color(rng),
                    yaw,
                )
                yy += bw + rng.uniform(0.0, 0.01)
    elif kind == "coat_rack":
        h = rng.uniform(1.6, 1.9)
        metal = color_of_any(rng, ("metal", "dark", "wood"))
        b.cylinder(P(0, 0, 0), P(0, 0, h), 0.02, metal)
        for k in range(3):
            a = 2 * np.pi * k / 3
            b.cylinder(P(0, 0, 0.02), P(0.25 * np.cos(a), 0.25 * np.sin(a), 0.0), 0.015, metal)
        for _ in range(int(rng.integers(1, 4))):  # coats: a long body-sized fabric shape
            a = rng.uniform(0, 2 * np.pi)
            top = P(0.12 * np.cos(a), 0.12 * np.sin(a), h - 0.1)
            length = rng.uniform(0.6, 1.1)
            coat = random_color(rng, "fabric")
            b.capsule(top, top - np.array([0, 0, length]), rng.uniform(0.12, 0.2), coat, tex=(0.12, 0.18))
            b.sphere(top + np.array([0, 0, 0.08]), 0.1, random_color(rng, "fabric"))  # a hat or scarf
    elif kind == "globe":
        h, r = rng.uniform(0.6, 1.1), rng.uniform(0.15, 0.3)
        stand = color_of_any(rng, ("wood", "metal", "dark"))
        b.cylinder(P(0, 0, 0), P(0, 0, h - r), 0.03, stand)
        b.cylinder(P(0, 0, 0), P(0, 0, 0.03), 0.2, stand)
        b.sphere(P(0, 0, h), r, _hsv(rng.uniform(0.5, 0.62), 0.6, 0.7), tex=(0.4, 0.3))
    elif kind == "floor_lamp":
        h = rng.uniform(1.4, 1.9)
        metal = color_of_any(rng, ("metal", "dark"))
        b.cylinder(P(0, 0, 0), P(0, 0, 0.03), 0.18, metal)
        b.cylinder(P(0, 0, 0), P(0, 0, h), 0.015, metal)
        b.cylinder(
            P(0, 0, h - 0.3),
            P(0, 0, h),
            rng.uniform(0.15, 0.25),
            _hsv(rng.uniform(0, 0.15), 0.3, 0.9),
            res=12,
        )
    elif kind == "fan":
        h = rng.uniform(0.9, 1.4)
        col = color_of_any(rng, ("metal", "laminate", "dark"))
        b.cylinder(P(0, 0, 0), P(0, 0, 0.04), 0.2, col)
        b.cylinder(P(0, 0, 0), P(0, 0, h), 0.02, col)
        b.cylinder(P(0, 0, h - 0.05), P(0.06, 0, h + 0.01), rng.uniform(0.2, 0.3), col, res=16)
    elif kind == "toy":  # a teddy-like cluster: body, head, ears, arms
        s = rng.uniform(0.25, 0.8)
        fur = color_of_any(rng, ("wood", "fabric"))
        b.sphere(P(0, 0, 0.22 * s), 0.2 * s, fur, tex=(0.2, 0.3), scale=(1, 1, 1.2))
        b.sphere(P(0, 0, 0.55 * s), 0.14 * s, fur, tex=(0.2, 0.3))
        for side in (-1, 1):
            b.sphere(P(0, side * 0.1 * s, 0.67 * s), 0.05 * s, fur)
            b.sphere(P(0.05 * s, side * 0.2 * s, 0.3 * s), 0.07 * s, fur, scale=(1, 1, 1.5))
            b.sphere(P(0.12 * s, side * 0.09 * s, 0.06 * s), 0.07 * s, fur)
        z_base = 0.0
        if rng.random() < 0.4:  # on a box or a cabinet
            z_base = rng.uniform(0.4, 1.0)
            b.box(P(0, 0, z_base / 2), (0.4, 0.5, z_base), color_of_any(rng, ("wood", "laminate")), yaw)
            for i in range(len(b.v) - 1):
                b.v[i] = b.v[i] + np.array([0, 0, z_base], np.float32)
    else:  # a tall plant: leaves that can look like a standing figure from afar
        pot_h = rng.uniform(0.25, 0.5)
        b.cylinder(P(0, 0, 0), P(0, 0, pot_h), rng.uniform(0.12, 0.22), color_of_any(rng, ("any", "dark")))
        green = rng.uniform(0.22, 0.4)
        for _ in range(int(rng.integers(6, 14))):
            c = P(rng.normal(0, 0.12), rng.normal(0, 0.12), pot_h + rng.uniform(0.1, 1.4))
            b.sphere(
                c,
                rng.uniform(0.08, 0.2),
                _hsv(green + rng.normal(0, 0.03), 0.7, rng.uniform(0.2, 0.6)),
                tex=(0.2, 0.2),
            )
    return b.build("clutter", obj_id, clutter=kind)


def distractor_meshes(world: World, rng: np.random.Generator, density: float = 1.0) -> list[Mesh]:
    """Wall decor and floor distractors for a training scene of ``world`` (``"clutter"`` meshes).

    ``density`` scales their number (about one wall object per 3 m of wall and one floor object
    per 10 m² of floor at 1.0). Floor objects stand along the walls, clear of tables, surfaces,
    the world's chairs and the waypoints; wall objects hang on the room side of a wall.
    """
    out: list[Mesh] = []
    rooms = [Polygon(r.polygon) for r in world.rooms if Polygon(r.polygon).is_valid]
    if not rooms or not world.walls:
        return out
    floor = shapely.union_all(rooms)
    blocked = [Polygon(t.polygon).buffer(0.4) for t in world.tables]
    blocked += [Polygon(s.polygon).buffer(0.3) for s in world.surfaces]
    blocked += [Point(c.x, c.y).buffer(0.7) for c in world.chairs]
    blocked += [Point(w.x, w.y).buffer(1.0) for w in world.waypoints]
    blocked_u = shapely.union_all(blocked) if blocked else Polygon()
    k = 0
    # wall objects: pick points on walls, hang on the side that faces into a room
    total_wall = sum(float(np.hypot(w.x1 - w.x0, w.y1 - w.y0)) for w in world.walls)
    for _ in range(int(density * total_wall / 3.0)):
        w = world.walls[int(rng.integers(len(world.walls)))]
        a, bb = np.array([w.x0, w.y0]), np.array([w.x1, w.y1])
        length = float(np.linalg.norm(bb - a))
        if length < 1.0:
            continue
        along = (bb - a) / length
        t = rng.uniform(0.5, length - 0.5)
        for side in (1, -1):
            normal = side * np.array([-along[1], along[0]])
            p = a + along * t + normal * (w.thickness / 2)
            if floor.contains(Point(*(p + normal * 0.3))) and not blocked_u.contains(
                Point(*(p + normal * 0.3))
            ):
                kind = WALL_DISTRACTORS[int(rng.integers(len(WALL_DISTRACTORS)))]
                out.append(_wall_object(kind, p, along, normal, rng, f"distractor{k}"))
                k += 1
                break
    walls_u = shapely.union_all([LineString([(w.x0, w.y0), (w.x1, w.y1)]) for w in world.walls])
    placed: list[Polygon] = []
    n_floor = int(density * float(floor.area) / 10.0) + 1
    for _ in range(n_floor * 30):
        if sum(1 for m in out if m.meta.get("clutter") in FLOOR_DISTRACTORS) >= n_floor:
            break
        room = rooms[int(rng.integers(len(rooms)))]
        x0, y0, x1, y1 = room.bounds
        p = Point(rng.uniform(x0, x1), rng.uniform(y0, y1))
        foot = p.buffer(0.45)
        if not room.buffer(-0.1).contains(foot) or foot.intersects(blocked_u) or p.distance(walls_u) > 1.0:
            continue
        if any(foot.intersects(q) for q in placed):
            continue
        placed.append(foot)
        # face away from the nearest wall
        near = nearest_points(walls_u, p)[0]
        yaw = float(np.arctan2(p.y - near.y, p.x - near.x))
        kind = FLOOR_DISTRACTORS[int(rng.integers(len(FLOOR_DISTRACTORS)))]
        out.append(_floor_object(kind, p.x, p.y, yaw, rng, f"distractor{k}"))
        k += 1
    return out


# ------------------------------------------------------------------------------- image space


def _pattern(rng: np.random.Generator, shape: tuple[int, int]) -> np.ndarray:
    """A procedural grey pattern in [0, 1] of ``shape``: stripes, checks, tiles, grain or noise."""
    H, W = shape
    yy, xx = np.mgrid[0:H, 0:W].astype(np.float32)
    kind = int(rng.integers(5))
    ang = rng.uniform(0, np.pi)
    u = xx * np.cos(ang) + yy * np.sin(ang)
    v = -xx * np.sin(ang) + yy * np.cos(ang)
    period = rng.uniform(4, 40)
    if kind == 0:  # stripes
        stripes: np.ndarray = (np.sin(2 * np.pi * u / period) > rng.uniform(-0.5, 0.5)).astype(np.float32)
        return stripes
    if kind == 1:  # checks / plaid
        a = np.sin(2 * np.pi * u / period) > 0
        c = np.sin(2 * np.pi * v / (period * rng.uniform(0.5, 2))) > 0
        plaid: np.ndarray = (0.5 * a + 0.5 * c).astype(np.float32)
        return plaid
    if kind == 2:  # tiles with grout lines
        g = max(1.0, period / 10)
        tiles: np.ndarray = ((np.mod(u, period) > g) & (np.mod(v, period) > g)).astype(np.float32)
        return tiles
    if kind == 3:  # wood grain
        n = cv2.resize(rng.standard_normal((8, 8)).astype(np.float32), (W, H), interpolation=cv2.INTER_CUBIC)
        grain: np.ndarray = (0.5 + 0.5 * np.sin(2 * np.pi * (u / period + 1.5 * n))).astype(np.float32)
        return grain
    cells = int(rng.integers(4, 40))
    n = cv2.resize(rng.random((cells, cells)).astype(np.float32), (W, H), interpolation=cv2.INTER_CUBIC)
    return np.clip(n, 0, 1)


def retexture(
    color: np.ndarray,
    instance: np.ndarray,
    labels: dict[int, tuple[str, str]],
    rng: np.random.Generator,
    share: float = 0.5,
) -> np.ndarray:
    """Paint procedural textures over a random ``share`` of the visible instances of a frame.

    Each chosen instance's pixels are multiplied by ``1 − a + a · tint · pattern`` (pattern from
    :func:`_pattern`, a random tint, strength ``a`` 0.3–0.9), which keeps the shading and the
    silhouette: textured walls and floors, patterned clothes, wood-grain tables.
    """
    out = color.astype(np.float32)
    ids = [i for i in np.unique(instance) if i >= 0 and i in labels]
    H, W = instance.shape
    for inst in ids:
        if rng.random() > share:
            continue
        mask = instance == inst
        ys, xs = np.nonzero(mask)
        if len(ys) < 30:
            continue
        y0, y1, x0, x1 = ys.min(), ys.max() + 1, xs.min(), xs.max() + 1
        pat = _pattern(rng, (int(y1 - y0), int(x1 - x0)))
        tint = rng.uniform(0.2, 1.6, 3).astype(np.float32)
        a = float(rng.uniform(0.3, 0.9))
        factor = (1 - a) + a * pat[:, :, None] * tint[None, None, :]
        sub = out[y0:y1, x0:x1]
        m = mask[y0:y1, x0:x1]
        sub[m] = sub[m] * factor[m]
    return np.clip(out, 0, 255).astype(np.uint8)


def camera_effects(color: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Exposure error, colour cast, vignetting, motion blur and JPEG artefacts, each sometimes."""
    img = color.astype(np.float32) / 255.0
    if rng.random() < 0.6:  # over- or under-exposure (clipped), then a colour cast
        img = np.clip(img * float(np.exp(rng.normal(0, 0.45))), 0, 1)
    if rng.random() < 0.5:
        img = np.clip(img * rng.uniform(0.8, 1.2, 3).astype(np.float32), 0, 1)
    if rng.random() < 0.4:
        H, W = img.shape[:2]
        yy, xx = np.ogrid[-1 : 1 : complex(0, H), -1 : 1 : complex(0, W)]
        img *= (1.0 - rng.uniform(0.1, 0.5) * (xx * xx + yy * yy))[:, :, None].astype(np.float32)
    if rng.random() < 0.25:
        n = int(rng.integers(3, 12))
        line = np.zeros((n, n), np.float32)
        line[n // 2, :] = 1.0 / n
        rot = cv2.getRotationMatrix2D((n / 2 - 0.5, n / 2 - 0.5), float(rng.uniform(0, 180)), 1.0)
        kernel = np.asarray(cv2.warpAffine(line, rot, (n, n)), np.float32)
        img = np.asarray(cv2.filter2D(img, -1, kernel / max(float(kernel.sum()), 1e-6)), np.float32)
    out: np.ndarray = (np.clip(img, 0, 1) * 255 + 0.5).astype(np.uint8)
    if rng.random() < 0.5:
        q = int(rng.integers(25, 85))
        ok, buf = cv2.imencode(".jpg", out, [cv2.IMWRITE_JPEG_QUALITY, q])
        if ok:
            out = cast(np.ndarray, cv2.imdecode(buf, cv2.IMREAD_UNCHANGED))  # decodes what it encoded
    return out
