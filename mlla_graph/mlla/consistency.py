"""False-match suppression (paper §3.4, two-stage consistency check).

Stage 1 (here, used by the matcher): a geometric test by reprojection. A matched map
landmark is projected with a pose estimate (``camera.project`` of ``world_to_camera``)
and compared with the detection's box centre. Stage 2 (in the estimators): a chi-square
test of the innovation (EKF) or a Huber kernel (graph); ``chi_square_threshold`` and
``chi_square_test`` serve both.

The pixel gate. ``reprojection_gate_px`` (g) bounds the residual for a perfectly known
pose and map (box-centre offsets, detector error). A fixed pixel gate alone would reject
every true match of a near landmark, since 0.5 m of map error is 55 px at 5 m, so the
residual is tested as a 2-dof chi-square with covariance ``A (P + Sigma_point) A^T +
(g / k)^2 I``: ``A`` the Jacobian of the pixel w.r.t. the point in G (at the stereo
point), ``P`` the covariance of the camera position used, ``Sigma_point`` the map error
plus the attitude error mapped through the lever, ``k^2`` the 2-dof chi-square quantile.
With a negligible uncertainty the test is exactly ``|residual| <= g``.

The pose used (``frame_consistency``). Each match is checked against the position
corrected by the *other* matches of the frame (leave-one-out fusion of the prior and the
other position fixes), by reprojection and, since a pixel test is blind along the line of
sight, by its own position fix (3 dof); the worst offender is dropped and the test
repeated, so one false match cannot drag the reference. With a single match the
reference is the prior. ``refined_position`` fuses the prior with a frame's fixes for the
matcher's second pass.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
from scipy.stats import chi2

from mlla_graph.camera import PinholeCamera
from mlla_graph.geometry import skew_batch

# Variance added to the prior position covariance before inverting it [m^2] (1 um sigma),
# so that an exactly known prior position stays usable.
_MIN_PRIOR_VAR_M2 = 1e-12
_I2, _I3 = np.eye(2), np.eye(3)


@lru_cache(maxsize=64)
def chi_square_threshold(probability: float, dof: int) -> float:
    """Quantile of the chi-square distribution: the gate on a squared Mahalanobis distance."""
    return float(chi2.ppf(probability, dof))


def mahalanobis_sq(residual: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """Squared Mahalanobis distance r^T C^-1 r, batched over leading axes (..., n)."""
    r = np.asarray(residual, dtype=float)
    return np.einsum("...i,...i->...", r, np.linalg.solve(cov, r[..., None])[..., 0])


def chi_square_test(residual: np.ndarray, cov: np.ndarray, probability: float) -> np.ndarray:
    """True where r^T C^-1 r is inside the chi-square gate of probability ``probability``."""
    r = np.asarray(residual)
    return mahalanobis_sq(r, cov) <= chi_square_threshold(probability, r.shape[-1])


def pixel_jacobian_G(camera: PinholeCamera, R_BtoG: np.ndarray, p_LinC: np.ndarray) -> np.ndarray:
    """d(pixel)/d(point in G) (N, 2, 3) at points p_LinC (N, 3) in C."""
    x, y, z = np.atleast_2d(p_LinC).T
    f = camera.focal_px
    J_C = np.zeros((len(z), 2, 3))
    J_C[:, 0, 0] = f / z
    J_C[:, 0, 2] = -f * x / z**2
    J_C[:, 1, 1] = f / z
    J_C[:, 1, 2] = -f * y / z**2
    R_CtoG = R_BtoG @ camera.R_CtoB
    return J_C @ R_CtoG.T


def reprojection_test(
    camera: PinholeCamera,
    R_BtoG: np.ndarray,
    p_BinG: np.ndarray,
    cov_pos: np.ndarray,
    points_G: np.ndarray,
    cov_points: np.ndarray,
    uv_px: np.ndarray,
    p_LinC_obs: np.ndarray,
    gate_px: float,
    probability: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Stage-1 test of points (N, 3) against one pose, or one pose per point
    (``p_BinG`` (N, 3), ``cov_pos`` (N, 3, 3)).

    The pixel Jacobian is taken at the observed landmark ``p_LinC_obs`` (N, 3) (stereo
    point in C): the point where a correct match must lie, so the covariance is right
    under the hypothesis tested, and a far-off wrong landmark (near the image plane, with
    a huge Jacobian) cannot inflate its own gate.
    Returns (passed (N,), residual norm [px] (N,), squared normalised residual (N,)).
    Points behind the camera fail.
    """
    test = _ReprojectionTest(camera, R_BtoG, points_G, cov_points, uv_px, p_LinC_obs, gate_px, probability)
    return test(p_BinG, cov_pos)


