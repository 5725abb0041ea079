"""Factors and noise models of the graph, and the frame conversions they need (pure functions).

Pose convention: a ``Pose3`` holds ``(R_BtoG, p_BinG)``; its tangent is ``(omega, v)`` with
perturbation on the right, ``T Exp(xi) = (R Exp(omega), p + R v)``, so both halves of a
pose covariance are in the body frame. Estimators report in G:
``dtheta_G = R dtheta_B`` (``R Exp(dtheta_B) = Exp(R dtheta_B) R``) and ``dp_G = R v``.

MLLA fixes (paper §3.5-3.6.1). A fix attached to keyframe k says that the matched map
landmark ``m`` sits at ``lever_B`` from the body in keyframe k's frame: the residual of one
fix is ``e = p_k + R_k lever_B - m`` with the fix covariance (measurement + map error;
the attitude dependence is in the model, not in the covariance).

* ``absolute`` mode: the sightings of one landmark from one keyframe fused (``fuse_levers``;
  their map error is one and the same), then either (``absolute_form = "landmarks"``,
  default) a ``BearingRangeFactor3D`` from the pose to the landmark as a variable ``L(id)``
  whose prior is its map position with Sigma_map, so that a landmark's map error is
  shared by all its sightings as it is in the data; or (``"fixes"``) one ``GPSFactorArm``
  (GTSAM's C++ factor whose error is exactly ``p + R l - m``) on the fixed map point with
  covariance measurement + Sigma_map. Both under a Huber kernel, both C++ factors.
* ``relative`` form (eq. 14-15): the fixes of one keyframe are fused into one residual
  ``e_bar = S sum_a W_a e_a`` (``W_a`` = inverse covariance, ``S = (sum W_a)^-1``), and
  consecutive fixed keyframes i, j get ``r_ij = e_bar_j - e_bar_i`` =
  ``(c_j - c_i) - (p_j - p_i)`` with c the graph's positions (plus lever arms) and p the
  fixes, under a Huber kernel. Its covariance comes from the two fixes; map errors of the
  same landmark seen on both sides (or twice on one side) are correlated and handled
  exactly: they cancel in the difference. One ``CustomFactor`` per fixed keyframe (not
  per fix) keeps the Python callbacks few.

Visual odometry: a ``BetweenFactorPose3`` between its keyframes, or, with the VO
calibration on, ``calibrated_vo_factor``: the same error with the predicted translation
``A R_i^T (p_j - p_i)``, ``A = (1 + s) R_z(psi)`` (the EKF's odometer scale error s and
heading bias psi, ``ekf.updates.vo_model``), from the ``Vector2`` variable ``C(j) = (s, psi)``
of the measurement's last keyframe j; the C(k) form a random-walk chain, as the IMU biases.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import gtsam
import numpy as np

from mlla_graph.estimators.state_sources import Observation
from mlla_graph.geometry import skew
from mlla_graph.mlla.measurement import lever_arm_cov

# ---------------------------------------------------------------- noise models


def symmetric(cov: np.ndarray) -> np.ndarray:
    cov = np.asarray(cov, dtype=float)
    return 0.5 * (cov + cov.T)


def gaussian(cov: np.ndarray) -> gtsam.noiseModel.Base:
    """Full-covariance Gaussian noise model."""
    return gtsam.noiseModel.Gaussian.Covariance(symmetric(cov))


def robust(cov: np.ndarray, huber_k: float | None) -> gtsam.noiseModel.Base:
    """Gaussian under a Huber kernel with threshold ``huber_k`` on the whitened residual
    (eq. 15); None: the plain Gaussian."""
    if huber_k is None:
        return gaussian(cov)
    return gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Huber.Create(huber_k), gaussian(cov))


def calibrated_vo_residual(
    R_meas: np.ndarray, p_meas: np.ndarray, pose_i: gtsam.Pose3, pose_j: gtsam.Pose3, calib: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Error of a VO measurement (R_meas, p_meas) = (R_B1toB0, p_B1inB0) between poses i and j
    under the calibration ``calib = (s, psi)``, in the tangent order of ``BetweenFactorPose3``
    (to first order its error): ``[Log(R_meas^T R_i^T R_j), R_meas^T (A R_i^T (p_j - p_i) - p_meas)]``;
    with its Jacobians w.r.t. the tangents of pose i, pose j (6x6 each) and calib (6x2)."""
    R_i, R_j = pose_i.rotation().matrix(), pose_j.rotation().matrix()
    s, psi = float(calib[0]), float(calib[1])
    c, n = np.cos(psi), np.sin(psi)
    Rz = np.array([[c, -n, 0.0], [n, c, 0.0], [0.0, 0.0, 1.0]])
    A = (1.0 + s) * Rz
    u = R_i.T @ (pose_j.translation() - pose_i.translation())
    e_r = gtsam.Rot3.Logmap(gtsam.Rot3(R_meas.T @ R_i.T @ R_j))
    Au = A @ u
    e_t = R_meas.T @ (Au - p_meas)
    Jl = gtsam.Rot3.LogmapDerivative(e_r)  # d Log(R Exp(d)) / dd at R = Exp(e_r)
    H_i, H_j, H_c = np.zeros((6, 6)), np.zeros((6, 6)), np.zeros((6, 2))
    H_i[:3, :3] = -Jl @ R_j.T @ R_i
    H_j[:3, :3] = Jl
    H_i[3:, :3] = R_meas.T @ A @ skew(u)  # R_i^T -> Exp(-dtheta) R_i^T
    H_i[3:, 3:] = -R_meas.T @ A
    H_j[3:, 3:] = R_meas.T @ A @ R_i.T @ R_j
    H_c[3:, 0] = R_meas.T @ Rz @ u
    H_c[3:, 1] = R_meas.T @ np.array([-Au[1], Au[0], 0.0])  # [e_z]x A u
    return np.concatenate([e_r, e_t]), H_i, H_j, H_c


