"""Optical measurement of a detected landmark, the ``LandmarkMeasurement`` of a match and
the position fix it gives (paper §3.5, eq. 6-12).

A detection's box centre (``PinholeCamera.box_centre_px``: the bisector of the edge rays,
which the box's pixel midpoint is not off the optical axis) gives the unit bearing ``v``
in C (eq. 10-11); the raw stereo range along it is converted to depth (``Z_bar = range *
v_z``), bias-corrected (eq. 2) and scaled back to a range ``r_hat = Z_hat / v_z``. The landmark then sits at
``p_LinC = r_hat * v`` in C.

Measurement covariance (eq. 7-8). The paper writes ``diag(sigma_x^2, sigma_y^2,
sigma_z^2)`` in C. Disparity noise moves the triangulated point along its ray, and the
bearing cone is perpendicular to the ray, so the covariance here is the same diagonal
taken in the ray-aligned frame: ``sigma_r^2 v v^T + sigma_lat^2 (I - v v^T)`` with
``sigma_r = sigma_Z(Z_hat) / v_z`` (eq. 4) and ``sigma_lat = r_hat tan(theta/2) / 3``
(eq. 8). On the optical axis (``v = e_z``) it is exactly the paper's matrix; off axis it
stays honest, which the paper's axis-aligned form is not at the image corners. A trained
detector's boxes scatter otherwise across the ray horizontally than vertically
(``detect.box_noise.BoxNoise``): their observations carry a vertical sigma of their own
(``StereoObservations.sigma_vertical_m``), and the lateral term becomes
``sigma_h^2 h h^T + sigma_v^2 u u^T`` on the axes across the ray (``across_axes``: ``h``
horizontal, normal to the camera's y axis, ``u = v x h``).

Position fix (eq. 6, 12). The paper's ``h`` points landmark -> vehicle; here the lever
vector points body -> landmark: ``w_B = p_CinB + R_CtoB p_LinC`` and
``p_BinG = x_p - R_BtoG w_B``, the same relation with the sign carried by ``w``. Its
covariance is the measurement covariance rotated by ``R_BtoG R_CtoB`` plus the map
covariance (eq. 7, 9); the attitude uncertainty of the estimate is left to the
estimator, which gets ``w_B`` as ``PositionFix.p_LinB_m`` for the Jacobian
``d p_BinG / d theta_G = [R_BtoG w_B]_x`` (``lever_arm_cov``: what the attitude error adds
through it). The matcher returns the parts instead of the fix (``LandmarkMeasurement``):
the map point and its covariance, the measured ``w_B`` and its covariance; an estimator
that carries the map error as states reads them as they are.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace
from functools import cached_property
from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from mlla_graph.camera import PinholeCamera
from mlla_graph.geometry import skew_batch
from mlla_graph.stereo import StereoModel
from mlla_graph.types import DetectionColumns, PositionFix

if TYPE_CHECKING:
    from mlla_graph.detect.box_noise import BoxNoise


@dataclass(frozen=True, eq=False)
class StereoObservations:
    """The detections of one frame as 3D observations in C (vectorised, n rows).

    ``valid`` is False where the stereo range is missing (NaN), not positive, not positive
    after the bias correction, or nearer than the stereo minimum range; the other fields of
    such a row are NaN. Beyond the maximum range there is no hard cut: sigma_Z grows as
    Z^2 and the gates reject far detections (paper §3.1.1).
    """

    center_px: np.ndarray  # (n, 2) box centres
    bearing_C: np.ndarray  # (n, 3) unit bearings v (eq. 10-11)
    range_m: np.ndarray  # (n,) bias-corrected range r_hat along v
    sigma_range_m: np.ndarray  # (n,) sigma of r_hat, sigma_Z / v_z (eq. 4)
    sigma_lateral_m: np.ndarray  # (n,) sigma across the ray, from the bearing cone (eq. 8); horizontally where the next is set
    p_LinC_m: np.ndarray  # (n, 3) landmark position in C
    valid: np.ndarray  # (n,) bool
    sigma_vertical_m: np.ndarray | None = None  # (n,) sigma across the ray vertically (a detector's boxes); None: sigma_lateral_m

    def __len__(self) -> int:
        return len(self.range_m)

    @cached_property
    def cov_C_m2(self) -> np.ndarray:
        """(n, 3, 3) measurement covariance in C (eq. 7-8, ray aligned)."""
        return ray_covariance(self.bearing_C, self.sigma_range_m, self.sigma_lateral_m, self.sigma_vertical_m)


def across_axes(v: np.ndarray, down: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The unit axes across unit rays v (n, 3): ``h`` horizontal (normal to the camera's y
    axis ``down``, (3,) in the frame of v; None: C's, e_y) and ``u = v x h``, each (n, 3);
    on the optical axis of C they are x and y."""
    h = np.cross(_EY if down is None else down, v)
    h /= np.linalg.norm(h, axis=1, keepdims=True)
    return h, np.cross(v, h)


