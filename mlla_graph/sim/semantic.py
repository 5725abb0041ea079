"""The semantic camera: ground-truth landmark detections with visibility (paper §3.1).

For each frame, the landmarks in front of the camera within stereo range and about inside
the field of view are the *candidates*. A candidate is *visible* when

* the sight line from the camera centre to its visible point clears the terrain (the
  DEM as ``Terrain.line_of_sight_clear`` sees it) and passes through no nearer rock
  (ray-ellipsoid test; a rock never hides itself). The visible point of a crater is its
  centre on the rim plane, so a rimmed crater's own near rim crest (tested explicitly,
  as the DEM sampling could step over it) hides it unless the camera looks down into it
  (paper §3.2: "the rover must see it over a hill"); that of a rock is the middle of its
  exposed (unburied) height;
* for a crater, the sight line rises at least ``min_crater_view_elevation_deg`` over
  the rim plane (a crater seen at grazing angle is invisible);
* its noiseless bounding box, the projection of its 3D extent clipped to the image, is
  at least ``min_box_px`` wide. A crater's box is the exact box of its rim circle (from
  32 rim points where the circle reaches behind the camera); a rock's comes from points
  on the exposed part of its ellipsoid (24 azimuths x 7 elevations, so up to ~1 % small).

A box is *partial* when the reported (noisy) box touches the image border, or when part
of the extent lies outside the image or behind the camera.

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
from functools import partial

import numpy as np

from mlla_graph.camera import PinholeCamera
from mlla_graph.config import DetectorConfig
from mlla_graph.stereo import StereoModel
from mlla_graph.types import Detection, Frame, LandmarkClass
from mlla_graph.world.scene import Scene
from mlla_graph.world.terrain import Terrain

# Samples of the projected extent where no exact box is computed: the unit rim circle of
# a crater reaching behind the camera; azimuths x elevations (from the ground line to the
# top) of a rock's exposed ellipsoid surface.
_RIM_PHI = np.linspace(0.0, 2.0 * np.pi, 32, endpoint=False)
_RIM_RING = np.stack([np.cos(_RIM_PHI), np.sin(_RIM_PHI), np.zeros_like(_RIM_PHI)], axis=1)
_ROCK_AZIMUTHS = 24
_ROCK_ELEVATIONS = 7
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
_CLASSES = tuple(LandmarkClass)
_N_CLASSES = len(_CLASSES)
_CLASS_OBJECTS = np.array(_CLASSES, dtype=object)  # class number -> LandmarkClass
_new_detection = partial(tuple.__new__, Detection)
# Cell size of the grid prefilter [m].
_CELL_M = 10.0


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
        # Coarse grid prefilter: landmarks binned in _CELL_M cells, each cell with a bounding
        # sphere that holds the extents of its landmarks.
        cell_xy = np.floor((self.centre[:, :2] - self.centre[:, :2].min(axis=0)) / _CELL_M).astype(np.int64)
        _, self.cell_index = np.unique(cell_xy[:, 0] * (cell_xy[:, 1].max() + 1) + cell_xy[:, 1], return_inverse=True)
        n_cells = int(self.cell_index.max()) + 1
        lo = np.full((n_cells, 3), np.inf)
        hi = np.full((n_cells, 3), -np.inf)
        np.minimum.at(lo, self.cell_index, self.centre)
        np.maximum.at(hi, self.cell_index, self.centre)
        self.cell_centre = 0.5 * (lo + hi)
        self.cell_radius = np.zeros(n_cells)
        reach = np.linalg.norm(self.centre - self.cell_centre[self.cell_index], axis=1) + self.extent_radius
        np.maximum.at(self.cell_radius, self.cell_index, reach)

        self.rock_index = np.zeros(len(lm), dtype=np.int64)  # row in rock_extent of a rock
        self.rock_index[self.is_rock] = np.arange(np.count_nonzero(self.is_rock))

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
        ).reshape(len(rock_c), _ROCK_ELEVATIONS * _ROCK_AZIMUTHS, 3)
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


def _view_half_angle(camera: PinholeCamera) -> float:
    """Half-angle [rad] of the cone about the optical axis through the farthest image corner."""
    du = max(camera.cx_px, camera.width_px - camera.cx_px)
    dv = max(camera.cy_px, camera.height_px - camera.cy_px)
    return math.atan(math.hypot(du, dv) / camera.focal_px)


def _near_landmarks(geo: _SceneGeometry, p_CinG: np.ndarray, axis_G: np.ndarray, half_angle: float, max_range_m: float):
    """Indices (sorted) of the landmarks in grid cells whose bounding sphere meets the view
    cone (apex p_CinG, unit axis axis_G, half_angle) cut at max_range_m. The cone is
    widened by twice a sphere's angular radius, more than the candidate test's pixel
    margin (extent / depth, at most 1 / cos(half_angle) times the angular radius) needs."""
    v = geo.cell_centre - p_CinG
    dist = np.linalg.norm(v, axis=1)
    r = geo.cell_radius
    with np.errstate(divide="ignore", invalid="ignore"):
        angle = np.arccos(np.clip(v @ axis_G / dist, -1.0, 1.0))
        widen = np.arcsin(np.clip(2.0 * r / dist, 0.0, 1.0))
    ok = (dist <= max_range_m + r) & ((dist <= r) | (angle <= half_angle + widen))
    return np.flatnonzero(ok[geo.cell_index])


def _boxes(extent_G: np.ndarray, R_CtoG: np.ndarray, p_CinG: np.ndarray, camera: PinholeCamera):
    """Raw boxes (M, 4) of extent samples (M, S, 3) in G (NaN where no sample is in front
    of the camera), and whether part of each extent is behind the camera or outside the
    image (M,)."""
    pts_C = (extent_G - p_CinG) @ R_CtoG
    z = pts_C[..., 2]
    front = z > _MIN_DEPTH_M
    # Usually every sample is in front: then the masking below would change nothing.
    all_front = bool(front.all())
    inv_z = camera.focal_px / (z if all_front else np.where(front, z, 1.0))
    u = pts_C[..., 0] * inv_z + camera.cx_px
    v = pts_C[..., 1] * inv_z + camera.cy_px
    if all_front:
        box = np.stack([u.min(axis=1), v.min(axis=1), u.max(axis=1), v.max(axis=1)], axis=1)
        return box, _beyond_image(box, camera)
    box = np.stack(
        [
            np.where(front, u, np.inf).min(axis=1),
            np.where(front, v, np.inf).min(axis=1),
            np.where(front, u, -np.inf).max(axis=1),
            np.where(front, v, -np.inf).max(axis=1),
        ],
        axis=1,
    )
    box[~front.any(axis=1)] = np.nan
    return box, ~front.all(axis=1) | _beyond_image(box, camera)


def _beyond_image(box: np.ndarray, camera: PinholeCamera) -> np.ndarray:
    """(M,) True where a raw box (M, 4) reaches outside the image."""
    return (box[:, 0] < 0.0) | (box[:, 1] < 0.0) | (box[:, 2] > camera.width_px) | (box[:, 3] > camera.height_px)


def _circle_boxes(centre_C: np.ndarray, radius: np.ndarray, R_CtoG: np.ndarray, camera: PinholeCamera):
    """Exact raw boxes (M, 4) of horizontal circles (centres (M, 3) in C, radii (M,)), and
    (M,) True where the whole circle is in front of the camera (elsewhere the box is NaN).

    On the circle c + r (cos phi e1 + sin phi e2), with e1, e2 the G x and y axes in C,
    a ratio X / Z = (a0 + a1 cos + a2 sin) / (b0 + b1 cos + b2 sin) is stationary where
    A cos phi + B sin phi + C = 0, A = a2 b0 - a0 b2, B = a0 b1 - a1 b0, C = a2 b1 - a1 b2.
    """
    e1, e2 = R_CtoG[0, :], R_CtoG[1, :]
    r = radius[:, None]
    b0, b1, b2 = centre_C[:, 2:3], r * e1[2], r * e2[2]
    whole = (b0[:, 0] - np.hypot(b1[:, 0], b2[:, 0])) > _MIN_DEPTH_M
    # Both image axes at once, (M, 2): column 0 the x ratio (u), column 1 the y ratio (v).
    a0, a1, a2 = centre_C[:, :2], r * e1[:2], r * e2[:2]
    A, B, C = a2 * b0 - a0 * b2, a0 * b1 - a1 * b0, a2 * b1 - a1 * b2
    rho = np.hypot(A, B)
    with np.errstate(divide="ignore", invalid="ignore"):
        half = np.arccos(np.clip(np.where(rho > 0, -C / rho, 1.0), -1.0, 1.0))
    phi = np.arctan2(B, A)[:, :, None] + np.stack([half, -half], axis=2)
    cos_phi, sin_phi = np.cos(phi), np.sin(phi)
    a0, a1, a2, b0, b1, b2 = (c[:, :, None] for c in (a0, a1, a2, b0, b1, b2))
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = (a0 + a1 * cos_phi + a2 * sin_phi) / (b0 + b1 * cos_phi + b2 * sin_phi)
    c_px = (camera.cx_px, camera.cy_px)
    box = np.concatenate([camera.focal_px * ratio.min(axis=2) + c_px, camera.focal_px * ratio.max(axis=2) + c_px], axis=1)
    box[~whole] = np.nan
    return box, whole


def _possible_occluders(
    geo: _SceneGeometry, near: np.ndarray, xyz_near: np.ndarray, dist_near: np.ndarray, targets_C: np.ndarray
) -> np.ndarray:
    """Rocks among ``near`` (centres at camera coordinates ``xyz_near``, distances
    ``dist_near``) whose bounding sphere can meet a sight line from the camera to a target
    point (``targets_C``, camera coordinates): nearer than the farthest target and, for a
    sphere wholly in front of the camera, with a footprint in normalised image coordinates
    that overlaps the targets' (a sight line keeps one normalised coordinate along its length)."""
    rock = geo.is_rock[near]
    near, xyz_near, dist_near = near[rock], xyz_near[rock], dist_near[rock]
    r = geo.extent_radius[near]
    x, y, z = xyz_near[:, 0], xyz_near[:, 1], xyz_near[:, 2]
    ok = (z + r > 0.0) & (dist_near - r < np.linalg.norm(targets_C, axis=1).max())
    if np.all(targets_C[:, 2] > 0.0):
        ahead = z > r
        for c, t in ((x, targets_C[:, 0] / targets_C[:, 2]), (y, targets_C[:, 1] / targets_C[:, 2])):
            # Over the sphere's bounding box, c'/z' lies in [(c - r)/(z -/+ r), (c + r)/(z -/+ r)].
            with np.errstate(divide="ignore", invalid="ignore"):
                lo = np.minimum((c - r) / (z - r), (c - r) / (z + r))
                hi = np.maximum((c + r) / (z - r), (c + r) / (z + r))
            ok &= ~ahead | ((hi >= t.min()) & (lo <= t.max()))
    return near[ok]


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
    ti, oi = np.nonzero(cosang >= cos_half[None, :])
    # The few pairs in a cone are cheaper to test further one by one than as a matrix.
    nearer = (dist_o[oi] - occ_radius[oi] < dist_t[ti]) & (occ_ids[oi] != target_ids[ti])
    ti, oi = ti[nearer], oi[nearer]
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
    if not isinstance(camera, PinholeCamera) or not isinstance(stereo, StereoModel):
        raise ValueError("simulate_frames needs a PinholeCamera and a StereoModel")
    if not isinstance(det_cfg, DetectorConfig):
        raise ValueError(f"simulate_frames needs a DetectorConfig, got {type(det_cfg).__name__}")
    if not los_step_m > 0:
        raise ValueError(f"los_step_m must be positive, got {los_step_m}")
    t_all, R_all, p_all = _check_inputs(times_s, R_BtoG, p_BinG)
    geo = _SceneGeometry(scene)
    half_angle = _view_half_angle(camera)
    sin_min_elev = math.sin(math.radians(det_cfg.min_crater_view_elevation_deg))
    w_px, h_px, f_px = float(camera.width_px), float(camera.height_px), camera.focal_px

    frames = []
    for t_s, R_BG, p_BG in zip(t_all, R_all, p_all):
        R_CtoG, p_CinG = camera.pose_in_G(R_BG, p_BG)
        near = _near_landmarks(geo, p_CinG, R_CtoG[:, 2], half_angle, stereo.max_range_m)
        d_C = (geo.centre[near] - p_CinG) @ R_CtoG
        z = d_C[:, 2]
        dist = np.linalg.norm(d_C, axis=1)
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
        # Stereo noise for every candidate, before any detector-dependent test.
        depth_raw = stereo.measure_depth(z[is_cand], rng_stereo)
        range_raw = depth_raw * dist[is_cand] / z[is_cand]
        sel, box, cut = _visible(
            geo, scene.terrain, cand, np.isfinite(range_raw), d_C[is_cand], dist[is_cand], near, d_C,
            dist, R_CtoG, p_CinG, camera, det_cfg, sin_min_elev, los_step_m,
        )
        detections = _detect(
            geo.cls[cand[sel]], geo.id[cand[sel]], box, cut, range_raw[sel], camera, stereo, det_cfg, rng_detector
        )
        frames.append(Frame(t_s=float(t_s), detections=detections))
    return frames


