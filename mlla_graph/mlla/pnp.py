"""Pose fix from the matched landmarks of one frame by perspective-n-point (paper §3.5:
six or more matches; maximum-likelihood PnP after Urban et al. 2016).

Initialisation: OpenCV's SQPnP (global, also for near-planar ground points) and the
prior pose. Refinement: Gauss-Newton on the pixel residuals of the box centres, each
weighted by ``W_i = (sigma_px^2 I + A_i Sigma_i A_i^T)^-1`` where ``A_i`` is the pixel
Jacobian w.r.t. the landmark position in G and ``Sigma_i`` the map covariance (eq. 9):
the map error is propagated to the image to first order, as an independent error per
landmark (a common registration bias is not modelled). ``sigma_px`` is the pixel sigma
of the bearing cone (eq. 8), ``f tan(theta / 2) / 3``.

Covariance: the inverse of the Gauss-Newton information ``sum J_i^T W_i J_i`` at the
solution. Pose parameters, also of the 6x6 covariance: ``[dtheta_G, dp_BinG]`` with
``R_BtoG = Exp(dtheta_G) R_hat`` (rotation vector about the axes of G, rad) and
``p_BinG = p_hat + dp_BinG`` (m). (GTSAM's Pose3 tangent is ``[R^T dtheta_G, R^T dp]``.)

The fix is dropped when the weighted residual fails the chi-square test with ``2n - 6``
dof, so a set of matches that no single pose explains gives no pose fix.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from mlla_graph.camera import PinholeCamera
from mlla_graph.geometry import skew_batch
from mlla_graph.mlla.consistency import chi_square_threshold

_MAX_ITERATIONS = 20
_STEP_TOL = 1e-9  # converged when the step norm (rad, m) is below this,
_COST_TOL = 1e-8  # or the predicted cost decrease below this times (1 + cost)


@dataclass(frozen=True, eq=False)
class PoseFix:
    """A full body pose in G from PnP, usable as the pose update of eq. 16."""

    t_s: float
    R_BtoG: np.ndarray  # (3, 3)
    p_BinG_m: np.ndarray  # (3,)
    cov: np.ndarray  # (6, 6) over [dtheta_G (rad), dp_BinG (m)]
    landmark_ids: np.ndarray  # (n,) int64
    chi2: float  # weighted squared residual at the solution, 2n - 6 dof
    rms_px: float


@dataclass(frozen=True)
class _Solution:
    R_BtoG: np.ndarray
    p_BinG: np.ndarray
    info: np.ndarray
    chi2: float
    rms_px: float


def _residuals(camera, R, p, points_G, uv_px, cov_points, sigma_px):
    """Pixel residuals (n, 2), Jacobians (n, 2, 6) and the lower Cholesky factors L of the
    pixel covariances ``L L^T = W^-1`` as their entries (l00, l10, l11), (n,) each; None
    if a point is behind C.

    The pixel Jacobian w.r.t. the point in G is ``A = (f / z) (R_CtoG^T[:2] - [x/z, y/z]
    R_CtoG^T[2])`` (as ``consistency.pixel_jacobian_G``)."""
    R_GtoC = (R @ camera.R_CtoB).T
    d = points_G - p  # body -> point in G
    p_LinC = (d - R @ camera.p_CinB_m) @ R_GtoC.T
    z = p_LinC[:, 2]
    if not z.min() > 1e-6:
        return None
    inv_z = 1.0 / z
    xy_z = p_LinC[:, :2] * inv_z[:, None]
    r = camera.focal_px * xy_z + (camera.cx_px, camera.cy_px) - uv_px
    A = (camera.focal_px * inv_z)[:, None, None] * (R_GtoC[:2] - xy_z[:, :, None] * R_GtoC[2])
    J = np.empty((len(d), 2, 6))
    np.matmul(A, skew_batch(d), out=J[:, :, :3])
    np.negative(A, out=J[:, :, 3:])
    C = A @ cov_points @ A.transpose(0, 2, 1)  # + sigma_px^2 I: positive definite
    l00 = np.sqrt(C[:, 0, 0] + sigma_px**2)
    l10 = C[:, 1, 0] / l00
    return r, J, (l00, l10, np.sqrt(C[:, 1, 1] + sigma_px**2 - l10 * l10))


def _forward(L, x: np.ndarray) -> np.ndarray:
    """``L^-1 x`` stacked over the points, for the factors ``L = (l00, l10, l11)`` of
    ``_residuals`` and x (n, 2, k): (2n, k)."""
    l00, l10, l11 = (v[:, None] for v in L)
    out = np.empty_like(x)
    out[:, 0] = x[:, 0] / l00
    out[:, 1] = (x[:, 1] - l10 * out[:, 0]) / l11
    return out.reshape(-1, x.shape[2])


def _whitened(L, r: np.ndarray) -> np.ndarray:
    """``L^-1 r`` (2n,): the weighted cost is ``|L^-1 r|^2``."""
    return _forward(L, r[:, :, None])[:, -1]


def _whitened_jacobian(L, r: np.ndarray, J: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``L^-1 r`` (2n,) and ``L^-1 J`` (2n, 6): the Gauss-Newton information is ``(L^-1 J)^T L^-1 J``."""
    out = _forward(L, np.concatenate([J, r[:, :, None]], axis=2))
    return out[:, -1], out[:, :-1]