def ray_covariance(v: np.ndarray, sigma_r: np.ndarray, sigma_lat: np.ndarray, sigma_vert: np.ndarray | None = None,
                   down: np.ndarray | None = None) -> np.ndarray:
    """Covariances ``sigma_r^2 v v^T + sigma_lat^2 (I - v v^T)`` (n, 3, 3) of points along
    unit rays v (n, 3), in the frame of v (eq. 7-8, ray aligned); given ``sigma_vert`` (n,),
    ``sigma_lat`` is the horizontal sigma across the ray and ``sigma_vert`` the vertical, on
    ``across_axes(v, down)``."""
    vvT = v[:, :, None] * v[:, None, :]
    if sigma_vert is None:
        return sigma_r[:, None, None] ** 2 * vvT + sigma_lat[:, None, None] ** 2 * (_I3 - vvT)
    h, u = across_axes(v, down)
    return (sigma_r[:, None, None] ** 2 * vvT + sigma_lat[:, None, None] ** 2 * (h[:, :, None] * h[:, None, :])
            + sigma_vert[:, None, None] ** 2 * (u[:, :, None] * u[:, None, :]))


def stereo_observations(
    center_px: np.ndarray, range_raw_m: np.ndarray, camera: PinholeCamera, stereo: StereoModel
) -> StereoObservations:
    """Bearings, corrected ranges and covariances of detections from their box centres
    (n, 2) [px] and raw stereo ranges (n,) [m] (eq. 2, 4, 7-11)."""
    center_px = np.asarray(center_px, dtype=float).reshape(-1, 2)
    raw_range = np.asarray(range_raw_m, dtype=float)
    v = camera.bearing_C(center_px) if len(center_px) else np.zeros((0, 3))
    vz = v[:, 2]
    depth_raw = raw_range * vz
    ok = np.isfinite(depth_raw) & (depth_raw > 0)
    depth = stereo.correct_depth(np.where(ok, depth_raw, 1.0))
    ok &= depth > 0
    rng = np.where(ok, depth / vz, np.nan)
    ok &= rng >= stereo.min_range_m
    rng[~ok] = np.nan
    return StereoObservations(
        center_px=center_px,
        bearing_C=v,
        range_m=rng,
        sigma_range_m=stereo.sigma_depth(rng * vz) / vz,
        sigma_lateral_m=stereo.sigma_lateral(rng),
        p_LinC_m=rng[:, None] * v,
        valid=ok,
    )