class _ReprojectionTest:
    """``reprojection_test`` of fixed points and attitude, for camera positions that vary:
    the pixel Jacobians ``A`` and the position-independent part of the residual covariance,
    ``A Sigma_point A^T + (g / k)^2 I``, are formed once."""

    def __init__(self, camera, R_BtoG, points_G, cov_points, uv_px, p_LinC_obs, gate_px, probability):
        self.camera = camera
        self.R_CtoG = R_BtoG @ camera.R_CtoB
        self.points_C = (np.atleast_2d(points_G) - R_BtoG @ camera.p_CinB_m) @ self.R_CtoG  # in C for p_BinG = 0
        self.uv_px = np.atleast_2d(uv_px)
        self.k2 = chi_square_threshold(probability, 2)
        self.A = pixel_jacobian_G(camera, R_BtoG, p_LinC_obs)
        self.A_T = self.A.transpose(0, 2, 1)
        self.cov_fixed = self.A @ cov_points @ self.A_T + (gate_px**2 / self.k2) * _I2

    def __call__(self, p_BinG, cov_pos) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(passed, residual norm [px], squared normalised residual) at ``p_BinG``, ``cov_pos``."""
        res = self.camera.project(self.points_C - p_BinG @ self.R_CtoG) - self.uv_px
        C = self.A @ cov_pos @ self.A_T + self.cov_fixed
        a, b, d = C[:, 0, 0], C[:, 0, 1], C[:, 1, 1]
        x, y = res[:, 0], res[:, 1]  # NaN behind the camera
        m2 = (d * x * x - 2.0 * b * x * y + a * y * y) / (a * d - b * b)
        m2 = np.where(np.isfinite(x) & np.isfinite(y), m2, np.inf)
        return m2 <= self.k2, np.hypot(x, y), m2


def prior_information(P_prior: np.ndarray) -> np.ndarray:
    """The information matrix of a prior position, ``(P_prior + (1 um)^2 I)^-1`` (3, 3)."""
    return np.linalg.inv(P_prior + _MIN_PRIOR_VAR_M2 * _I3)


def frame_consistency(
    camera: PinholeCamera,
    R_BtoG: np.ndarray,
    p_prior: np.ndarray,
    P_prior: np.ndarray,
    fix_p: np.ndarray,
    fix_cov: np.ndarray,
    points_G: np.ndarray,
    cov_points: np.ndarray,
    uv_px: np.ndarray,
    p_LinC_obs: np.ndarray,
    gate_px: float,
    probability: float,
    info_prior: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Stage-1 test of a frame's matches, each against the leave-one-out pose.

    The reference position of match i fuses the prior (``p_prior``, ``P_prior``) with the
    position fixes (``fix_p`` (N, 3), ``fix_cov`` (N, 3, 3)) of the other still-accepted
    matches (information form; the fixes' common attitude error is neglected). Match i
    passes when both its reprojection (``reprojection_test``, 2 dof) and its own fix
    (``fix_p[i] - p_ref``, covariance ``fix_cov[i] + P_ref``, 3 dof) are inside the
    chi-square gate: the pixel test sees the bearing only, the fix test also the range, so
    a look-alike along the line of sight is caught once the other matches pin the pose.
    The worst failing match (largest squared distance over its gate) is dropped and the
    test repeated until all remaining ones pass.
    ``info_prior``: ``prior_information(P_prior)`` where the caller has it already.
    Returns (passed (N,), residual norm [px] (N,) against the last reference pose).
    """
    n = len(fix_p)
    if info_prior is None:
        info_prior = prior_information(P_prior)
    info_fix = np.linalg.inv(fix_cov)
    eta_fix = np.einsum("nij,nj->ni", info_fix, fix_p)
    eta_prior = info_prior @ p_prior
    gate_fix = chi_square_threshold(probability, 3)
    gate_px2 = chi_square_threshold(probability, 2)
    pixel_test = _ReprojectionTest(camera, R_BtoG, points_G, cov_points, uv_px, p_LinC_obs, gate_px, probability)
    active = np.ones(n, dtype=bool)
    while True:
        info_all = info_prior + info_fix.compress(active, axis=0).sum(axis=0)
        eta_all = eta_prior + eta_fix.compress(active, axis=0).sum(axis=0)
        # Leave-one-out: remove match i's own fix where it is still active.
        info_loo = info_all - np.where(active[:, None, None], info_fix, 0.0)
        eta_loo = eta_all - np.where(active[:, None], eta_fix, 0.0)
        cov_loo = np.linalg.inv(info_loo)
        p_loo = np.einsum("nij,nj->ni", cov_loo, eta_loo)
        ok_px, res_px, m2_px = pixel_test(p_loo, cov_loo)
        m2_fix = mahalanobis_sq(fix_p - p_loo, fix_cov + cov_loo)
        failing = active & ~(ok_px & (m2_fix <= gate_fix))
        if not failing.any():
            return active, res_px
        score = np.maximum(m2_px / gate_px2, m2_fix / gate_fix)
        active[int(np.argmax(np.where(failing, score, -np.inf)))] = False


