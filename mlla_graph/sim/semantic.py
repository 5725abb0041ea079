"""The semantic camera: ground-truth landmark detections with visibility (paper §3.1).

For each frame, the landmarks in front of the camera within stereo range and about inside
the field of view are the *candidates*. A candidate is *visible* when

* the sight line from the camera centre to its visible point clears the terrain (DEM)
  and passes through no nearer rock (ray-ellipsoid test; a rock never hides itself). The
  visible point of a crater is its centre on the rim plane, so a rimmed crater's own rim
  hides it unless the camera looks down into it (paper §3.2: "the rover must see it over
  a hill"); that of a rock is the middle of its exposed (unburied) height;
* for a crater, the sight line rises at least ``min_crater_view_elevation_deg`` over
  the rim plane (a crater seen at grazing angle is invisible);
* its bounding box, the projection of its 3D extent (the rim circle of a crater, the
  exposed surface of a rock's ellipsoid) clipped to the image, is at least
  ``min_box_px`` wide.

A box is *partial* when it touches the image border, or when part of the extent lies
outside the image or behind the camera.

Measurements: the raw stereo range (``StereoModel.measure_depth`` of the centre's depth,
scaled to the Euclidean range along the bearing, not bias-corrected; NaN disparities
give no detection), the box with edge noise, and a size = box width * range / focal
length, times (1 + size_noise_rel * N(0, 1)).

Detector errors (all from ``rng_detector``): omission, class confusion (another class,
uniformly), commission (Poisson false positives per frame with true_id -1). Confidence:
1 - 0.1 U(0, 1) for true detections, U(0.3, 0.9) for false positives.

Random streams: the stereo noise is drawn for every candidate of a frame, before any
detector-dependent test, so changing only ``DetectorConfig`` leaves each landmark's
stereo range unchanged; everything the detector settings touch comes from
``rng_detector``. Each frame's detections are sorted by box centre (u, then v), which
carries no ground truth.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial import cKDTree

from mlla_graph.camera import PinholeCamera
from mlla_graph.config import DetectorConfig
from mlla_graph.stereo import StereoModel
from mlla_graph.types import Detection, Frame, LandmarkClass
from mlla_graph.world.scene import Scene

# Samples of the projected extent: the rim circle of a crater; azimuths x elevations
# (from the ground line to the top) of a rock's exposed ellipsoid surface.
_RIM_SAMPLES = 32
_ROCK_AZIMUTHS = 24
_ROCK_ELEVATIONS = 9
# The sight-line test stops this far (horizontally) short of the visible point [m], plus
# a rock's largest horizontal semi-axis (the ground under the rock).
LOS_END_SKIP_M = 0.3
# Extent points at or behind this camera depth count as behind the camera [m].
_MIN_DEPTH_M = 1e-6
# Confidence of true detections: 1 - _CONF_JITTER * U(0, 1); false positives U(lo, hi).
_CONF_JITTER = 0.1
_FP_CONF_RANGE = (0.3, 0.9)
# False-positive boxes: width U(min_box_px, _FP_MAX_WIDTH_PX), height = width * U(range).
_FP_MAX_WIDTH_PX = 40.0
_FP_HEIGHT_RATIO = (0.2, 1.0)
_N_CLASSES = len(LandmarkClass)


class _SceneGeometry:
    """Per-landmark data of a scene precomputed once for all frames."""

    def __init__(self, scene: Scene) -> None:
        lm = scene.landmarks
        if len(lm) == 0:
            raise ValueError("simulate_frames: the scene has no landmarks")
        self.id = lm.id
        self.cls = lm.cls.astype(np.int64)
        self.centre = lm.position_m
        self.is_rock = self.cls == LandmarkClass.ROCK
        self.semi_axes = 0.5 * lm.size_m
        # Radius of a sphere about the centre that holds the landmark's extent.
        self.extent_radius = np.where(self.is_rock, self.semi_axes.max(axis=1), 0.5 * lm.size_m[:, 0])
        self.tree = cKDTree(self.centre)

        n_crater = int(np.count_nonzero(~self.is_rock))
        self.sub_index = np.zeros(len(lm), dtype=np.int64)  # index within its crater or rock block
        self.sub_index[~self.is_rock] = np.arange(n_crater)
        self.sub_index[self.is_rock] = np.arange(len(lm) - n_crater)

        crater_c = self.centre[~self.is_rock]
        crater_r = self.semi_axes[~self.is_rock, 0]
        phi = np.linspace(0.0, 2.0 * np.pi, _RIM_SAMPLES, endpoint=False)
        ring = np.stack([np.cos(phi), np.sin(phi), np.zeros_like(phi)], axis=1)
        self.crater_extent = crater_c[:, None, :] + crater_r[:, None, None] * ring[None, :, :]

        rock_c = self.centre[self.is_rock]
        rock_a = self.semi_axes[self.is_rock]
        ground = scene.terrain.height(rock_c[:, 0], rock_c[:, 1]) if len(rock_c) else np.zeros(0)
        with np.errstate(divide="ignore", invalid="ignore"):
            sin_low = np.clip((ground - rock_c[:, 2]) / rock_a[:, 2], -1.0, 1.0)
        sin_low = np.nan_to_num(sin_low, nan=-1.0)
        el_low = np.arcsin(sin_low)
        el = el_low[:, None] + (0.5 * np.pi - el_low[:, None]) * np.linspace(0.0, 1.0, _ROCK_ELEVATIONS)[None, :]
        az = np.linspace(0.0, 2.0 * np.pi, _ROCK_AZIMUTHS, endpoint=False)
        cos_el, sin_el = np.cos(el)[:, :, None], np.sin(el)[:, :, None]
        shape = (len(rock_c), _ROCK_ELEVATIONS, _ROCK_AZIMUTHS)
        unit = np.stack(
            [cos_el * np.cos(az), cos_el * np.sin(az), np.broadcast_to(sin_el, shape)], axis=-1
        ).reshape(len(rock_c), -1, 3)
        self.rock_extent = rock_c[:, None, :] + rock_a[:, None, :] * unit

        # Visible point: crater centre on the rim plane; middle of a rock's exposed height.
        self.visible_point = self.centre.copy()
        rock_bottom = np.maximum(ground, rock_c[:, 2] - rock_a[:, 2])
        self.visible_point[self.is_rock, 2] = 0.5 * (rock_bottom + rock_c[:, 2] + rock_a[:, 2])
        self.end_skip = LOS_END_SKIP_M + np.where(self.is_rock, self.semi_axes[:, :2].max(axis=1), 0.0)


def _check_inputs(times_s, R_BtoG, p_BinG) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    t = np.asarray(times_s, dtype=float)
    R = np.asarray(R_BtoG, dtype=float)
    p = np.asarray(p_BinG, dtype=float)
    if t.ndim != 1:
        raise ValueError(f"times_s must have shape (N,), got {t.shape}")
    n = len(t)
    if R.shape != (n, 3, 3):
        raise ValueError(f"R_BtoG must have shape (N, 3, 3) = {(n, 3, 3)}, got {R.shape}")
    if p.shape != (n, 3):
        raise ValueError(f"p_BinG must have shape (N, 3) = {(n, 3)}, got {p.shape}")
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(R)) and np.all(np.isfinite(p))):
        raise ValueError("times_s, R_BtoG and p_BinG must be finite")
    return t, R, p


def _query_sphere(camera: PinholeCamera, max_range_m: float) -> tuple[float, float]:
    """(distance along the optical axis, radius) of a sphere holding the camera's view cone
    cut at max_range_m: the cone of half-angle theta to the farthest image corner."""
    du = max(camera.cx_px, camera.width_px - camera.cx_px)
    dv = max(camera.cy_px, camera.height_px - camera.cy_px)
    cos_theta = math.cos(math.atan(math.hypot(du, dv) / camera.focal_px))
    offset = max_range_m / (2.0 * cos_theta)
    if offset >= max_range_m:
        return 0.0, max_range_m
    return offset, offset


def _boxes(extent_G: np.ndarray, R_CtoG: np.ndarray, p_CinG: np.ndarray, camera: PinholeCamera):
    """Raw boxes (M, 4) of extent samples (M, S, 3) in G, and whether part of each extent
    is behind the camera or outside the image (M,)."""
    pts_C = (extent_G - p_CinG) @ R_CtoG
    z = pts_C[..., 2]
    front = z > _MIN_DEPTH_M
    with np.errstate(divide="ignore", invalid="ignore"):
        u = np.where(front, camera.focal_px * pts_C[..., 0] / z + camera.cx_px, np.nan)
        v = np.where(front, camera.focal_px * pts_C[..., 1] / z + camera.cy_px, np.nan)
    any_front = front.any(axis=1)
    box = np.full((len(extent_G), 4), np.nan)
    if np.any(any_front):
        f = any_front
        box[f] = np.stack([np.nanmin(u[f], 1), np.nanmin(v[f], 1), np.nanmax(u[f], 1), np.nanmax(v[f], 1)], axis=1)
    cut = (
        ~front.all(axis=1)
        | (box[:, 0] < 0.0)
        | (box[:, 1] < 0.0)
        | (box[:, 2] > camera.width_px)
        | (box[:, 3] > camera.height_px)
    )
    return box, cut


def _rock_occluded(
    targets: np.ndarray,
    target_ids: np.ndarray,
    p_CinG: np.ndarray,
    occ_centre: np.ndarray,
    occ_axes: np.ndarray,
    occ_radius: np.ndarray,
    occ_ids: np.ndarray,
) -> np.ndarray:
    """(T,) True where the segment camera -> target passes through a rock ellipsoid other
    than the target itself. A cone test on bounding spheres picks the pairs to test."""
    occluded = np.zeros(len(targets), dtype=bool)
    if len(targets) == 0 or len(occ_centre) == 0:
        return occluded
    to_t = targets - p_CinG
    dist_t = np.linalg.norm(to_t, axis=1)
    to_o = occ_centre - p_CinG
    dist_o = np.linalg.norm(to_o, axis=1)
    cos_half = np.sqrt(np.clip(1.0 - (occ_radius / np.maximum(dist_o, 1e-12)) ** 2, 0.0, 1.0))
    cos_half = np.where(dist_o <= occ_radius, -1.0, cos_half)
    cosang = (to_t / dist_t[:, None]) @ (to_o / dist_o[:, None]).T
    ti, oi = np.nonzero(
        (cosang >= cos_half[None, :])
        & (dist_o[None, :] - occ_radius[None, :] < dist_t[:, None])
        & (occ_ids[None, :] != target_ids[:, None])
    )
    if len(ti) == 0:
        return occluded
    o = (p_CinG - occ_centre[oi]) / occ_axes[oi]
    d = to_t[ti] / occ_axes[oi]
    a = np.einsum("ij,ij->i", d, d)
    b = np.einsum("ij,ij->i", o, d)
    c = np.einsum("ij,ij->i", o, o) - 1.0
    disc = b * b - a * c
    root = np.sqrt(np.maximum(disc, 0.0))
    t_in, t_out = (-b - root) / a, (-b + root) / a
    hit = (disc > 0.0) & (t_in < 1.0) & (t_out > 0.0)
    occluded[ti[hit]] = True
    return occluded


def simulate_frames(
    scene: Scene,
    times_s: np.ndarray,
    R_BtoG: np.ndarray,
    p_BinG: np.ndarray,
    camera: PinholeCamera,
    stereo: StereoModel,
    det_cfg: DetectorConfig,
    rng_stereo: np.random.Generator,
    rng_detector: np.random.Generator,
    *,
    los_step_m: float = 1.0,
) -> list[Frame]:
    """Semantic-camera detections for body poses (R_BtoG, p_BinG) at times_s (module doc).

    ``times_s`` (N,), ``R_BtoG`` (N, 3, 3), ``p_BinG`` (N, 3) [m, in G]; ``los_step_m`` is
    the horizontal sampling step of the terrain sight-line test [m]. Returns one Frame per
    time, in order.
    """
    if not isinstance(scene, Scene):
        raise ValueError(f"simulate_frames needs a Scene, got {type(scene).__name__}")
    t_all, R_all, p_all = _check_inputs(times_s, R_BtoG, p_BinG)
    geo = _SceneGeometry(scene)
    offset, radius = _query_sphere(camera, stereo.max_range_m)
    radius += float(geo.extent_radius.max()) + 1.0
    sin_min_elev = math.sin(math.radians(det_cfg.min_crater_view_elevation_deg))
    w_px, h_px, f_px = float(camera.width_px), float(camera.height_px), camera.focal_px

    frames = []
    for t_s, R_BG, p_BG in zip(t_all, R_all, p_all):
        R_CtoG, p_CinG = camera.pose_in_G(R_BG, p_BG)
        near = np.asarray(geo.tree.query_ball_point(p_CinG + offset * R_CtoG[:, 2], radius, return_sorted=True), dtype=np.int64)
        if len(near) == 0:
            frames.append(Frame(t_s=float(t_s), detections=()))
            continue
        d_G = geo.centre[near] - p_CinG
        d_C = d_G @ R_CtoG
        dist = np.linalg.norm(d_G, axis=1)
        z = d_C[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            u_c = f_px * d_C[:, 0] / z + camera.cx_px
            v_c = f_px * d_C[:, 1] / z + camera.cy_px
            margin = f_px * geo.extent_radius[near] / z
        is_cand = (
            (z > 0.0)
            & (dist >= stereo.min_range_m)
            & (dist <= stereo.max_range_m)
            & (u_c >= -margin)
            & (u_c <= w_px + margin)
            & (v_c >= -margin)
            & (v_c <= h_px + margin)
        )
        cand = near[is_cand]
        # Stereo noise for every candidate (independent of the detector settings).
        depth_raw = stereo.measure_depth(z[is_cand], rng_stereo)
        range_raw = depth_raw * np.sqrt(1.0 + (d_C[is_cand, 0] / z[is_cand]) ** 2 + (d_C[is_cand, 1] / z[is_cand]) ** 2)

        keep = np.isfinite(range_raw)
        crater = ~geo.is_rock[cand]
        sin_elev = (p_CinG[2] - geo.centre[cand, 2]) / dist[is_cand]
        keep &= ~crater | (sin_elev >= sin_min_elev)

        # Upper bound of the box width (bounding sphere, off-axis stretch < 2): skip the
        # exact box of landmarks that cannot reach min_box_px.
        ext = geo.extent_radius[cand]
        z_cand = z[is_cand]
        with np.errstate(divide="ignore"):
            width_bound = np.where(z_cand > ext, 4.0 * f_px * ext / (z_cand - ext), np.inf)
        keep &= width_bound >= det_cfg.min_box_px

        box = np.full((len(cand), 4), np.nan)
        cut = np.zeros(len(cand), dtype=bool)
        for mask, extent in ((crater & keep, geo.crater_extent), (~crater & keep, geo.rock_extent)):
            if np.any(mask):
                box[mask], cut[mask] = _boxes(extent[geo.sub_index[cand[mask]]], R_CtoG, p_CinG, camera)
        with np.errstate(invalid="ignore"):
            box = np.column_stack(
                [np.clip(box[:, 0], 0, w_px), np.clip(box[:, 1], 0, h_px), np.clip(box[:, 2], 0, w_px), np.clip(box[:, 3], 0, h_px)]
            )
            keep &= (box[:, 2] - box[:, 0] >= det_cfg.min_box_px) & (box[:, 3] > box[:, 1])

        sel = np.flatnonzero(keep)
        if len(sel):
            clear = scene.terrain.line_of_sight_clear(
                p_CinG, geo.visible_point[cand[sel]], step_m=los_step_m, end_skip_m=geo.end_skip[cand[sel]]
            )
            sel = sel[clear]
        if len(sel):
            occ = near[geo.is_rock[near] & (z + geo.extent_radius[near] > 0.0)]
            hidden = _rock_occluded(
                geo.visible_point[cand[sel]],
                geo.id[cand[sel]],
                p_CinG,
                geo.centre[occ],
                geo.semi_axes[occ],
                geo.extent_radius[occ],
                geo.id[occ],
            )
            sel = sel[~hidden]

        frames.append(
            Frame(
                t_s=float(t_s),
                detections=_detect(
                    geo.cls[cand[sel]], geo.id[cand[sel]], box[sel], cut[sel], range_raw[sel], camera, stereo, det_cfg, rng_detector
                ),
            )
        )
    return frames


def _detect(
    cls: np.ndarray,
    ids: np.ndarray,
    box: np.ndarray,
    cut: np.ndarray,
    range_m: np.ndarray,
    camera: PinholeCamera,
    stereo: StereoModel,
    det_cfg: DetectorConfig,
    rng: np.random.Generator,
) -> tuple[Detection, ...]:
    """Detector outputs for the visible landmarks of one frame, plus false positives.

    Every draw has a fixed size per visible landmark, whatever the rates, so changing one
    rate changes only what that rate decides."""
    n = len(ids)
    w_px, h_px, f_px = float(camera.width_px), float(camera.height_px), camera.focal_px
    edge_noise = rng.normal(0.0, det_cfg.bbox_noise_px, size=(n, 4))
    size_noise = rng.standard_normal(n)
    u_omit = rng.uniform(size=n)
    u_confuse = rng.uniform(size=n)
    class_shift = rng.integers(1, _N_CLASSES, size=n)
    conf = 1.0 - _CONF_JITTER * rng.uniform(size=n)

    noisy = box + edge_noise
    noisy = np.column_stack(
        [
            np.clip(np.minimum(noisy[:, 0], noisy[:, 2]), 0, w_px),
            np.clip(np.minimum(noisy[:, 1], noisy[:, 3]), 0, h_px),
            np.clip(np.maximum(noisy[:, 0], noisy[:, 2]), 0, w_px),
            np.clip(np.maximum(noisy[:, 1], noisy[:, 3]), 0, h_px),
        ]
    )
    partial = camera.touches_border(noisy) | cut if n else np.zeros(0, dtype=bool)
    size = (noisy[:, 2] - noisy[:, 0]) * range_m / f_px * (1.0 + det_cfg.size_noise_rel * size_noise)
    out_cls = np.where(u_confuse < det_cfg.class_confusion, (cls + class_shift) % _N_CLASSES, cls)
    kept = u_omit >= det_cfg.omission_rate

    n_fp = int(rng.poisson(det_cfg.commission_rate))
    fp_w = np.minimum(rng.uniform(det_cfg.min_box_px, max(det_cfg.min_box_px, _FP_MAX_WIDTH_PX), size=n_fp), w_px)
    fp_h = np.minimum(fp_w * rng.uniform(*_FP_HEIGHT_RATIO, size=n_fp), h_px)
    fp_u0 = rng.uniform(size=n_fp) * (w_px - fp_w)
    fp_v0 = rng.uniform(size=n_fp) * (h_px - fp_h)
    fp_box = np.column_stack([fp_u0, fp_v0, fp_u0 + fp_w, fp_v0 + fp_h])
    fp_cls = rng.integers(0, _N_CLASSES, size=n_fp)
    fp_range = np.exp(rng.uniform(math.log(stereo.min_range_m), math.log(stereo.max_range_m), size=n_fp))
    fp_conf = rng.uniform(*_FP_CONF_RANGE, size=n_fp)
    fp_partial = camera.touches_border(fp_box) if n_fp else np.zeros(0, dtype=bool)

    all_box = np.concatenate([noisy[kept], fp_box]).reshape(-1, 4)
    all_cls = np.concatenate([out_cls[kept], fp_cls])
    all_conf = np.concatenate([conf[kept], fp_conf])
    all_range = np.concatenate([range_m[kept], fp_range])
    all_size = np.concatenate([size[kept], fp_w * fp_range / f_px])
    all_partial = np.concatenate([partial[kept], fp_partial])
    all_id = np.concatenate([ids[kept], np.full(n_fp, -1, dtype=np.int64)])
    order = np.lexsort((all_box[:, 1] + all_box[:, 3], all_box[:, 0] + all_box[:, 2]))
    classes = list(LandmarkClass)
    return tuple(
        Detection(
            cls=classes[c],
            bbox_px=tuple(b),
            confidence=cf,
            range_m=r,
            size_m=s,
            partial=pa,
            true_id=i,
        )
        for c, b, cf, r, s, pa, i in zip(
            all_cls[order].tolist(),
            all_box[order].tolist(),
            all_conf[order].tolist(),
            all_range[order].tolist(),
            all_size[order].tolist(),
            all_partial[order].tolist(),
            all_id[order].tolist(),
        )
    )