def _visible(
    geo: _SceneGeometry,
    terrain: Terrain,
    cand: np.ndarray,
    keep: np.ndarray,
    xyz_cand: np.ndarray,
    dist_cand: np.ndarray,
    near: np.ndarray,
    xyz_near: np.ndarray,
    dist_near: np.ndarray,
    R_CtoG: np.ndarray,
    p_CinG: np.ndarray,
    camera: PinholeCamera,
    det_cfg: DetectorConfig,
    sin_min_elev: float,
    los_step_m: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Which candidates (landmark indices ``cand``, pre-selected by ``keep``) are visible:
    indices into ``cand``, their clipped boxes (M, 4) and extent-cut flags (M,).
    Cheap per-landmark tests first, then sight lines, and boxes only for what is seen."""
    f_px = camera.focal_px
    crater = ~geo.is_rock[cand]
    keep = keep & (~crater | ((p_CinG[2] - geo.centre[cand, 2]) / dist_cand >= sin_min_elev))
    # Drop landmarks that cannot reach min_box_px: the image width of the bounding sphere
    # (radius r, centre at camera x, z; rho = |(x, z)|) is 2 f r sqrt(rho^2 - r^2) /
    # (z^2 - r^2) while z > r, and the landmark lies inside it.
    r = geo.extent_radius[cand]
    x_c, z_c = xyz_cand[:, 0], xyz_cand[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        width_bound = np.where(
            z_c > r, 2.0 * f_px * r * np.sqrt(x_c * x_c + z_c * z_c - r * r) / (z_c * z_c - r * r), np.inf
        )
    keep &= width_bound >= det_cfg.min_box_px

    # A rimmed crater's own near rim crest hides its centre unless the sight line passes
    # above the crest (the camera looks down into the crater).
    rimmed = np.flatnonzero(keep & (geo.cls[cand] == LandmarkClass.CRATER_RIMMED))
    if len(rimmed):
        c = geo.centre[cand[rimmed]]
        rim_r = geo.semi_axes[cand[rimmed], 0]
        off = p_CinG[:2] - c[:, :2]
        horiz = np.hypot(off[:, 0], off[:, 1])
        outside = horiz > rim_r
        frac = np.where(outside, rim_r / np.maximum(horiz, 1e-12), 0.0)
        crest_h = terrain.grid_height(c[:, 0] + off[:, 0] * frac, c[:, 1] + off[:, 1] * frac)
        ray_z = c[:, 2] + (p_CinG[2] - c[:, 2]) * frac
        keep[rimmed[outside & (ray_z < crest_h)]] = False

    sel = np.flatnonzero(keep)
    if len(sel):
        clear = terrain.line_of_sight_clear(
            p_CinG, geo.visible_point[cand[sel]], step_m=los_step_m, end_skip_m=geo.end_skip[cand[sel]]
        )
        sel = sel[clear]
    if len(sel):
        targets = geo.visible_point[cand[sel]]
        occ = _possible_occluders(geo, near, xyz_near, dist_near, (targets - p_CinG) @ R_CtoG)
        hidden = _rock_occluded(
            targets,
            geo.id[cand[sel]],
            p_CinG,
            geo.centre[occ],
            geo.semi_axes[occ],
            geo.extent_radius[occ],
            geo.id[occ],
        )
        sel = sel[~hidden]
    return _visible_boxes(geo, cand, sel, crater[sel], xyz_cand, R_CtoG, p_CinG, camera, det_cfg)


def _visible_boxes(
    geo: _SceneGeometry,
    cand: np.ndarray,
    sel: np.ndarray,
    is_crater: np.ndarray,
    xyz_cand: np.ndarray,
    R_CtoG: np.ndarray,
    p_CinG: np.ndarray,
    camera: PinholeCamera,
    det_cfg: DetectorConfig,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``_visible``'s last step, over the seen candidates ``sel`` (indices into ``cand``;
    ``is_crater`` per entry of ``sel``): their boxes, exact for a crater rim wholly in front
    of the camera, else from extent samples; then clipped to the image and the min_box_px
    test. Returns what passes: indices into ``cand``, boxes (M, 4), extent-cut flags (M,)."""
    w_px, h_px = float(camera.width_px), float(camera.height_px)
    box = np.full((len(sel), 4), np.nan)
    cut = np.zeros(len(sel), dtype=bool)
    craters = np.flatnonzero(is_crater)
    if len(craters):
        ci = cand[sel[craters]]
        box[craters], whole = _circle_boxes(xyz_cand[sel[craters]], geo.semi_axes[ci, 0], R_CtoG, camera)
        cut[craters] = _beyond_image(box[craters], camera)
        sampled = craters[~whole]
        if len(sampled):
            si = cand[sel[sampled]]
            rim = geo.centre[si, None, :] + geo.semi_axes[si, 0, None, None] * _RIM_RING[None]
            box[sampled], cut[sampled] = _boxes(rim, R_CtoG, p_CinG, camera)
    rocks = np.flatnonzero(~is_crater)
    if len(rocks):
        box[rocks], cut[rocks] = _boxes(geo.rock_extent[geo.rock_index[cand[sel[rocks]]]], R_CtoG, p_CinG, camera)
    with np.errstate(invalid="ignore"):
        box = np.clip(box, 0.0, (w_px, h_px, w_px, h_px))
        big = (box[:, 2] - box[:, 0] >= det_cfg.min_box_px) & (box[:, 3] > box[:, 1])
    return sel[big], box[big], cut[big]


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
    noisy = np.clip(
        np.concatenate([np.minimum(noisy[:, :2], noisy[:, 2:]), np.maximum(noisy[:, :2], noisy[:, 2:])], axis=1),
        0.0,
        (w_px, h_px, w_px, h_px),
    )
    partial = camera.touches_border(noisy) | cut if n else np.zeros(0, dtype=bool)
    size = (noisy[:, 2] - noisy[:, 0]) * range_m / f_px * (1.0 + det_cfg.size_noise_rel * size_noise)
    out_cls = np.where(u_confuse < det_cfg.class_confusion, (cls + class_shift) % _N_CLASSES, cls)
    columns = [noisy, out_cls, conf, range_m, size, partial, ids]
    kept = u_omit >= det_cfg.omission_rate
    if not kept.all():
        columns = [c[kept] for c in columns]
    n_fp = int(rng.poisson(det_cfg.commission_rate))
    if n_fp:
        columns = [np.concatenate([c, fp]) for c, fp in zip(columns, _false_positives(n_fp, camera, stereo, det_cfg, rng))]
    all_box, all_cls, all_conf, all_range, all_size, all_partial, all_id = columns
    order = np.lexsort((all_box[:, 1] + all_box[:, 3], all_box[:, 0] + all_box[:, 2]))
    classes = _CLASS_OBJECTS[all_cls[order]].tolist()
    boxes = zip(*all_box[order].T.tolist())  # rows as tuples of Python floats
    # Detection's fields in order: cls, bbox_px, confidence, range_m, size_m, partial, true_id;
    # each made by tuple.__new__ (NamedTuple's own __new__ is a Python function).
    return tuple(
        map(
            _new_detection,
            zip(classes, boxes, all_conf[order].tolist(), all_range[order].tolist(), all_size[order].tolist(),
                all_partial[order].tolist(), all_id[order].tolist()),
        )
    )


def _false_positives(
    n_fp: int, camera: PinholeCamera, stereo: StereoModel, det_cfg: DetectorConfig, rng: np.random.Generator
) -> list[np.ndarray]:
    """``n_fp`` false positives, as ``_detect``'s columns: box, class, confidence, range,
    size, partial flag, true id (-1)."""
    w_px, h_px, f_px = float(camera.width_px), float(camera.height_px), camera.focal_px
    fp_w = np.minimum(rng.uniform(det_cfg.min_box_px, max(det_cfg.min_box_px, _FP_MAX_WIDTH_PX), size=n_fp), w_px)
    fp_h = np.minimum(fp_w * rng.uniform(*_FP_HEIGHT_RATIO, size=n_fp), h_px)
    fp_u0 = rng.uniform(size=n_fp) * (w_px - fp_w)
    fp_v0 = rng.uniform(size=n_fp) * (h_px - fp_h)
    fp_box = np.column_stack([fp_u0, fp_v0, fp_u0 + fp_w, fp_v0 + fp_h])
    fp_cls = rng.integers(0, _N_CLASSES, size=n_fp)
    fp_range = np.exp(rng.uniform(math.log(stereo.min_range_m), math.log(stereo.max_range_m), size=n_fp))
    fp_conf = rng.uniform(*_FP_CONF_RANGE, size=n_fp)
    return [
        fp_box, fp_cls, fp_conf, fp_range, fp_w * fp_range / f_px, camera.touches_border(fp_box),
        np.full(n_fp, -1, dtype=np.int64),
    ]