def calibrated_vo_factor(
    R_meas: np.ndarray, p_meas: np.ndarray, cov: np.ndarray, key_i: int, key_j: int, key_c: int
) -> gtsam.CustomFactor:
    """VO factor between poses ``key_i``, ``key_j`` with the calibration ``key_c`` (module doc)."""
    R_meas, p_meas = np.asarray(R_meas, dtype=float), np.asarray(p_meas, dtype=float)

    def error(this: gtsam.CustomFactor, values: gtsam.Values, H) -> np.ndarray:
        keys = this.keys()
        e, H_i, H_j, H_c = calibrated_vo_residual(
            R_meas, p_meas, values.atPose3(keys[0]), values.atPose3(keys[1]), values.atVector(keys[2])
        )
        if H is not None:
            H[0], H[1], H[2] = H_i, H_j, H_c
        return e

    return gtsam.CustomFactor(gaussian(cov), [key_i, key_j, key_c], error)


def state_factor(
    observe: Callable[[np.ndarray, np.ndarray, np.ndarray], Observation], cov: np.ndarray, huber_k: float | None,
    key_x: int, key_v: int,
) -> gtsam.CustomFactor:
    """A state source's sample on one keyframe's pose and velocity: ``e = h(x) - z = -r``
    of ``observe(R, p, v)`` (``state_sources.base``), its G-frame Jacobian carried into the
    Pose3 tangent (rotation and translation in B: dtheta_G = R dtheta_B, dp_G = R dp_B)."""

    def error(this: gtsam.CustomFactor, values: gtsam.Values, H) -> np.ndarray:
        keys = this.keys()
        pose = values.atPose3(keys[0])
        R = pose.rotation().matrix()
        obs = observe(R, pose.translation(), values.atVector(keys[1]))
        if H is not None:
            H[0] = np.hstack([obs.J[:, :3] @ R, obs.J[:, 3:6] @ R])
            H[1] = obs.J[:, 6:9]
        return -obs.r

    return gtsam.CustomFactor(robust(cov, huber_k), [key_x, key_v], error)


# ---------------------------------------------------------------- frames