def detection_observations(
    cols: DetectionColumns, camera: PinholeCamera, stereo: StereoModel, boxes: BoxNoise | None
) -> tuple[StereoObservations, np.ndarray | float, tuple[np.ndarray, np.ndarray, np.ndarray | None] | None]:
    """A frame's detections (``Frame.columns``) as stereo observations, a detector's boxes
    with the noise ``boxes`` states (``with_box_noise``); the boxes' extra relative size
    variance (n,) (0 without); and the range, lateral and vertical sigmas (n,) [m] of the
    part of each observation's error that its landmark's sightings share
    (``BoxNoise.share``; None: none shared; the vertical None: the lateral on both axes),
    which the observations' sigmas include: ``ray_covariance``'s arguments."""
    obs = stereo_observations(camera.box_centre_px(cols.bbox_px), cols.range_m, camera, stereo)
    if boxes is None:
        return obs, 0.0, None
    bias, sigma_r, sigma_lat, sigma_vert, var_rel = boxes.terms(cols.cls, cols.size_m * obs.range_m / cols.range_m,
                                                         cols.confidence)
    obs = with_box_noise(obs, bias, sigma_r, sigma_lat, stereo.min_range_m, sigma_vert)
    share = boxes.share(cols.cls)
    if share is None:
        return obs, var_rel, None
    lat = np.sqrt(share[1])
    return obs, var_rel, (np.sqrt(share[0]) * obs.sigma_range_m, lat * obs.sigma_lateral_m,
                          None if obs.sigma_vertical_m is None else lat * obs.sigma_vertical_m)


def with_box_noise(
    obs: StereoObservations, range_bias_m: np.ndarray, sigma_range_m: np.ndarray, sigma_lateral_m: np.ndarray,
    min_range_m: float, sigma_vertical_m: np.ndarray | None = None,
) -> StereoObservations:
    """The observations of a detector's boxes (``detect.box_noise.BoxNoise``): each range
    less its bias ``range_bias_m`` (n,) [m], and the extra range and lateral sigmas (n,) [m]
    added in quadrature, the lateral horizontally and ``sigma_vertical_m`` (n,) vertically
    (None: the lateral on both axes); a range that falls below ``min_range_m`` is no range."""
    rng = obs.range_m - range_bias_m
    valid = obs.valid & (rng >= min_range_m)
    rng = np.where(valid, rng, np.nan)
    vertical = obs.sigma_vertical_m
    if sigma_vertical_m is not None:
        vertical = np.hypot(obs.sigma_lateral_m if vertical is None else vertical, sigma_vertical_m)
    return replace(
        obs,
        range_m=rng,
        sigma_range_m=np.hypot(obs.sigma_range_m, sigma_range_m),
        sigma_lateral_m=np.hypot(obs.sigma_lateral_m, sigma_lateral_m),
        sigma_vertical_m=vertical,
        p_LinC_m=rng[:, None] * obs.bearing_C,
        valid=valid,
    )


def landmark_in_B(camera: PinholeCamera, p_LinC_m: np.ndarray) -> np.ndarray:
    """Body -> landmark vectors in B, ``w_B = p_CinB + R_CtoB p_LinC`` (n, 3) (eq. 6, 12);
    in G they are ``w_G = w_B @ R_BtoG.T``."""
    return camera.p_CinB_m + np.asarray(p_LinC_m) @ camera.R_CtoB.T


def measurement_cov_G(camera: PinholeCamera, R_BtoG: np.ndarray, cov_C_m2: np.ndarray) -> np.ndarray:
    """Measurement covariance rotated from C to G by ``R_BtoG R_CtoB`` (n, 3, 3) (eq. 6)."""
    R_CtoG = R_BtoG @ camera.R_CtoB
    return R_CtoG @ cov_C_m2 @ R_CtoG.T


