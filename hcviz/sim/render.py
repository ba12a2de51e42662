"""RGB-D rendering of the simulated office with Open3D's RaycastingScene (CPU, numpy-vectorised).

One ray per pixel is cast from the camera's optical centre; the hit gives the depth (rays have
z = 1 in the optical frame, so the hit parameter *is* the depth), the triangle (→ instance and
material) and the face normal (→ Lambertian shading and grazing-angle dropouts).

Depth model (structured light, Kinect v1 / Asus Xtion-like, see :class:`DepthModel`):
axial noise σ(z) = 1.43e-3 · z² m (Khoshelham & Oude Elberink 2012) with a spatially correlated
part, disparity quantisation at 1/8 px for a 7.5 cm baseline and a 580 px focal length, dropouts
at depth discontinuities, at grazing angles, on very dark surfaces and as random speckle, and NaN
outside 0.45–8 m.

Colour model: per-triangle base colours (random per instance, see hcviz.sim.meshes), world-space
procedural texture (low and high frequency), Lambertian shading from an ambient term and three
directional lights that change per sweep (day: bright window light; night: dim, warm ceiling
light), auto-exposure, vignetting, low-frequency and per-pixel sensor noise and a slight blur.

Static geometry (walls, floor, tables, surfaces, clutter) is meshed and merged ONCE in
``__init__``; ``set_state`` meshes the chairs and people and rebuilds the RaycastingScene from the
two merged arrays (two ``add_triangles`` calls). Measured: the rebuild costs a few ms per sweep,
which is cheaper than keeping two scenes and casting every frame twice (see bench/bench_sim.py).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np
import open3d as o3d

from hcviz.blas import one_blas_thread
from hcviz.geometry import CameraIntrinsics
from hcviz.sim.meshes import (
    CHAIR_STYLES,
    TRAINING_CHAIR_STYLES,
    Mesh,
    chair_mesh,
    chair_style,
    o3d_tensor,
    person_look,
    person_mesh,
    stable_rng,
    static_meshes,
)
from hcviz.sim.world import World

INVALID_GEOMETRY = np.uint32(0xFFFFFFFF)
"""The geometry id Open3D returns for a ray that hits nothing."""
DYNAMIC_KINDS = ("chair", "person")


def _mul_rows(a: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``a * v[:, None]`` for an (N, k) ``a``: the same products, on flat arrays (numpy's broadcast
    over a last axis of 3 costs ~4x more)."""
    out: np.ndarray = (a.reshape(-1) * np.repeat(v, a.shape[1])).reshape(a.shape)
    return out


@dataclass(frozen=True)
class DepthModel:
    """Structured-light depth sensor parameters (Kinect v1 / Xtion-like)."""

    sigma_coeff: float = 1.43e-3
    """Axial noise σ = sigma_coeff · z² (m)."""
    correlated_fraction: float = 0.5
    """Share of the noise that is spatially correlated (low-frequency) rather than per pixel."""
    baseline: float = 0.075
    focal_px: float = 580.0
    """Native focal length of the IR camera (quantisation is the native sensor's at every size)."""
    subpixel: float = 8.0
    min_range: float = 0.45
    max_range: float = 8.0
    edge_jump: float = 0.05
    """A 3×3 neighbourhood whose depths differ by more than edge_jump + 0.02·z is an edge."""
    edge_dropout: float = 0.6
    grazing_cos: float = 0.12
    """Surfaces seen at |cos| below this return nothing; up to twice it they drop out partly."""
    dark_dropout: float = 0.15
    speckle: float = 0.003