def nav_cov_to_G(R_BtoG: np.ndarray, cov_xv: np.ndarray) -> np.ndarray:
    """The 9x9 covariance of (dtheta_G, dp_G, dv_G) from a keyframe's joint covariance of
    its Pose3 tangent (rotation and translation in B) and its velocity (in G)."""
    R = np.asarray(R_BtoG, dtype=float)
    Tg = np.zeros((9, 9))
    Tg[:3, :3], Tg[3:6, 3:6], Tg[6:, 6:] = R, R, np.eye(3)
    return Tg @ cov_xv @ Tg.T


def pose_cov_body(R_BtoG: np.ndarray, cov_att_G: np.ndarray, cov_pos_G: np.ndarray) -> np.ndarray:
    """6x6 Pose3 tangent covariance (body frame, rotation first) from G-frame attitude
    (rotation vector about G axes) and position covariances."""
    R = np.asarray(R_BtoG, dtype=float)
    out = np.zeros((6, 6))
    out[:3, :3] = R.T @ cov_att_G @ R
    out[3:, 3:] = R.T @ cov_pos_G @ R
    return out


def pose_cov_to_G(R_BtoG: np.ndarray, cov6: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(P_att, P_pos, P_att_pos = E[dtheta_G dp_G^T]) in G from a Pose3 tangent covariance."""
    R = np.asarray(R_BtoG, dtype=float)
    c = np.asarray(cov6, dtype=float)
    return R @ c[:3, :3] @ R.T, R @ c[3:, 3:] @ R.T, R @ c[:3, 3:] @ R.T


# ---------------------------------------------------------------- IMU


def imu_params(
    gravity_G: np.ndarray,
    accel_noise_density: float,
    gyro_noise_density: float,
    accel_bias_random_walk: float,
    gyro_bias_random_walk: float,
    integration_sigma: float,
) -> gtsam.PreintegrationCombinedParams:
    """Preintegration parameters: continuous-time densities squared (GTSAM's convention)."""
    p = gtsam.PreintegrationCombinedParams(np.asarray(gravity_G, dtype=float))
    i3 = np.eye(3)
    p.setAccelerometerCovariance(accel_noise_density**2 * i3)
    p.setGyroscopeCovariance(gyro_noise_density**2 * i3)
    p.setBiasAccCovariance(accel_bias_random_walk**2 * i3)
    p.setBiasOmegaCovariance(gyro_bias_random_walk**2 * i3)
    p.setIntegrationCovariance(integration_sigma**2 * i3)
    return p


def _rotate(phi: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Exp(phi) v row by row (Rodrigues), phi and v (n, 3)."""
    th = np.linalg.norm(phi, axis=1)
    small = th < 1e-6
    th_s = np.where(small, 1.0, th)
    s1 = np.where(small, 1.0 - th**2 / 6.0, np.sin(th_s) / th_s)
    s2 = np.where(small, 0.5 - th**2 / 24.0, (1.0 - np.cos(th_s)) / th_s**2)
    pxv = np.cross(phi, v)
    return v + s1[:, None] * pxv + s2[:, None] * np.cross(phi, pxv)


def second_order_inputs(
    t_s: np.ndarray, accel: np.ndarray, gyro: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Constant inputs per step that make GTSAM's preintegration match the strapdown scheme.

    GTSAM holds (a, w) constant over a step and applies ``a`` in the body frame at the
    step's start. Fed instead: the rate whose exponential is the two-sample attitude
    increment, ``w = phi / dt`` with ``phi = (w_k + w_k+1) dt / 2 + (w_k x w_k+1) dt^2 / 12``
    (midpoint + coning, ``strapdown.attitude_increment``), and the trapezoid of the
    specific force in the start frame, ``a = (a_k + Exp(phi) a_k+1) / 2``, which applies
    each sample at its own attitude. The velocity increment is then the strapdown's
    trapezoid, second order (measured on the noise-free paper traverse: 5 mm after
    244 s of pure dead reckoning, as ``strapdown.dead_reckon``; the plain midpoint
    gives ~5 cm, GTSAM's one-sample Euler more). The bias estimate GTSAM subtracts
    from ``a`` is then off by ``(Exp(phi) - I) b / 2``, ~1e-6 of ``b``.
    Returns (a (n-1, 3), w (n-1, 3), dt (n-1,)).
    """
    dt = np.diff(t_s)
    phi = 0.5 * (gyro[:-1] + gyro[1:]) * dt[:, None] + np.cross(gyro[:-1], gyro[1:]) * (dt * dt / 12.0)[:, None]
    a = 0.5 * (accel[:-1] + _rotate(phi, accel[1:]))
    return a, phi / dt[:, None], dt


# ---------------------------------------------------------------- MLLA fixes


def absolute_position_factor(
    key: int, p_map_G: np.ndarray, lever_B: np.ndarray, cov: np.ndarray, huber_k: float | None
) -> gtsam.NonlinearFactor:
    """``e = p + R lever_B - p_map`` on one pose (GTSAM's GPSFactorArm) under a Huber kernel."""
    return gtsam.GPSFactorArm(
        key, np.asarray(p_map_G, dtype=float), np.asarray(lever_B, dtype=float), robust(cov, huber_k)
    )


def fuse_levers(lever_B: np.ndarray, cov_B: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Sightings of one landmark from one keyframe fused: the information-weighted mean of
    the lever arms (m, 3) and its covariance, from their measurement covariances (m, 3, 3),
    all in the keyframe's body frame."""
    if len(lever_B) == 1:
        return lever_B[0], cov_B[0]
    W = np.linalg.inv(cov_B)
    S = np.linalg.inv(W.sum(axis=0))
    return S @ np.einsum("aij,aj->i", W, lever_B), symmetric(S)


def bearing_range_cov(lever_B: np.ndarray, cov_B: np.ndarray) -> np.ndarray:
    """Covariance of a landmark's (bearing tangent, range) seen at ``lever_B`` with cov_B:
    ``J cov_B J^T``, ``J = [basis^T / r; u^T]`` (GTSAM's ``Unit3`` basis at the bearing u;
    the Jacobian of BearingRangeFactor3D w.r.t. the point at the identity pose)."""
    lever_B = np.asarray(lever_B, dtype=float)[None]
    return bearing_range_covs(lever_B, np.asarray(cov_B, dtype=float)[None], [gtsam.Unit3(lever_B[0])])[0]


def bearing_range_covs(lever_B: np.ndarray, cov_B: np.ndarray, bearings: list[gtsam.Unit3]) -> np.ndarray:
    """``bearing_range_cov`` of m sightings at once: levers (m, 3), covariances (m, 3, 3)
    and their bearings ``gtsam.Unit3(lever_B[i])``; (m, 3, 3), the same bits per sighting."""
    r = np.linalg.norm(lever_B, axis=1)[:, None, None]
    J = np.empty((len(lever_B), 3, 3))
    J[:, :2, :] = np.array([u.basis() for u in bearings]).reshape(-1, 3, 2).transpose(0, 2, 1) / r
    J[:, 2, :] = lever_B / r[:, 0]
    cov = J @ cov_B @ J.transpose(0, 2, 1)
    return 0.5 * (cov + cov.transpose(0, 2, 1))


def landmark_factor(
    pose_key: int, landmark_key: int, lever_B: np.ndarray, cov_B: np.ndarray, huber_k: float | None
) -> gtsam.NonlinearFactor:
    """Landmark ``L`` measured at ``lever_B`` from the body (``p + R lever_B = L``), as GTSAM's
    BearingRangeFactor3D with the measurement covariance cov_B (body frame) mapped to
    (bearing, range), under a Huber kernel."""
    lever = np.asarray(lever_B, dtype=float)[None]
    return landmark_factors([pose_key], [landmark_key], lever, np.asarray(cov_B, dtype=float)[None], [huber_k])[0]


def landmark_factors(
    pose_keys: list[int], landmark_keys: list[int], lever_B: np.ndarray, cov_B: np.ndarray, huber_k: list[float | None]
) -> list[gtsam.NonlinearFactor]:
    """``landmark_factor`` of m sightings (levers (m, 3), covariances (m, 3, 3)), their
    (bearing, range) covariances formed at once."""
    bearings = [gtsam.Unit3(v) for v in lever_B]
    ranges = np.linalg.norm(lever_B, axis=1).tolist()
    covs = bearing_range_covs(lever_B, cov_B, bearings)
    return [
        gtsam.BearingRangeFactor3D(i, j, u, r, robust(c, h))
        for i, j, u, r, c, h in zip(pose_keys, landmark_keys, bearings, ranges, covs, huber_k)
    ]


_GENERATORS = np.array([skew(e) for e in np.eye(3)])  # [e_m]x, m = 0, 1, 2


@dataclass(frozen=True, eq=False)
class FusedFixes:
    """The fixes attached to one keyframe, fused into one residual (see module doc).

    ``SW`` (m, 3, 3) are the fusion weights ``S W_a``; ``lever_B`` (m, 3) the lever arms in
    the keyframe's body frame; ``m_bar`` (3,) the fused map point ``S sum W_a m_a``;
    ``cov`` (3, 3) the covariance of the fused residual; ``landmark_ids`` (m,) (-1:
    external fix, never correlated).
    """

    k: int
    SW: np.ndarray
    lever_B: np.ndarray
    m_bar: np.ndarray
    cov: np.ndarray
    landmark_ids: np.ndarray
    M: np.ndarray  # (3, 9): sum_a S W_a R l_a = M vec(R), precomputed by fuse_fixes

    def residual(self, R_BtoG: np.ndarray, p_BinG: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``e_bar`` and its Jacobians w.r.t. the Pose3 tangent (rotation 3x3, translation 3x3).

        The lever-arm term is linear in the entries of R, ``M vec(R)``, so the cost does not
        grow with the number of fixes; ``d R / d omega_m = R [e_m]x`` gives the rotation block.
        """
        e = p_BinG + self.M @ R_BtoG.ravel() - self.m_bar
        J_rot = self.M @ (R_BtoG @ _GENERATORS).transpose(1, 2, 0).reshape(9, 3)
        return e, J_rot, R_BtoG


def _shared_map_cov(
    SW_a: np.ndarray, ids_a: np.ndarray, SW_b: np.ndarray, ids_b: np.ndarray, cov_map: np.ndarray, same_side: bool
) -> np.ndarray:
    """sum over pairs (a, b) of one landmark (a != b on one side) of (S W_a) Sigma_map (S W_b)^T:
    per landmark seen on both sides, (sum_a S W_a) Sigma_map (sum_b S W_b)^T, less the a == b
    terms on one side."""
    out = np.zeros((3, 3))
    common = np.intersect1d(ids_a[ids_a >= 0], ids_b)
    if len(common):  # the landmarks' terms at once, summed in landmark order
        terms = _sums_by_id(SW_a, ids_a, common) @ cov_map @ _sums_by_id(SW_b, ids_b, common).transpose(0, 2, 1)
        out += terms.sum(axis=0)
    if same_side:
        own = SW_a[ids_a >= 0]
        out -= np.einsum("aij,jk,alk->il", own, cov_map, own)
    return out


def _sums_by_id(SW: np.ndarray, ids: np.ndarray, common: np.ndarray) -> np.ndarray:
    """Per id of ``common`` (sorted), the sum of the weights (m, 3, 3) of that id, added in
    their order (np.add.at: the bits of ``SW[ids == lid].sum(axis=0)``) (len(common), 3, 3)."""
    pos = np.searchsorted(common, ids)
    pos[pos == len(common)] = 0
    hit = common[pos] == ids
    out = np.zeros((len(common), 3, 3))
    np.add.at(out, pos[hit], SW[hit])
    return out


def fuse_fixes(
    k: int,
    p_map_G: np.ndarray,
    lever_B: np.ndarray,
    cov: np.ndarray,
    landmark_ids: np.ndarray,
    cov_map: np.ndarray | None,
) -> FusedFixes:
    """Fuse m fixes of keyframe k (arrays (m, 3), (m, 3), (m, 3, 3), (m,)).

    ``cov_map`` is the map error part of each MLLA fix's covariance; fixes of the same
    landmark share it (None: treat every fix as independent).
    """
    p_map_G = np.asarray(p_map_G, dtype=float).reshape(-1, 3)
    lever_B = np.asarray(lever_B, dtype=float).reshape(-1, 3)
    cov = np.asarray(cov, dtype=float).reshape(-1, 3, 3)
    ids = np.asarray(landmark_ids, dtype=np.int64).reshape(-1)
    W = np.linalg.inv(cov)
    S = np.linalg.inv(W.sum(axis=0))
    SW = S @ W
    m_bar = np.einsum("aij,aj->i", SW, p_map_G)
    fused_cov = S.copy()
    if cov_map is not None and len(ids) > 1:
        fused_cov += _shared_map_cov(SW, ids, SW, ids, cov_map, same_side=True)
    M = np.einsum("api,aj->pij", SW, lever_B).reshape(3, 9)
    return FusedFixes(k=k, SW=SW, lever_B=lever_B, m_bar=m_bar, cov=symmetric(fused_cov), landmark_ids=ids, M=M)


def relative_pair_covariance(i: FusedFixes, j: FusedFixes, cov_map: np.ndarray | None) -> np.ndarray:
    """Covariance of ``r_ij = e_bar_j - e_bar_i``: the two fixes' covariances less the map
    error the two sides share (the same landmark seen from both keyframes)."""
    cov = i.cov + j.cov
    if cov_map is not None:
        C = _shared_map_cov(j.SW, j.landmark_ids, i.SW, i.landmark_ids, cov_map, same_side=False)
        cov = cov - C - C.T
    return _floor_eigenvalues(symmetric(cov))


def _floor_eigenvalues(cov: np.ndarray, floor_m2: float = 1e-6) -> np.ndarray:
    """Keep a covariance positive definite (fix covariances that do not hold the whole map
    error would otherwise make the difference indefinite): eigenvalues floored at 1 mm^2."""
    w, V = np.linalg.eigh(cov)
    if w.min() >= floor_m2:
        return cov
    return symmetric((V * np.maximum(w, floor_m2)) @ V.T)


def relative_residual(
    i: FusedFixes, j: FusedFixes, pose_i: gtsam.Pose3, pose_j: gtsam.Pose3
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``r_ij`` (eq. 14) and its 3x6 Jacobians w.r.t. the tangents of pose i and pose j."""
    e_i, Jr_i, Jt_i = i.residual(pose_i.rotation().matrix(), pose_i.translation())
    e_j, Jr_j, Jt_j = j.residual(pose_j.rotation().matrix(), pose_j.translation())
    return e_j - e_i, -np.hstack([Jr_i, Jt_i]), np.hstack([Jr_j, Jt_j])


def relative_translation_factor(
    key_i: int, key_j: int, i: FusedFixes, j: FusedFixes, cov_map: np.ndarray | None, huber_k: float
) -> gtsam.CustomFactor:
    """The relative-translation factor between two fixed keyframes under a Huber kernel (eq. 14-15)."""
    if key_i == key_j:
        raise ValueError("a relative-translation factor needs two different keyframes")

    def error(this: gtsam.CustomFactor, values: gtsam.Values, H) -> np.ndarray:
        keys = this.keys()
        r, Hi, Hj = relative_residual(i, j, values.atPose3(keys[0]), values.atPose3(keys[1]))
        if H is not None:
            H[0] = Hi
            H[1] = Hj
        return r

    return gtsam.CustomFactor(robust(relative_pair_covariance(i, j, cov_map), huber_k), [key_i, key_j], error)


def fix_innovation_covs(
    cov_fix: np.ndarray, w_G: np.ndarray, P_pos: np.ndarray, P_att: np.ndarray, P_att_pos: np.ndarray
) -> np.ndarray:
    """Covariances (m, 3, 3) of ``p_fix - p_hat`` for fixes with levers ``w_G`` (m, 3) in G:
    each fix's own covariance plus the state's at its landmark, ``dp - [w]x dtheta``
    (``mlla.measurement.lever_arm_cov``)."""
    att, cross = lever_arm_cov(w_G, P_att, P_att_pos)
    if cross is None:  # lever_arm_cov gives the cross term whenever P_att_pos is given
        raise ValueError("fix_innovation_covs needs the attitude-position cross-covariance P_att_pos")
    S = cov_fix + P_pos + att + cross + cross.transpose(0, 2, 1)
    return 0.5 * (S + S.transpose(0, 2, 1))