@dataclass(frozen=True, eq=False)
class LandmarkMeasurement:
    """A matched detection as a measurement of its map landmark (eq. 6-12): the landmark's
    id and map point with its covariance, and what the camera measured of it, the vector
    ``w_B`` from the body to the landmark in B with its covariance.

    The measurement covariance is held in G as the matcher formed it, rotated with the
    attitude estimate the detection was matched with (``R_BtoG``, shared by the frame's
    measurements); ``cov_LinB_m2`` is the same in B. A ``PositionFix`` is built only
    where one is wanted: ``position_fixes`` (a frame's, in one batch) or ``position_fix``.
    ``cov_shared_G_m2`` is the part of the measurement covariance that the landmark's
    other sightings share (a trained detector's systematic box error,
    ``detect.box_noise.BoxNoise.share``): an estimator that carries the landmark as a
    variable adds it to the landmark's prior with Sigma_map and takes the rest as the
    sighting's noise; a position fix carries all of it.
    """

    t_s: float
    landmark_id: int
    p_map_G_m: np.ndarray  # (3,) the map point: the landmark's position in G
    cov_map_m2: np.ndarray  # (3, 3) its covariance, Sigma_map (eq. 9)
    p_LinB_m: np.ndarray  # (3,) the measured body -> landmark vector w_B in B (eq. 6, 12)
    cov_meas_G_m2: np.ndarray  # (3, 3) the covariance of R_BtoG w_B, ``R Sigma_C R^T`` (eq. 7-8)
    R_BtoG: np.ndarray  # (3, 3) the attitude estimate it was matched with
    cov_shared_G_m2: np.ndarray | None = None  # (3, 3) the part of cov_meas_G_m2 a landmark's sightings share; None: none

    @property
    def cov_own_G_m2(self) -> np.ndarray:
        """``cov_meas_G_m2`` less the part the landmark's other sightings share (3, 3)."""
        return self.cov_meas_G_m2 if self.cov_shared_G_m2 is None else self.cov_meas_G_m2 - self.cov_shared_G_m2

    @property
    def cov_LinB_m2(self) -> np.ndarray:
        """The covariance of ``p_LinB_m`` in B, ``R_CtoB Sigma_C R_CtoB^T`` (3, 3)."""
        return self.R_BtoG.T @ self.cov_meas_G_m2 @ self.R_BtoG

    def position_fix(self) -> PositionFix:
        """The rover position this measurement alone gives (``position_fixes``)."""
        return position_fixes([self])[0]


class MeasurementArrays(NamedTuple):
    """A frame's matches as arrays, the arguments of ``landmark_measurements`` (``k`` matches,
    one attitude estimate): what an estimator that wants no objects reads."""

    t_s: float
    p_map_G_m: np.ndarray  # (k, 3) map points
    p_LinB_m: np.ndarray  # (k, 3) measured body -> landmark vectors w_B in B
    R_BtoG: np.ndarray  # (3, 3) the attitude estimate they were matched with
    cov_meas_G_m2: np.ndarray  # (k, 3, 3) measurement covariances in G
    cov_map_m2: np.ndarray  # (3, 3) Sigma_map
    landmark_ids: np.ndarray  # (k,) map ids
    cov_shared_G_m2: np.ndarray | None = None  # (k, 3, 3) the parts of cov_meas_G_m2 a landmark's sightings share

    def measurements(self) -> list[LandmarkMeasurement]:
        return landmark_measurements(*self)


def landmark_measurements(
    t_s: float,
    x_map_G: np.ndarray,
    w_B: np.ndarray,
    R_BtoG: np.ndarray,
    cov_meas_G: np.ndarray,
    cov_map: np.ndarray,
    landmark_ids: np.ndarray,
    cov_shared_G: np.ndarray | None = None,
) -> list[LandmarkMeasurement]:
    """One ``LandmarkMeasurement`` per match: map points (k, 3), body -> landmark vectors
    w_B (k, 3), their measurement covariances in G with the attitude ``R_BtoG`` (k, 3, 3)
    (``measurement_cov_G``), the map covariance (3, 3), the map ids (k,) and the parts of
    the measurement covariances a landmark's sightings share (k, 3, 3) (None: none)."""
    w_B, x_map_G = np.atleast_2d(w_B), np.atleast_2d(x_map_G)
    t_s = float(t_s)
    shared = [None] * len(w_B) if cov_shared_G is None else cov_shared_G
    return [
        LandmarkMeasurement(t_s, int(lid), x, cov_map, w, c, R_BtoG, sh)
        for lid, x, w, c, sh in zip(np.asarray(landmark_ids).tolist(), x_map_G, w_B, cov_meas_G, shared)
    ]