def refined_position(
    fix_p: np.ndarray,
    fix_cov: np.ndarray,
    w_G: np.ndarray,
    p_BinG: np.ndarray,
    P_pos: np.ndarray,
    P_att: np.ndarray | None,
    P_att_pos: np.ndarray | None,
    info_prior: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """The position estimate fused with a frame's fixes, for the second matching pass.

    Information form over the prior (``p_BinG``, ``P_pos``) and the fixes (``fix_p``
    (k, 3), ``fix_cov`` (k, 3, 3)), ``P_f = (P^-1 + sum C_i^-1)^-1``. The fixes share the
    attitude error: fix_i - p_true = eps_i - [w_i]_x dtheta (``w_G`` (k, 3): body ->
    landmark in G; dtheta as in ``match_frame``), so to first order, with
    ``M = sum C_i^-1 [w_i]_x`` and ``dp = p_true - estimate``:
    ``cov(dp_f) = P_f + P_f (M P_att M^T + P^-1 P_att_pos^T M^T + M P_att_pos P^-1) P_f``
    and ``E[dtheta dp_f^T] = (P_att_pos P^-1 + P_att M^T) P_f``.
    ``info_prior``: ``consistency.prior_information(P_pos)`` where the caller has it.
    Returns (p_f, its covariance, its cross-covariance with the attitude or None).
    """
    if info_prior is None:
        info_prior = prior_information(P_pos)
    C_inv = np.linalg.inv(fix_cov)
    P_f = np.linalg.inv(info_prior + C_inv.sum(axis=0))
    eta = info_prior @ p_BinG + np.einsum("nij,nj->i", C_inv, fix_p)
    p_f = P_f @ eta
    if P_att is None:
        return p_f, P_f, None
    M = np.sum(C_inv @ skew_batch(w_G), axis=0)
    inner = M @ P_att @ M.T
    cross = (P_att @ M.T) @ P_f
    if P_att_pos is not None:
        inner = inner + info_prior @ P_att_pos.T @ M.T + M @ P_att_pos @ info_prior
        cross = (P_att_pos @ info_prior + P_att @ M.T) @ P_f
    cov = P_f + P_f @ inner @ P_f
    return p_f, 0.5 * (cov + cov.T), cross
