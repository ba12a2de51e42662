"""Today's rendering code path before issue 26's changes, kept callable as the baseline the
simulation benchmark and the pixel-identity tests compare against (``bench/bench_sim.py``,
``tests/sim/test_render_fast.py``).

:class:`BaselineRenderer` is :class:`hcviz.sim.render.OfficeRenderer` with the per-frame methods as
they were at commit 0f375ac (copied verbatim): a fresh ``(N, 6)`` ray array per cast, a copy into
Open3D, a broadcast multiply for the colour's gain field. The fast path must give the same bytes.
"""

from __future__ import annotations

import time

import cv2
import numpy as np

from hcviz.sim.meshes import o3d_tensor
from hcviz.sim.render import INVALID_GEOMETRY, OfficeRenderer, RenderResult


class BaselineRenderer(OfficeRenderer):
    """:class:`OfficeRenderer` with the frame path of before issue 26 (the benchmark's baseline)."""

    def _rays(self, T_map_camera: np.ndarray, rays_opt: np.ndarray) -> np.ndarray:
        R = np.asarray(T_map_camera[:3, :3], np.float32)
        o = np.asarray(T_map_camera[:3, 3], np.float32)
        return np.concatenate([np.broadcast_to(o, (len(rays_opt), 3)), rays_opt @ R.T], axis=1)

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
        nrm = nrm * np.where(dn > 0, -1.0, 1.0).astype(np.float32)[:, None]
        light = self.lighting
        lam = np.maximum(nrm @ light.directions.T, 0.0) @ light.colors + light.ambient
        inst = np.where(valid, np.take(self._tri_inst, tri), -1).astype(np.int32)
        tt = np.where(valid, t_hit, 0.0).astype(np.float32)
        pts = rays[:, :3] + d * tt[:, None]
        proj = pts @ self._tex_w.T
        ph = np.take(self._phase, inst & 4095)
        texa = np.take(self._tri_tex, tri, axis=0)
        tex = (
            1.0
            + texa[:, 0] * (np.sin(proj[:, 0] + ph) * np.sin(proj[:, 1]))
            + texa[:, 1] * np.sin(proj[:, 2] + ph)
        )
        lin = np.take(self._tri_color, tri, axis=0) * lam * tex[:, None]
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
        hit = self._scene.cast_rays(o3d_tensor(rays), nthreads=self.nthreads)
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
        out *= g[:, :, None]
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
