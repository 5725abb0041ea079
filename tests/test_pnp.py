"""PnP pose fix (paper §3.5): exactness, Jacobian, covariance honesty, outliers."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.stats import chi2

from mlla_graph.camera import PinholeCamera
from mlla_graph.config import Config
from mlla_graph.eval.matching import match_from_truth
from mlla_graph.geometry import exp_so3, log_so3
from mlla_graph.world.orbital_map import map_covariance
from mlla_graph.mlla.pnp import _residuals, solve_pose_pnp
from tests.test_matcher import synthetic_scenario

CFG = Config()
CAM = PinholeCamera.from_config(CFG.camera)
COV_MAP = map_covariance(CFG.orbital_map)
SIGMA_PX = CAM.focal_px * math.tan(math.radians(0.5)) / 3.0


def _pose(rng):
    R = exp_so3(np.r_[rng.normal(0, 0.02, 2), rng.uniform(-np.pi, np.pi)])
    return R, np.r_[rng.normal(0, 50, 2), 0.9]


def _ground_points(rng, R, p, n):
    """Landmarks on gently rolling ground 5-100 m ahead, within the image."""
    pts = []
    while len(pts) < n:
        rngs, ang = rng.uniform(5, 100), rng.uniform(-0.45, 0.45)
        q = p + R @ np.array([rngs * math.cos(ang), rngs * math.sin(ang), 0.0])
        q[2] = rng.normal(0.0, 0.5)
        uv = CAM.project(CAM.world_to_camera(q[None], R, p))[0]
        if 0 < uv[0] < CAM.width_px and 0 < uv[1] < CAM.height_px:
            pts.append(q)
    return np.array(pts)


def _pose_error(fix, R, p):
    return np.r_[log_so3(fix.R_BtoG @ R.T), fix.p_BinG_m - p]


def test_exact_points_give_the_exact_pose_from_a_poor_prior():
    rng = np.random.default_rng(0)
    R, p = _pose(rng)
    pts = _ground_points(rng, R, p, 10)
    uv = CAM.project(CAM.world_to_camera(pts, R, p))
    R0, p0 = exp_so3(np.radians([2.0, -2.0, 5.0])) @ R, p + [4.0, -3.0, 1.0]
    fix = solve_pose_pnp(1.5, CAM, pts, uv, np.arange(10), 1e-8 * np.eye(3), 1e-3, R0, p0, 0.999)
    assert fix is not None
    np.testing.assert_allclose(_pose_error(fix, R, p), 0.0, atol=1e-6)
    assert fix.t_s == 1.5 and fix.rms_px < 1e-4
    np.testing.assert_array_equal(fix.landmark_ids, np.arange(10))


def test_jacobian_matches_finite_differences():
    rng = np.random.default_rng(1)
    R, p = _pose(rng)
    pts = _ground_points(rng, R, p, 6)
    uv = CAM.project(CAM.world_to_camera(pts, R, p)) + 3.0
    cov = np.broadcast_to(COV_MAP, (6, 3, 3))
    r0, J, _ = _residuals(CAM, R, p, pts, uv, cov, SIGMA_PX)
    h = 1e-6
    for k in range(6):
        d = np.zeros(6)
        d[k] = h
        r1, _, _ = _residuals(CAM, exp_so3(d[:3]) @ R, p + d[3:], pts, uv, cov, SIGMA_PX)
        np.testing.assert_allclose((r1 - r0) / h, J[:, :, k], rtol=1e-4, atol=1e-3)


def test_pose_covariance_is_honest():
    """Map error (eq. 9) and bearing-cone pixel noise: NEES of the 6-dof pose error."""
    rng = np.random.default_rng(2)
    nees, none = [], 0
    for _ in range(300):
        R, p = _pose(rng)
        n = int(rng.integers(6, 20))
        true_pts = _ground_points(rng, R, p, n)
        uv = CAM.project(CAM.world_to_camera(true_pts, R, p)) + rng.normal(0, SIGMA_PX, (n, 2))
        map_pts = true_pts + rng.multivariate_normal(np.zeros(3), COV_MAP, n)
        R0 = exp_so3(rng.normal(0, np.radians(0.5), 3)) @ R
        fix = solve_pose_pnp(0.0, CAM, map_pts, uv, np.arange(n), COV_MAP, SIGMA_PX, R0, p + rng.normal(0, 3, 3), 0.999)
        if fix is None:
            none += 1
            continue
        e = _pose_error(fix, R, p)
        nees.append(e @ np.linalg.solve(fix.cov, e))
    nees = np.array(nees)
    inside = np.mean(nees <= chi2.ppf(0.99, 6))
    print(f"\nPnP: mean NEES {nees.mean():.2f} (6 expected), {inside:.3f} within the 99% bound, {none} of 300 rejected")
    assert none <= 9
    assert 4.5 <= nees.mean() <= 7.5
    assert inside >= 0.97


def test_gross_outlier_fails_the_chi_square_test():
    rng = np.random.default_rng(3)
    R, p = _pose(rng)
    pts = _ground_points(rng, R, p, 8)
    uv = CAM.project(CAM.world_to_camera(pts, R, p))
    pts_bad = pts.copy()
    pts_bad[3] += R @ np.array([0.0, 8.0, 0.0])
    assert solve_pose_pnp(0.0, CAM, pts_bad, uv, np.arange(8), COV_MAP, SIGMA_PX, R, p, 0.999) is None


def test_bad_shapes_raise():
    with pytest.raises(ValueError, match="n >= 4"):
        solve_pose_pnp(0.0, CAM, np.zeros((3, 3)), np.zeros((3, 2)), np.arange(3), COV_MAP, 1.0, np.eye(3), np.zeros(3), 0.99)
    with pytest.raises(ValueError):
        solve_pose_pnp(0.0, CAM, np.zeros((6, 3)), np.zeros((5, 2)), np.arange(6), COV_MAP, 1.0, np.eye(3), np.zeros(3), 0.99)


def test_matcher_pose_fixes_on_the_scenario():
    sc = synthetic_scenario()
    results = match_from_truth(sc, 10.0 / 3.0, np.radians([0.05, 0.05, 0.2]), seed=4)
    nees = []
    for res, R, p in zip(results, sc.R_BtoG, sc.p_BinG):
        if res.pose_fix is not None:
            assert len(res.pose_fix.landmark_ids) >= sc.cfg.mlla.min_pnp_landmarks
            assert set(res.pose_fix.landmark_ids) <= {o.landmark_id for o in res.matched}
            e = _pose_error(res.pose_fix, R, p)
            nees.append(e @ np.linalg.solve(res.pose_fix.cov, e))
    nees = np.array(nees)
    print(f"\nmatcher PnP: {len(nees)} of {len(results)} frames, mean NEES {nees.mean():.2f}, "
          f"{np.mean(nees <= chi2.ppf(0.999, 6)):.3f} within the 99.9% bound")
    assert len(nees) >= 0.5 * len(results)
    assert np.mean(nees <= chi2.ppf(0.999, 6)) >= 0.9


def test_matcher_pose_fix_is_solved_on_first_read(monkeypatch):
    """The matcher binds the PnP problem and solves it only when ``pose_fix`` is read,
    once, with the matches' points and pixels and the estimate the frame was matched from
    (copied: the caller may reuse its arrays)."""
    import mlla_graph.mlla.matcher as matcher_module

    sc = synthetic_scenario()
    calls = []

    def counting(*args):
        calls.append(args)
        return solve_pose_pnp(*args)

    monkeypatch.setattr(matcher_module, "solve_pose_pnp", counting)
    matcher = matcher_module.Matcher(sc.landmarks_map, sc.cfg)
    P_pos, P_att = 0.1**2 * np.eye(3), np.diag(np.radians([0.05, 0.05, 0.2]) ** 2)
    R, p = sc.R_BtoG[0].copy(), sc.p_BinG[0].copy()
    res = matcher.match_frame(sc.frames[0], R, p, P_pos, P_att)
    assert len(res.matched) >= sc.cfg.mlla.min_pnp_landmarks and not calls
    R_used, p_used = R.copy(), p.copy()
    R[:], p[:] = np.nan, np.nan  # the caller reuses its arrays before reading the fix
    fix = res.pose_fix
    assert len(calls) == 1 and res.pose_fix is fix and len(calls) == 1
    direct = solve_pose_pnp(*calls[0])
    assert np.array_equal(calls[0][7], R_used) and np.array_equal(calls[0][8], p_used)
    assert fix is not None and direct is not None
    assert np.array_equal(fix.R_BtoG, direct.R_BtoG) and np.array_equal(fix.p_BinG_m, direct.p_BinG_m)
    assert np.array_equal(fix.cov, direct.cov)
    assert sorted(fix.landmark_ids.tolist()) == sorted(o.landmark_id for o in res.matched)


def test_degenerate_points_give_no_fix():
    """Collinear landmarks leave the pose unobservable: no fix, and no exception."""
    R, p = np.eye(3), np.array([0.0, 0.0, 0.9])
    pts = np.column_stack([np.linspace(10, 60, 6), np.zeros(6), np.zeros(6)])
    uv = CAM.project(CAM.world_to_camera(pts, R, p))
    fix = solve_pose_pnp(0.0, CAM, pts, uv, np.arange(6), COV_MAP, SIGMA_PX, R, p, 0.999)
    assert fix is None
