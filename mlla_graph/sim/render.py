"""Rendered camera images of the scene under a low sun (paper §3.1: rover images at a fixed
7.5° solar elevation), for training and running an image detector.

Per scene, once (``Renderer.__init__``) on a raster of ``shade_spacing_m``:

* the surface normal from the DEM's spline gradient;
* the cosine of the solar incidence, zero where the terrain toward the sun rises above the
  sun line (marched in ``shadow_step_m`` steps up to ``shadow_length_m``) or where a rock
  stands in the way (its ellipsoid against the sun ray, in the rock's shadow footprint);
* an albedo texture: ``albedo (1 + albedo_variation n)``, n a smooth Gaussian field.

Per frame (``Renderer.render``): the terrain by the column (voxel-space) method in a
virtual level camera at the real one's position and heading, whose image columns are
vertical planes: each column marches outward in steps growing by ``step_growth``, and a
pixel row shows the first step whose running-highest screen row reaches it. The virtual
image, larger by ``margin_px`` on each side, is warped into the real camera by the
rotation homography ``K R K^-1`` (camera roll and pitch). Rocks are ray cast exactly
(ellipsoids, semi-axes size / 2 along the axes of G) in the real camera, each over its
projected bounding box, in front of the terrain depth. Brightness: the Lommel-Seeliger law
of regolith, ``albedo mu0 / (mu0 + mu)`` (mu0, mu: cosines of incidence and emission),
scaled by ``exposure`` to 8 bits, plus Gaussian noise of ``noise_dn``. The sky is black.

Beside the image and the depth, each frame carries the buffers a semantic camera gives
(paper §3.1) and that labelling needs (``sim.labels``): the landmark id of each pixel
(``instance``: a rock's id on its ray-cast pixels, a crater's id on ground inside its rim
crest, the smallest crater where craters overlap, looked up at the nearest raster cell;
-1 elsewhere) and the cosine of the solar incidence (``incidence``: 0 in shadow, NaN in
the sky).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from mlla_graph.camera import PinholeCamera
from mlla_graph.config import RenderConfig
from mlla_graph.world.scene import Scene
from mlla_graph.world.terrain import gaussian_random_field


@dataclass(frozen=True, eq=False)
class RenderedFrame:
    image: np.ndarray  # (H, W) uint8
    depth_m: np.ndarray  # (H, W) float32, depth along the optical axis; NaN for the sky
    instance: np.ndarray  # (H, W) int32, landmark id of the pixel; -1: none
    incidence: np.ndarray  # (H, W) float32, cosine of the solar incidence (0: shadow); NaN for the sky
    p_CinG_m: np.ndarray  # (3,) the camera centre in G


def sun_direction(cfg: RenderConfig) -> np.ndarray:
    """Unit vector towards the sun in G (azimuth clockwise from north, as on a compass)."""
    el, az = math.radians(cfg.sun_elevation_deg), math.radians(cfg.sun_azimuth_deg)
    return np.array([math.cos(el) * math.sin(az), math.cos(el) * math.cos(az), math.sin(el)])


class Renderer:
    """Images of one scene from a camera (module doc); ``rng`` draws the albedo texture."""

    def __init__(self, scene: Scene, camera: PinholeCamera, cfg: RenderConfig, rng: np.random.Generator):
        self.scene, self.camera, self.cfg = scene, camera, cfg
        self.sun = sun_direction(cfg)
        t = scene.terrain
        x0, x1, y0, y1 = t.bounds
        self._x = np.arange(x0, x1 + 1e-9, cfg.shade_spacing_m)
        self._y = np.arange(y0, y1 + 1e-9, cfg.shade_spacing_m)
        X, Y = np.meshgrid(self._x, self._y, indexing="ij")
        gx, gy = t.gradient(X, Y)
        n = np.stack([-gx, -gy, np.ones_like(gx)], axis=-1)
        self._normal = (n / np.linalg.norm(n, axis=-1, keepdims=True)).astype(np.float32)
        mu0 = np.clip(self._normal @ self.sun, 0.0, None)
        mu0[self._terrain_shadow(X, Y) | self._rock_shadow(X, Y)] = 0.0
        self._mu0 = mu0.astype(np.float32)
        sp = cfg.shade_spacing_m
        field = gaussian_random_field(X.shape, (sp, sp), cfg.albedo_variation, cfg.albedo_corr_length_m, rng)
        self._albedo = (cfg.albedo * np.clip(1.0 + field, 0.2, None)).astype(np.float32)
        self._crater_id = self._crater_raster()

    # ---------------------------------------------------------------- per scene

    def _terrain_shadow(self, X: np.ndarray, Y: np.ndarray) -> np.ndarray:
        t, s, c = self.scene.terrain, self.sun, self.cfg
        z0 = t.height(X, Y)
        horiz = math.hypot(s[0], s[1])
        tan_el = s[2] / horiz
        shadow = np.zeros(X.shape, dtype=bool)
        for d in np.arange(c.shadow_step_m, c.shadow_length_m + 1e-9, c.shadow_step_m):
            xs, ys = X + d * s[0] / horiz, Y + d * s[1] / horiz
            inside = t.contains(xs, ys)
            h = np.full(X.shape, -np.inf)
            h[inside] = t.grid_height(xs[inside], ys[inside])
            shadow |= h > z0 + d * tan_el + 1e-3
        return shadow

    def _rock_shadow(self, X: np.ndarray, Y: np.ndarray) -> np.ndarray:
        """Raster cells whose sun ray meets a rock (each rock over its footprint's box)."""
        rocks, s, sp = self.scene.rocks, self.sun, self.cfg.shade_spacing_m
        s_h = s[:2] / math.hypot(*s[:2])  # horizontal unit vector towards the sun
        shadow = np.zeros(X.shape, dtype=bool)
        z = self.scene.terrain.height(rocks.position_m[:, 0], rocks.position_m[:, 1])
        for c, a, zg in zip(rocks.position_m, 0.5 * rocks.size_m, z):
            top = c[2] + a[2] - zg
            if top <= 0:
                continue
            reach = top / math.tan(math.radians(self.cfg.sun_elevation_deg))  # shadow length on level ground
            lo = c[:2] - a[:2] - reach * np.maximum(s_h, 0) - sp
            hi = c[:2] + a[:2] + reach * np.maximum(-s_h, 0) + sp
            i0, i1 = np.searchsorted(self._x, [lo[0], hi[0]])
            j0, j1 = np.searchsorted(self._y, [lo[1], hi[1]])
            if i1 <= i0 or j1 <= j0:
                continue
            xs, ys = X[i0:i1, j0:j1], Y[i0:i1, j0:j1]
            p = np.stack([xs, ys, self.scene.terrain.height(xs, ys)], axis=-1)
            hit = _ray_ellipsoid(p.reshape(-1, 3), np.broadcast_to(s, (p.size // 3, 3)), c, a)
            shadow[i0:i1, j0:j1] |= np.isfinite(hit).reshape(xs.shape)
        return shadow

    def _crater_raster(self) -> np.ndarray:
        """Raster of the id of the crater whose rim crest encloses the cell (the smallest
        where they overlap; -1: none), float32 so that OpenCV warps it (ids < 2^24)."""
        craters, sp = self.scene.craters, self.cfg.shade_spacing_m
        ids = np.full((len(self._x), len(self._y)), -1.0, dtype=np.float32)
        for k in np.argsort(-craters.size_m[:, 0], kind="stable"):
            (cx, cy), r = craters.position_m[k, :2], 0.5 * craters.size_m[k, 0]
            i0, i1 = np.searchsorted(self._x, [cx - r - sp, cx + r + sp])
            j0, j1 = np.searchsorted(self._y, [cy - r - sp, cy + r + sp])
            inside = np.hypot(self._x[i0:i1, None] - cx, self._y[None, j0:j1] - cy) < r
            ids[i0:i1, j0:j1][inside] = craters.id[k]
        return ids

    # ---------------------------------------------------------------- per frame

    def _lookup(self, grid: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Bilinear lookup of a raster (nx, ny[, k]) at points inside the scene."""
        fx = np.clip((x - self._x[0]) / self.cfg.shade_spacing_m, 0, len(self._x) - 1.001)
        fy = np.clip((y - self._y[0]) / self.cfg.shade_spacing_m, 0, len(self._y) - 1.001)
        i, j = fx.astype(int), fy.astype(int)
        wx, wy = fx - i, fy - j
        if grid.ndim == 3:
            wx, wy = wx[..., None], wy[..., None]
        return (grid[i, j] * (1 - wx) * (1 - wy) + grid[i + 1, j] * wx * (1 - wy)
                + grid[i, j + 1] * (1 - wx) * wy + grid[i + 1, j + 1] * wx * wy)

    def _radiance(self, p: np.ndarray, normal: np.ndarray, mu0: np.ndarray, albedo: np.ndarray, cam: np.ndarray) -> np.ndarray:
        view = cam - p
        mu = np.clip(np.einsum("...i,...i->...", normal, view) / np.linalg.norm(view, axis=-1), 1e-3, None)
        return albedo * mu0 / (mu0 + mu)

    def render(self, R_BtoG: np.ndarray, p_BinG: np.ndarray, rng: np.random.Generator) -> RenderedFrame:
        cam, c = self.camera, self.cfg
        R_CtoG, p_C = cam.pose_in_G(np.asarray(R_BtoG, float), np.asarray(p_BinG, float))
        # Virtual level camera: same centre and heading, columns in vertical planes.
        fwd = R_CtoG[:, 2].copy()
        fwd[2] = 0.0
        fwd /= np.linalg.norm(fwd)
        down = np.array([0.0, 0.0, -1.0])
        R_VtoG = np.column_stack([np.cross(down, fwd), down, fwd])
        m = c.margin_px
        W, H = cam.width_px + 2 * m, cam.height_px + 2 * m
        f, cx, cy = cam.focal_px, cam.cx_px + m, cam.cy_px + m
        tan_a = (np.arange(W) + 0.5 - cx) / f
        dirs = R_VtoG[:, 0][None, :2] * tan_a[:, None] + fwd[None, :2]  # horizontal, not unit: depth 1
        n_steps = int(math.log(c.max_distance_m / c.min_distance_m) / math.log1p(c.step_growth)) + 1
        depth_k = c.min_distance_m * (1.0 + c.step_growth) ** np.arange(n_steps)  # z-depth in V
        xs = p_C[0] + depth_k[:, None] * dirs[None, :, 0]
        ys = p_C[1] + depth_k[:, None] * dirs[None, :, 1]
        t = self.scene.terrain
        inside = t.contains(xs, ys)
        h = np.full(xs.shape, np.nan)
        h[inside] = t.grid_height(xs[inside], ys[inside])
        rows = np.where(inside, cy + f * (p_C[2] - h) / depth_k[:, None], np.inf)
        run_min = np.minimum.accumulate(rows, axis=0)  # (steps, W), non-increasing down the steps
        r = np.arange(H) + 0.5
        k_of = np.stack([np.searchsorted(-run_min[:, u], -r, side="left") for u in range(W)], axis=1)  # (H, W)
        ground = k_of < n_steps
        k_c = np.minimum(k_of, n_steps - 1)
        u_idx = np.broadcast_to(np.arange(W), (H, W))
        gx, gy = xs[k_c, u_idx], ys[k_c, u_idx]
        depth_v = np.where(ground, depth_k[k_c], np.nan)
        p = np.stack([gx, gy, h[k_c, u_idx]], axis=-1)  # the march's own heights (NaN off the terrain: sky)
        rad = self._radiance(p, self._lookup(self._normal, gx, gy), self._lookup(self._mu0, gx, gy),
                             self._lookup(self._albedo, gx, gy), p_C)
        rad = np.where(ground, rad, 0.0).astype(np.float32)
        mu0_v = np.where(ground, self._lookup(self._mu0, gx, gy), np.nan).astype(np.float32)
        sp = self.cfg.shade_spacing_m
        ci = np.clip(np.rint((gx - self._x[0]) / sp), 0, len(self._x) - 1).astype(int)
        cj = np.clip(np.rint((gy - self._y[0]) / sp), 0, len(self._y) - 1).astype(int)
        crater_v = np.where(ground, self._crater_id[ci, cj], -1.0).astype(np.float32)
        ray_len = (depth_v * np.sqrt(1.0 + tan_a[None, :] ** 2 + ((r[:, None] - cy) / f) ** 2)).astype(np.float32)
        # Virtual -> real camera: x_V ~ K_V R_GtoV R_CtoG K^-1 x_C, in OpenCV's pixel index
        # coordinates (index i is the centre of pixel [i, i + 1) of the camera model).
        K_V = np.array([[f, 0.0, cx - 0.5], [0.0, f, cy - 0.5], [0.0, 0.0, 1.0]])
        K_C = np.array([[f, 0.0, cam.cx_px - 0.5], [0.0, f, cam.cy_px - 0.5], [0.0, 0.0, 1.0]])
        Hm = K_V @ R_VtoG.T @ R_CtoG @ np.linalg.inv(K_C)
        size = (cam.width_px, cam.height_px)
        flags = cv2.WARP_INVERSE_MAP
        img = cv2.warpPerspective(rad, Hm, size, flags=cv2.INTER_LINEAR | flags, borderValue=0.0)
        length = cv2.warpPerspective(np.nan_to_num(ray_len, nan=np.inf), Hm, size, flags=cv2.INTER_NEAREST | flags,
                                     borderValue=np.inf)
        nearest = cv2.INTER_NEAREST | flags
        incidence = cv2.warpPerspective(mu0_v, Hm, size, flags=nearest, borderValue=np.nan)
        instance = cv2.warpPerspective(crater_v, Hm, size, flags=nearest, borderValue=-1.0)
        uu, vv = np.meshgrid(np.arange(cam.width_px) + 0.5, np.arange(cam.height_px) + 0.5)
        ray_C = np.stack([(uu - cam.cx_px) / f, (vv - cam.cy_px) / f, np.ones_like(uu)], axis=-1)
        depth = length / np.linalg.norm(ray_C, axis=-1)
        self._draw_rocks(img, depth, instance, incidence, ray_C, R_CtoG, p_C)
        dn = np.clip(img * c.exposure * 255.0 + rng.normal(0.0, c.noise_dn, img.shape), 0, 255)
        return RenderedFrame(image=dn.astype(np.uint8), depth_m=np.where(np.isfinite(depth), depth, np.nan).astype(np.float32),
                             instance=instance.astype(np.int32), incidence=incidence, p_CinG_m=p_C)

    def _draw_rocks(self, img, depth, instance, incidence, ray_C, R_CtoG, p_C) -> None:
        """Rocks ray cast into the image, depth, instance and incidence buffers, in place."""
        rocks, cam = self.scene.rocks, self.camera
        rel = (rocks.position_m - p_C) @ R_CtoG  # in C
        radius = 0.5 * rocks.size_m.max(axis=1)
        near = (rel[:, 2] > radius + 0.1) & (np.linalg.norm(rel, axis=1) < self.cfg.max_distance_m)
        for lid, c, a, pc, rad in zip(rocks.id[near], rocks.position_m[near], 0.5 * rocks.size_m[near], rel[near], radius[near]):
            u = cam.focal_px * pc[0] / pc[2] + cam.cx_px
            v = cam.focal_px * pc[1] / pc[2] + cam.cy_px
            half = cam.focal_px * rad / (pc[2] - rad) + 1
            u0, u1 = int(max(0, u - half)), int(min(cam.width_px, u + half + 1))
            v0, v1 = int(max(0, v - half)), int(min(cam.height_px, v + half + 1))
            if u1 <= u0 or v1 <= v0:
                continue
            d_C = ray_C[v0:v1, u0:u1].reshape(-1, 3)
            d_G = d_C @ R_CtoG.T
            s = _ray_ellipsoid(np.broadcast_to(p_C, d_G.shape), d_G, c, a)  # along d_C, whose z is 1: depth
            patch = depth[v0:v1, u0:u1].reshape(-1)
            front = np.isfinite(s) & (s < patch)
            if not front.any():
                continue
            hit = p_C + s[front, None] * d_G[front]
            normal = (hit - c) / a**2
            normal /= np.linalg.norm(normal, axis=1, keepdims=True)
            mu0 = np.clip(normal @ self.sun, 0.0, None)
            shape = (v1 - v0, u1 - u0)
            vals = img[v0:v1, u0:u1].reshape(-1)
            vals[front] = self._radiance(hit, normal, mu0, np.full(len(hit), self.cfg.albedo, np.float32), p_C)
            patch[front] = s[front]
            img[v0:v1, u0:u1] = vals.reshape(shape)
            depth[v0:v1, u0:u1] = patch.reshape(shape)
            instance[v0:v1, u0:u1][front.reshape(shape)] = lid
            incidence[v0:v1, u0:u1][front.reshape(shape)] = mu0


def _ray_ellipsoid(o: np.ndarray, d: np.ndarray, centre: np.ndarray, semi: np.ndarray) -> np.ndarray:
    """First positive ray parameter t of o + t d on the axis-aligned ellipsoid (inf: none)."""
    oo = (o - centre) / semi
    dd = d / semi
    A = np.einsum("ij,ij->i", dd, dd)
    B = np.einsum("ij,ij->i", oo, dd)
    C = np.einsum("ij,ij->i", oo, oo) - 1.0
    disc = B * B - A * C
    with np.errstate(invalid="ignore"):
        sq = np.sqrt(disc)
        t0, t1 = (-B - sq) / A, (-B + sq) / A
    t = np.where(t0 > 1e-6, t0, np.where(t1 > 1e-6, t1, np.inf))
    return np.where(disc >= 0, t, np.inf)