def _refine(camera, R, p, points_G, uv_px, cov_points, sigma_px) -> _Solution | None:
    """Gauss-Newton with step halving from (R, p), the weights held at the linearisation
    point within an iteration (iteratively reweighted); stops when the model decrease of
    the weighted cost falls below ``_COST_TOL`` (relative) or the step below ``_STEP_TOL``."""
    out = _residuals(camera, R, p, points_G, uv_px, cov_points, sigma_px)
    if out is None:
        return None
    r, J, L = out
    e, Je = _whitened_jacobian(L, r, J)
    H = Je.T @ Je
    for _ in range(_MAX_ITERATIONS):
        cost = float(e @ e)
        g = Je.T @ e
        try:
            step = -np.linalg.solve(H, g)
        except np.linalg.LinAlgError:
            return None
        if -g @ step < _COST_TOL * (1.0 + cost) or math.sqrt(step @ step) < _STEP_TOL:
            break
        for _ in range(8):
            R_new, p_new = cv2.Rodrigues(step[:3])[0] @ R, p + step[3:]
            out_new = _residuals(camera, R_new, p_new, points_G, uv_px, cov_points, sigma_px)
            if out_new is not None:
                e_new = _whitened(L, out_new[0])
                if float(e_new @ e_new) <= cost:
                    break
            step *= 0.5
        else:
            break  # no descent: (R, p) is the minimum to numerical precision
        R, p, (r, J, L) = R_new, p_new, out_new
        e, Je = _whitened_jacobian(L, r, J)
        H = Je.T @ Je
    return _Solution(R_BtoG=R, p_BinG=p, info=H, chi2=float(e @ e), rms_px=math.sqrt(float(np.vdot(r, r)) / len(r)))


def _sqpnp_body_pose(camera: PinholeCamera, points_G, uv_px) -> tuple[np.ndarray, np.ndarray] | None:
    """OpenCV SQPnP camera pose as a body pose (R_BtoG, p_BinG); None when it fails."""
    try:
        ok, rvec, tvec = cv2.solvePnP(points_G, uv_px, camera.K, None, flags=cv2.SOLVEPNP_SQPNP)
    except cv2.error:  # degenerate point sets (e.g. all collinear)
        return None
    if not ok:
        return None
    R_GtoC = cv2.Rodrigues(rvec)[0]
    R_CtoG = R_GtoC.T
    p_CinG = -R_CtoG @ tvec.ravel()
    R_BtoG = R_CtoG @ camera.R_CtoB.T
    return R_BtoG, p_CinG - R_BtoG @ camera.p_CinB_m


def solve_pose_pnp(
    t_s: float,
    camera: PinholeCamera,
    points_G: np.ndarray,
    uv_px: np.ndarray,
    landmark_ids: np.ndarray,
    cov_points: np.ndarray,
    sigma_px: float,
    R_BtoG_prior: np.ndarray,
    p_BinG_prior: np.ndarray,
    probability: float,
) -> PoseFix | None:
    """Maximum-likelihood PnP body pose from n >= 4 map points (n, 3) and box centres (n, 2).

    ``cov_points`` is the map covariance (3x3) or one per point (n, 3, 3). Returns None when
    no solution converges in front of the camera, the information is singular, or the
    chi-square test of the residuals fails at ``probability``.
    """
    points_G = np.ascontiguousarray(points_G, dtype=np.float64)
    uv_px = np.ascontiguousarray(uv_px, dtype=np.float64)
    n = len(points_G)
    if points_G.shape != (n, 3) or uv_px.shape != (n, 2) or n < 4:
        raise ValueError(f"PnP needs n >= 4 points (n, 3) and pixels (n, 2), got {points_G.shape}, {uv_px.shape}")
    cov_points = np.asarray(cov_points, dtype=float)  # (3, 3) broadcasts against the points
    gate = chi_square_threshold(probability, 2 * n - 6)
    best = None
    # SQPnP first; the prior pose only when SQPnP's refined solution fails the test.
    for init in (lambda: _sqpnp_body_pose(camera, points_G, uv_px), lambda: (R_BtoG_prior, p_BinG_prior)):
        pose = init()
        sol = None if pose is None else _refine(camera, *pose, points_G, uv_px, cov_points, sigma_px)
        if sol is not None and (best is None or sol.chi2 < best.chi2):
            best = sol
        if best is not None and best.chi2 <= gate:
            break
    if best is None or best.chi2 > gate:
        return None
    # The information is symmetric positive semi-definite: its condition number is the
    # ratio of its extreme eigenvalues, and its inverse the covariance.
    eigval, eigvec = np.linalg.eigh(best.info)
    if not eigval[0] * 1e12 >= eigval[-1]:
        return None
    cov = (eigvec / eigval) @ eigvec.T
    return PoseFix(
        t_s=float(t_s),
        R_BtoG=best.R_BtoG,
        p_BinG_m=best.p_BinG,
        cov=0.5 * (cov + cov.T),
        landmark_ids=np.asarray(landmark_ids, dtype=np.int64),
        chi2=best.chi2,
        rms_px=best.rms_px,
    )