def position_fixes(measurements: Sequence[LandmarkMeasurement]) -> list[PositionFix]:
    """Rover positions from one frame's measurements (one attitude estimate), ``p_BinG =
    x_p - R_BtoG w_B`` (eq. 6), with covariance ``R Sigma_C R^T + Sigma_map`` (eq. 6-9; no
    attitude term), one PositionFix per measurement; ``p_LinB_m = w_B`` lets an estimator
    model the attitude dependence. The frame's fixes are one product (k, 3) @ R^T: the
    same bits whichever of them an estimator reads."""
    if not measurements:
        return []
    R = measurements[0].R_BtoG
    if any(m.R_BtoG is not R and not np.array_equal(m.R_BtoG, R) for m in measurements):
        raise ValueError("position_fixes: the measurements of one frame, matched with one attitude estimate")
    w_B = np.array([m.p_LinB_m for m in measurements])
    p = np.array([m.p_map_G_m for m in measurements]) - w_B @ R.T
    return [
        PositionFix(
            t_s=m.t_s,
            p_BinG_m=p[i],
            cov_m2=m.cov_meas_G_m2 + m.cov_map_m2,
            source="mlla",
            landmark_id=m.landmark_id,
            p_LinB_m=m.p_LinB_m,
        )
        for i, m in enumerate(measurements)
    ]


def state_cov_at_landmark(
    w_G: np.ndarray, P_pos: np.ndarray, P_att: np.ndarray | None = None, P_att_pos: np.ndarray | None = None
) -> np.ndarray:
    """Covariance of the landmark position predicted from the state (n, 3, 3): ``P_pos``
    plus the attitude error's share through the lever arms (``lever_arm_cov``). ``P_att``
    (3x3, rad^2) and the cross-covariance ``P_att_pos = E[dtheta dp^T]`` (3x3) are optional.
    """
    if P_att is None:
        return np.repeat(np.asarray(P_pos, dtype=float)[None], len(w_G), axis=0)
    return LeverArms(w_G, P_att).state_cov(P_pos, P_att_pos)


def lever_arm_cov(
    w_G: np.ndarray, P_att: np.ndarray, P_att_pos: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray | None]:
    """What the attitude error adds to the covariance of points ``p_BinG + R_BtoG w_B`` at
    lever arms ``w_G = R_BtoG w_B`` (n, 3) in G, the one model of it that the matcher and
    both estimators share (``LeverArms``).

    With the attitude error a rotation vector about the axes of G (``R = Exp(dtheta)
    R_hat``), ``d(p + R w_B) = dp - [w_G]_x dtheta``: the attitude term
    ``[w_G]_x P_att [w_G]_x^T`` (n, 3, 3) and, given ``P_att_pos = E[dtheta dp^T]``, the
    cross term ``E[(-[w_G]_x dtheta) dp^T] = -[w_G]_x P_att_pos`` (n, 3, 3), else None;
    the covariance is ``P_pos + attitude + cross + cross^T``.
    """
    arms = LeverArms(w_G, P_att)
    return arms.att, (None if P_att_pos is None else arms.cross(P_att_pos))


class LeverArms:
    """``lever_arm_cov`` of lever arms ``w_G`` (n, 3) and one attitude covariance, its
    attitude term ``att`` (n, 3, 3) formed once: the matcher's passes over a frame share it,
    with different position covariances (each row the same bits as ``lever_arm_cov`` of
    that row alone)."""

    def __init__(self, w_G: np.ndarray, P_att: np.ndarray):
        self.Wx = skew_batch(w_G)  # [w_G]_x (n, 3, 3)
        self.att = self.Wx @ P_att @ self.Wx.transpose(0, 2, 1)

    def cross(self, P_att_pos: np.ndarray) -> np.ndarray:
        """The cross term ``-[w_G]_x P_att_pos`` (n, 3, 3)."""
        return -self.Wx @ P_att_pos

    def state_cov(self, P_pos: np.ndarray, P_att_pos: np.ndarray | None = None) -> np.ndarray:
        """``state_cov_at_landmark`` of these lever arms and attitude covariance (n, 3, 3)."""
        out = self.att + P_pos
        if P_att_pos is not None:
            cross = self.cross(P_att_pos)
            out += cross + cross.transpose(0, 2, 1)
        return out


_I3 = np.eye(3)
_EY = np.array([0.0, 1.0, 0.0])  # C's y axis (down in the image)