@dataclass
class RenderResult:
    """One rendered RGB-D frame with its instance mask."""

    color: np.ndarray
    """(H, W, 3) uint8 RGB."""
    depth: np.ndarray
    """(H, W) float32 metres, NaN where missing."""
    instance: np.ndarray
    """(H, W) int32 instance index, -1 where no object (nothing hit)."""
    labels: dict[int, tuple[str, str]]
    """instance → (kind, object id), for the instances of this render's scene."""
    T_map_camera: np.ndarray = field(default_factory=lambda: np.eye(4))
    true_depth: np.ndarray | None = None
    """(H, W) float32 noise-free depth (inf where nothing was hit); kept for truth/visibility."""
    timings: dict[str, float] = field(default_factory=dict)
    """Seconds spent in raycast, shading, noise."""


@dataclass(frozen=True)
class Lighting:
    """Ambient + directional lights (linear RGB), an exposure gain and a white balance tint."""

    ambient: np.ndarray
    directions: np.ndarray
    """(k, 3) unit vectors pointing *towards* the lights."""
    colors: np.ndarray
    """(k, 3) linear RGB intensities."""
    exposure: float
    night: bool


def make_lighting(seed: int, t: float) -> Lighting:
    """The lighting of a sweep at time ``t`` (epoch seconds; hour of day from UTC)."""
    rng = stable_rng("lighting", seed, round(float(t), 3))
    hour = (t / 3600.0) % 24.0
    night = hour < 7.0 or hour >= 19.0
    warm = np.array([1.0, 0.85, 0.65])
    cool = np.array([0.85, 0.92, 1.0])
    dirs, cols = [], []
    # ceiling light(s): from above, slightly off vertical
    for _ in range(2):
        el = rng.uniform(np.radians(55), np.radians(85))
        az = rng.uniform(-np.pi, np.pi)
        dirs.append([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
        tint = warm if night else (cool if rng.random() < 0.5 else np.ones(3))
        cols.append(tint * rng.uniform(0.35, 0.6) * (0.7 if night else 1.0))
    # window / sun light: low elevation
    el = rng.uniform(np.radians(10), np.radians(40))
    az = rng.uniform(-np.pi, np.pi)
    dirs.append([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    cols.append(
        (np.array([1.0, 0.97, 0.9]) * rng.uniform(0.5, 1.0)) if not night else warm * rng.uniform(0.0, 0.1)
    )
    ambient = (np.array([0.9, 0.95, 1.0]) if not night else warm) * rng.uniform(0.18, 0.35)
    d = np.asarray(dirs)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return Lighting(
        ambient.astype(np.float32),
        d.astype(np.float32),
        np.asarray(cols, np.float32),
        float(rng.uniform(0.8, 1.25) * (0.8 if night else 1.0)),
        night,
    )


class _Merged:
    """Several meshes merged into one triangle soup with per-triangle lookup tables."""

    def __init__(self, meshes: list[Mesh], first_instance: int) -> None:
        self.meshes = meshes
        n_v = [len(m.vertices) for m in meshes]
        offs = (
            np.concatenate([[0], np.cumsum(n_v)[:-1]]).astype(np.int64) if meshes else np.zeros(0, np.int64)
        )
        if meshes:
            self.vertices = np.ascontiguousarray(
                np.concatenate([m.vertices for m in meshes]), dtype=np.float32
            )
            self.triangles = np.ascontiguousarray(
                np.concatenate([m.triangles + o for m, o in zip(meshes, offs)]), dtype=np.uint32
            )
            self.colors = np.concatenate([m.colors for m in meshes]).astype(np.float32)
            self.texture = np.concatenate([m.texture for m in meshes]).astype(np.float32)
            self.instance = np.concatenate(
                [np.full(m.n_triangles, first_instance + i, np.int32) for i, m in enumerate(meshes)]
            )
        else:
            self.vertices = np.zeros((0, 3), np.float32)
            self.triangles = np.zeros((0, 3), np.uint32)
            self.colors = np.zeros((0, 3), np.float32)
            self.texture = np.zeros((0, 2), np.float32)
            self.instance = np.zeros(0, np.int32)

    def __len__(self) -> int:
        return int(len(self.triangles))


class OfficeRenderer:
    """Renders RGB-D frames of a world in a given dynamic state (chairs and people)."""

    def __init__(
        self,
        world: World,
        intrinsics: CameraIntrinsics,
        *,
        seed: int = 0,
        clutter: bool = True,
        depth_model: DepthModel | None = None,
        nthreads: int = 1,
        stride: int = 2,
        variety: bool = False,
    ) -> None:
        """``variety``: the detector's training scenes — distractors on the walls and floor
        (``hcviz.sim.distractors``) and the extra chair kinds of ``TRAINING_CHAIR_STYLES``."""
        self.world = world
        self.intrinsics = intrinsics
        self.seed = int(seed)
        self.clutter = clutter
        self.depth_model = depth_model or DepthModel()
        self.nthreads = int(nthreads)
        if stride not in (1, 2, 3, 4):
            raise ValueError(f"stride must be 1..4, got {stride}")
        self.stride = int(stride)
        self.variety = bool(variety)
        static = static_meshes(world, seed, clutter)
        if self.variety:
            from hcviz.sim.distractors import distractor_meshes

            static += distractor_meshes(world, stable_rng("distractors", seed, world.name))
        self._static = _Merged(static, 0)
        self._n_static_inst = len(self._static.meshes)
        self._static_labels = {i: (m.kind, m.obj_id) for i, m in enumerate(self._static.meshes)}
        # per-instance texture phase, sized lazily
        grid = intrinsics.ray_directions().astype(np.float32)
        self._rays_opt = grid.reshape(-1, 3)
        yy, xx = np.ogrid[-1 : 1 : complex(0, intrinsics.height), -1 : 1 : complex(0, intrinsics.width)]
        self._vignette = (1.0 - 0.18 * (xx * xx + yy * yy)).astype(np.float32)
        st = self.stride
        self._half = np.array([[1.0 / st, 0.0, 0.0], [0.0, 1.0 / st, 0.0]])
        self._lo_shape = (-(-intrinsics.height // st), -(-intrinsics.width // st))
        self._rays_lo = np.ascontiguousarray(grid[::st, ::st].reshape(-1, 3))
        # offsets of the non-sample pixels of a cell, and the border strips beyond the last samples
        dv, du = np.meshgrid(np.arange(st), np.arange(st), indexing="ij")
        nz = (dv + du).ravel() > 0
        self._cell_dv, self._cell_du = dv.ravel()[nz], du.ravel()[nz]
        H, W = intrinsics.height, intrinsics.width
        last_v, last_u = st * (self._lo_shape[0] - 1), st * (self._lo_shape[1] - 1)
        bv, bu = np.nonzero((np.arange(H)[:, None] > last_v) | (np.arange(W)[None, :] > last_u))
        self._border_v, self._border_u = bv, bu
        rng = stable_rng("texture", seed)
        self._tex_w = (rng.normal(size=(4, 3)) * np.array([[5.0], [5.0], [40.0], [40.0]])).astype(np.float32)
        self._phase = rng.uniform(0, 2 * np.pi, 4096).astype(np.float32)
        self._dynamic = _Merged([], self._n_static_inst)
        self.labels: dict[int, tuple[str, str]] = dict(self._static_labels)
        self.lighting = make_lighting(seed, 12 * 3600.0)
        self.state = None
        self.last_build_s = 0.0
        self._build_scene()

    # ------------------------------------------------------------------------------- scene

    def _build_scene(self) -> None:
        t0 = time.perf_counter()
        sc = o3d.t.geometry.RaycastingScene(nthreads=self.nthreads)
        sc.add_triangles(o3d_tensor(self._static.vertices), o3d_tensor(self._static.triangles))
        if len(self._dynamic):
            sc.add_triangles(o3d_tensor(self._dynamic.vertices), o3d_tensor(self._dynamic.triangles))
        self._scene = sc
        self._tri_color = np.concatenate([self._static.colors, self._dynamic.colors])
        self._tri_tex = np.concatenate([self._static.texture, self._dynamic.texture])
        self._tri_inst = np.concatenate([self._static.instance, self._dynamic.instance])
        lum = self._tri_color @ np.array([0.2126, 0.7152, 0.0722], np.float32)
        self._tri_dark = lum < 0.012
        self.last_build_s = time.perf_counter() - t0

    def dynamic_meshes(self, state) -> list[Mesh]:
        """Meshes of the chairs and people of a SceneState (deterministic for the seed)."""
        meshes: list[Mesh] = []
        chairs = {c.id: c for c in state.chairs}
        styles = {}
        for c in state.chairs:
            st = chair_style(c.id, self.seed, TRAINING_CHAIR_STYLES if self.variety else CHAIR_STYLES)
            styles[c.id] = st
            meshes.append(chair_mesh(c.id, c.x, c.y, c.yaw, st))
        day = int(float(state.t) // 86400)
        for p in state.people:
            look = person_look(p.id, self.seed, day)
            x, y, yaw, seat_h = p.x, p.y, p.yaw, 0.46
            if p.posture == "sitting" and p.chair in chairs:
                c = chairs[p.chair]
                x, y, yaw, seat_h = c.x, c.y, c.yaw, styles[c.id].seat_height
            meshes.append(
                person_mesh(
                    p.id,
                    x,
                    y,
                    yaw,
                    p.posture,
                    look,
                    seat_height=seat_h,
                    activity=getattr(p, "activity", "") or "",
                )
            )
        return meshes

    def set_state(self, state) -> None:
        """Place the chairs and people of ``state`` (a SceneState) and set the sweep's lighting."""
        self.state = state
        self._dynamic = _Merged(self.dynamic_meshes(state), self._n_static_inst)
        self.labels = dict(self._static_labels)
        for i, m in enumerate(self._dynamic.meshes):
            self.labels[self._n_static_inst + i] = (m.kind, m.obj_id)
        self.lighting = make_lighting(self.seed, float(state.t))
        self._build_scene()

    def mesh_of(self, instance: int) -> Mesh:
        """The mesh of an instance of the current scene."""
        if instance < self._n_static_inst:
            return self._static.meshes[instance]
        return self._dynamic.meshes[instance - self._n_static_inst]

    # ------------------------------------------------------------------------------ render

    def _rays(self, T_map_camera: np.ndarray, rays_opt: np.ndarray) -> np.ndarray:
        """(N, 6) float32 rays [origin, direction] in the map frame for optical-frame directions."""
        R = np.asarray(T_map_camera[:3, :3], np.float32)
        o = np.asarray(T_map_camera[:3, 3], np.float32)
        rays = np.empty((len(rays_opt), 6), np.float32)
        rays[:, :3] = o
        rays[:, 3:] = rays_opt @ R.T  # the same product as before issue 26: the same bits
        return rays

    def _features(
        self, t_hit: np.ndarray, gid: np.ndarray, pid: np.ndarray, nrm: np.ndarray, rays: np.ndarray
    ) -> dict[str, np.ndarray]:
        """Per-hit quantities: linear colour (N, 3) with texture, inverse depth (0 = miss), cosine of
        incidence, instance (-1 = miss), dark-material flag, camera-facing normal (map frame) and
        plane distance n·(p - o)."""
        valid = gid != INVALID_GEOMETRY
        tri = np.where(valid, pid.astype(np.int64) + np.where(gid == 1, len(self._static), 0), 0)
        d = rays[:, 3:]
        dn = np.einsum("ij,ij->i", nrm, d)
        adn = np.abs(dn)
        nrm = _mul_rows(nrm, np.where(dn > 0, -1.0, 1.0).astype(np.float32))
        light = self.lighting
        lam = np.maximum(nrm @ light.directions.T, 0.0) @ light.colors + light.ambient
        inst = np.where(valid, np.take(self._tri_inst, tri), -1).astype(np.int32)
        tt = np.where(valid, t_hit, 0.0).astype(np.float32)
        pts = rays[:, :3] + _mul_rows(d, tt)
        proj = pts @ self._tex_w.T
        ph = np.take(self._phase, inst & 4095)
        texa = np.take(self._tri_tex, tri, axis=0)
        tex = (
            1.0
            + texa[:, 0] * (np.sin(proj[:, 0] + ph) * np.sin(proj[:, 1]))
            + texa[:, 1] * np.sin(proj[:, 2] + ph)
        )
        lin = _mul_rows(np.take(self._tri_color, tri, axis=0) * lam, tex)
        lin[~valid] = 0.02
        with np.errstate(divide="ignore"):
            invz = np.where(valid & (tt > 0), 1.0 / tt, 0.0).astype(np.float32)
        norm_d = np.sqrt(np.einsum("ij,ij->i", d, d))
        return {
            "lin": lin.astype(np.float32),
            "invz": invz,
            "cos": (adn / norm_d).astype(np.float32),
            "inst": inst,
            "dark": np.take(self._tri_dark, tri) & valid,
            "normal": nrm,
            "plane": (tt * adn).astype(np.float32),
        }

    def _cast(self, rays: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        # shares the (C-contiguous float32) rays with Open3D instead of copying them
        hit = self._scene.cast_rays(o3d.core.Tensor.from_numpy(rays), nthreads=self.nthreads)
        return (
            hit["t_hit"].numpy(),
            hit["geometry_ids"].numpy(),
            hit["primitive_ids"].numpy(),
            hit["primitive_normals"].numpy(),
        )

    def _up_nearest(self, a: np.ndarray) -> np.ndarray:
        H, W = self.intrinsics.height, self.intrinsics.width
        st = self.stride
        if a.shape[0] * st == H and a.shape[1] * st == W:
            return cv2.resize(a, (W, H), interpolation=cv2.INTER_NEAREST)
        return a.repeat(st, axis=0).repeat(st, axis=1)[:H, :W]

    def _up_linear(self, a: np.ndarray) -> np.ndarray:
        """Bilinear upsampling with the samples on the even full-resolution pixels."""
        H, W = self.intrinsics.height, self.intrinsics.width
        return cv2.warpAffine(
            a,
            self._half,
            (W, H),
            flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
            borderMode=cv2.BORDER_REPLICATE,
        )

    def render(
        self, T_map_camera: np.ndarray, *, rng: np.random.Generator | None = None, noise: bool = True
    ) -> RenderResult:
        """Render colour, depth and instances from the camera optical-frame pose ``T_map_camera``.

        Rays are cast on every ``stride``-th pixel (both directions). A cell whose four corner
        samples lie on one plane of one instance is filled by bilinear interpolation of colour and
        *inverse* depth (exact for a plane: 1/z is affine in the pixel coordinates); every pixel of
        the other cells (edges, ~2–6 % of the image) is cast at full resolution. Objects thinner
        than ``stride`` pixels can fall between the samples (a 3.6 cm chair leg is 3.8 px at 5 m).
        ``rng`` draws the sensor noise (default: seeded from the renderer's seed);
        ``noise=False`` returns the ideal depth and an un-noised image.
        """
        with one_blas_thread():  # small products (hcviz.blas: 2-3x slower frames otherwise)
            return self._render(T_map_camera, rng, noise)

    def _render(self, T_map_camera: np.ndarray, rng: np.random.Generator | None, noise: bool) -> RenderResult:
        if rng is None:
            rng = np.random.default_rng(self.seed)
        K = self.intrinsics
        H, W = K.height, K.width
        H2, W2 = self._lo_shape
        T = np.asarray(T_map_camera, dtype=np.float64)
        t0 = time.perf_counter()
        rays = self._rays(T, self._rays_lo)
        lo = self._features(*self._cast(rays), rays)
        t1 = time.perf_counter()
        # cells whose four corner samples are not on one plane of one instance
        key = np.concatenate([lo["normal"], lo["plane"][:, None], lo["inst"][:, None].astype(np.float32)], 1)
        pad = np.pad(key.reshape(H2, W2, 5), ((0, 1), (0, 1), (0, 0)), mode="edge")
        c0 = pad[:-1, :-1]
        tol = 0.004 + 0.004 * c0[:, :, 3]
        edge = np.zeros((H2, W2), bool)
        for nb in (pad[:-1, 1:], pad[1:, :-1], pad[1:, 1:]):
            same = (nb[:, :, 4] == c0[:, :, 4]) & (np.abs(nb[:, :, 3] - c0[:, :, 3]) < tol)
            same &= np.einsum("ijk,ijk->ij", nb[:, :, :3], c0[:, :, :3]) > 0.9995
            edge |= ~same
        gain = np.float32(self.lighting.exposure * self._auto_gain(lo["lin"]))
        lin = self._up_linear((lo["lin"] * gain).reshape(H2, W2, 3))
        zc = self._up_linear(np.stack([lo["invz"], lo["cos"]], axis=1).reshape(H2, W2, 2))
        inst = self._up_nearest(lo["inst"].reshape(H2, W2))
        dark = self._up_nearest(lo["dark"].reshape(H2, W2).view(np.uint8))
        ei, ej = np.nonzero(edge)
        st = self.stride
        vv = (st * ei[:, None] + self._cell_dv[None, :]).ravel()
        uu = (st * ej[:, None] + self._cell_du[None, :]).ravel()
        keep = (vv < H) & (uu < W)
        # pixels beyond the last sample row / column are always cast
        vv = np.concatenate([vv[keep], self._border_v])
        uu = np.concatenate([uu[keep], self._border_u])
        t2 = time.perf_counter()
        if len(vv):
            rays_e = self._rays(T, self._rays_opt.reshape(H, W, 3)[vv, uu])
            th, gid, pid, nrm = self._cast(rays_e)
            t3 = time.perf_counter()
            e = self._features(th, gid, pid, nrm, rays_e)
            lin[vv, uu] = e["lin"] * gain
            zc[vv, uu, 0] = e["invz"]
            zc[vv, uu, 1] = e["cos"]
            inst[vv, uu] = e["inst"]
            dark[vv, uu] = e["dark"]
        else:
            t3 = time.perf_counter()
        invz = zc[:, :, 0]
        cos_inc = zc[:, :, 1]
        valid = inst >= 0
        with np.errstate(divide="ignore"):
            z = 1.0 / invz
        z[~valid] = np.inf
        t4 = time.perf_counter()
        if noise:
            color = self._color_noise(lin, rng)
            depth = self._depth_noise(z, cos_inc, dark.view(bool), valid, rng)
        else:
            color = cv2.convertScaleAbs(np.sqrt(np.clip(lin, 0.0, 1.0)), alpha=255.0, beta=0.5)
            m = self.depth_model
            depth = np.where((z >= m.min_range) & (z <= m.max_range), z, np.nan).astype(np.float32)
        t5 = time.perf_counter()
        return RenderResult(
            color=color,
            depth=depth,
            instance=inst,
            labels=dict(self.labels),
            T_map_camera=T.copy(),
            true_depth=z,
            timings={
                "raycast": (t1 - t0) + (t3 - t2),
                "shading": (t2 - t1) + (t4 - t3),
                "noise": t5 - t4,
                "edge_rays": float(len(vv)),
            },
        )

    def _auto_gain(self, lin_lo: np.ndarray) -> float:
        """Auto-exposure: bring the mean sRGB-ish brightness to about mid grey (clipped gain)."""
        lum = float(lin_lo[::7].mean())
        return float(np.clip(0.16 / max(float(lum), 1e-4), 0.6, 4.0))

    @staticmethod
    def _lowfreq(
        rng: np.random.Generator, shape: tuple[int, int], cells: int = 12, cubic: bool = True
    ) -> np.ndarray:
        """Smooth unit-variance-ish noise: a (cells·H/W × cells) Gaussian grid, upsampled."""
        H, W = shape
        gh = max(2, int(round(cells * H / W)))
        small = rng.standard_normal((gh, cells)).astype(np.float32)
        return cv2.resize(small, (W, H), interpolation=cv2.INTER_CUBIC if cubic else cv2.INTER_LINEAR)

    def _color_noise(self, lin: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Linear image → noisy 8-bit sRGB-ish image: illumination blotches, vignetting, gamma,
        per-pixel sensor noise (uniform, σ 1.5–4 DN), a slight Gaussian blur."""
        H, W, _ = lin.shape
        # gain field in the sqrt ("gamma") domain: sqrt(lin * g) = sqrt(lin) * sqrt(g)
        g = np.sqrt((1.0 + 0.08 * self._lowfreq(rng, (H, W), 6)) * self._vignette)
        out = cv2.sqrt(lin)  # lin >= 0 (positive colours and light)
        # the same products as ``out *= g[:, :, None]`` (exact either way), without numpy's slow
        # broadcast over a last axis of 3
        out = cv2.multiply(out, cv2.merge((g, g, g)), dst=out)
        sigma = float(rng.uniform(1.5, 4.0) * np.sqrt(12.0) / 255.0)
        out = cv2.scaleAdd(rng.random((H, W, 3), dtype=np.float32), sigma, out)
        out = cv2.GaussianBlur(out, (0, 0), float(rng.uniform(0.5, 0.9)))
        # uniform noise has mean 1/2: take it off; convertScaleAbs saturates to 0..255 (and reflects
        # the few values a noise draw pushes below 0 - at most 4 DN - instead of clipping them)
        return cv2.convertScaleAbs(out, alpha=255.0, beta=0.5 - 127.5 * sigma)

    def _depth_noise(
        self,
        z: np.ndarray,
        cos_inc: np.ndarray,
        dark: np.ndarray,
        valid: np.ndarray,
        rng: np.random.Generator,
    ) -> np.ndarray:
        """Ideal depth (inf = no hit) → structured-light depth (NaN = no reading)."""
        m = self.depth_model
        H, W = z.shape
        zf = np.where(valid, z, np.float32(20.0)).astype(np.float32)
        corr = self._lowfreq(rng, (H, W), 40, cubic=False)
        u = rng.random((H, W), dtype=np.float32)
        u2 = rng.random((H, W), dtype=np.float32)
        # triangular per-pixel noise (u + u2 - 1) has σ = 1/√6
        a = np.float32(m.correlated_fraction)
        n = np.sqrt(a) * corr + np.float32(np.sqrt((1 - a) * 6.0)) * (u + u2 - np.float32(1.0))
        zn = zf + np.float32(m.sigma_coeff) * zf * zf * n
        fb = np.float32(m.baseline * m.focal_px * m.subpixel)
        disp = np.maximum(np.rint(fb / np.maximum(zn, np.float32(1e-3))), np.float32(1.0))
        zq: np.ndarray = fb / disp
        k3 = np.ones((3, 3), np.uint8)
        edge = (cv2.dilate(zf, k3) - cv2.erode(zf, k3)) > (m.edge_jump + 0.02 * zf)
        g = np.float32(m.grazing_cos)
        ok = valid & (zq >= m.min_range) & (zq <= m.max_range)
        ok &= ~(edge & (u < m.edge_dropout))
        ok &= cos_inc * (1.0 / g) - 1.0 > u2  # certain below g, partial up to 2g
        ok &= ~(dark & (u < m.dark_dropout))
        ok &= u2 < 1.0 - m.speckle
        ok &= corr < 2.6  # a few hole blobs
        zq[~ok] = np.nan
        return zq

    # ------------------------------------------------------------------------------- boxes

    def boxes(
        self,
        result: RenderResult,
        min_pixels: int = 50,
        *,
        occlusion: bool = False,
        kinds: tuple[str, ...] = DYNAMIC_KINDS,
    ) -> list[dict[str, Any]]:
        """Image boxes of the chair and person instances visible in ``result``.

        Each entry: kind, id, instance, box [u0, v0, u1, v1] (inclusive pixel bounds of the visible
        pixels), visible_pixels; with ``occlusion=True`` also ``alone_pixels`` (the object rendered
        alone, inside the frame) and ``occluded`` = 1 − visible / alone (costs a raycast per object).
        """
        from scipy import ndimage  # here, not at the top: the simulator never needs it (~1 s of its start)

        lab = result.instance + 1
        counts = np.bincount(lab.ravel(), minlength=1)
        slices = ndimage.find_objects(lab)
        out = []
        for inst, (kind, oid) in result.labels.items():
            if kind not in kinds or inst + 1 >= len(counts):
                continue
            n = int(counts[inst + 1])
            if n < min_pixels:
                continue
            sl = slices[inst]
            if sl is None:
                continue
            ent = {
                "kind": kind,
                "id": oid,
                "instance": int(inst),
                "box": [int(sl[1].start), int(sl[0].start), int(sl[1].stop - 1), int(sl[0].stop - 1)],
                "visible_pixels": n,
            }
            if occlusion:
                alone = self.alone_pixels(inst, result.T_map_camera)
                ent["alone_pixels"] = alone
                ent["occluded"] = float(np.clip(1.0 - n / alone, 0.0, 1.0)) if alone > 0 else 0.0
            out.append(ent)
        return out

    def alone_pixels(self, instance: int, T_map_camera: np.ndarray, stride: int = 2) -> int:
        """Pixels the instance would cover in the frame with nothing in front of it (estimate:
        rays every ``stride`` pixels over the projection of its vertices)."""
        mesh = self.mesh_of(instance)
        K = self.intrinsics
        T_cam_map = np.linalg.inv(T_map_camera)
        pc = mesh.vertices @ T_cam_map[:3, :3].T.astype(np.float32) + T_cam_map[:3, 3].astype(np.float32)
        pc = pc[pc[:, 2] > 0.05]
        if len(pc) == 0:
            return 0
        u = K.fx * pc[:, 0] / pc[:, 2] + K.cx
        v = K.fy * pc[:, 1] / pc[:, 2] + K.cy
        u0, u1 = int(max(0, np.floor(u.min()))), int(min(K.width - 1, np.ceil(u.max())))
        v0, v1 = int(max(0, np.floor(v.min()))), int(min(K.height - 1, np.ceil(v.max())))
        if u1 < u0 or v1 < v0:
            return 0
        us, vs = np.meshgrid(np.arange(u0, u1 + 1, stride), np.arange(v0, v1 + 1, stride))
        d = np.stack([(us - K.cx) / K.fx, (vs - K.cy) / K.fy, np.ones_like(us, dtype=np.float64)], -1)
        rays = self._rays(T_map_camera, d.reshape(-1, 3).astype(np.float32))
        sc = o3d.t.geometry.RaycastingScene(nthreads=self.nthreads)
        sc.add_triangles(
            o3d_tensor(mesh.vertices.astype(np.float32)),
            o3d_tensor(mesh.triangles.astype(np.uint32)),
        )
        hit = sc.cast_rays(o3d_tensor(rays), nthreads=self.nthreads)
        n = int(np.count_nonzero(np.isfinite(hit["t_hit"].numpy())))
        return n * stride * stride

    def instance_pixels(self, result: RenderResult) -> dict[tuple[str, str], int]:
        """Visible pixel count per (kind, id) for every labelled instance with at least one pixel."""
        counts = np.bincount((result.instance + 1).ravel())
        out: dict[tuple[str, str], int] = {}
        for inst, key in result.labels.items():
            if inst + 1 < len(counts) and counts[inst + 1] > 0:
                out[key] = out.get(key, 0) + int(counts[inst + 1])
        return out
