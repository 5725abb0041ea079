"""Graph factors and conversions: Jacobians against numerical derivatives, the relative
residual's algebra (eq. 14) and map-error bookkeeping, the second-order IMU feed, frame
conversions, keyframe schedule and the observability checks."""

from __future__ import annotations

from dataclasses import replace

import gtsam
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mlla_graph import MllaError
from mlla_graph.config import Config, ImuConfig, TrajectoryConfig
from mlla_graph.data.dataset import Dataset, calibration_from_config
from mlla_graph.estimators.graph import factors as F
from mlla_graph.estimators.graph.builder import check_observable, keyframe_schedule
from mlla_graph.estimators.graph.keys import C, L, X
from mlla_graph.sim.imu import simulate_imu
from mlla_graph.sim.trajectory import commanded_motion
from mlla_graph.types import ImuSeries, InitialState, NavState, VoMeasurement
from tests.analytic import SineTerrain

RNG = np.random.default_rng(5)


def _random_pose(rng) -> gtsam.Pose3:
    return gtsam.Pose3(gtsam.Rot3(Rotation.random(random_state=rng).as_matrix()), rng.normal(0, 20, 3))


def _spd(rng, scale=0.3) -> np.ndarray:
    A = rng.normal(0, scale, (3, 3))
    return A @ A.T + 0.05 * np.eye(3)


def _numerical_jacobian(fun, pose: gtsam.Pose3, h=1e-6) -> np.ndarray:
    """d fun(pose.retract(xi)) / d xi at 0 by central differences (3 x 6)."""
    cols = []
    for i in range(6):
        d = np.zeros(6)
        d[i] = h
        cols.append((fun(pose.retract(d)) - fun(pose.retract(-d))) / (2 * h))
    return np.column_stack(cols)


COV_MAP = np.array([[0.25, 0.175, 0.0], [0.175, 0.25, 0.0], [0.0, 0.0, 0.25]])


def _side(rng, k, m, ids):
    """m fixes of keyframe k: random map points, lever arms and measurement covariances (+ map)."""
    return F.fuse_fixes(
        k, rng.normal(0, 30, (m, 3)), rng.normal(0, 15, (m, 3)), np.array([_spd(rng) + COV_MAP for _ in range(m)]),
        np.asarray(ids), COV_MAP,
    )


@pytest.mark.parametrize("m_i, m_j", [(1, 1), (3, 4)])
def test_relative_translation_factor_jacobians_match_numerical(m_i, m_j):
    """Acceptance: the eq. 14 factor's Jacobians (rotation and translation blocks of both
    poses, lever arms included) equal central differences of the factor's own error."""
    rng = np.random.default_rng(10 + m_i)
    cov_map = COV_MAP
    side_i = _side(rng, 0, m_i, np.arange(m_i))
    side_j = _side(rng, 1, m_j, np.arange(1, m_j + 1))
    factor = F.relative_translation_factor(X(0), X(1), side_i, side_j, cov_map, huber_k=1.345)
    pose_i, pose_j = _random_pose(rng), _random_pose(rng)

    def err(pi, pj):
        v = gtsam.Values()
        v.insert(X(0), pi)
        v.insert(X(1), pj)
        return factor.unwhitenedError(v)

    r, H_i, H_j = F.relative_residual(side_i, side_j, pose_i, pose_j)
    np.testing.assert_allclose(err(pose_i, pose_j), r, atol=1e-12)
    num_i = _numerical_jacobian(lambda p: err(p, pose_j), pose_i)
    num_j = _numerical_jacobian(lambda p: err(pose_i, p), pose_j)
    np.testing.assert_allclose(H_i, num_i, atol=1e-6 * max(1.0, np.abs(num_i).max()))
    np.testing.assert_allclose(H_j, num_j, atol=1e-6 * max(1.0, np.abs(num_j).max()))
    assert np.abs(H_i[:, :3]).max() > 1.0  # the lever arms make the rotation blocks matter
    # GTSAM's linearisation uses them: whitened Jacobian = whitening @ analytic (Huber weight 1 here,
    # the residual being scaled below k).
    small_i = side_i
    small_j = replace(side_j, m_bar=side_j.m_bar + r)  # shift the map so that r = 0 at these poses
    f0 = F.relative_translation_factor(X(0), X(1), small_i, small_j, cov_map, huber_k=1.345)
    v = gtsam.Values()
    v.insert(X(0), pose_i)
    v.insert(X(1), pose_j)
    lin = f0.linearize(v)
    A = lin.jacobian()[0]
    Wh = np.linalg.cholesky(np.linalg.inv(F.relative_pair_covariance(small_i, small_j, cov_map))).T
    np.testing.assert_allclose(np.abs(A), np.abs(Wh @ np.hstack([H_i, H_j])), rtol=1e-6, atol=1e-9)


def test_calibrated_vo_factor_error_and_jacobians():
    """With zero calibration the error equals BetweenFactorPose3's to first order near the
    measurement; its Jacobians (both poses, the calibration) equal central differences."""
    rng = np.random.default_rng(21)
    pose_i = _random_pose(rng)
    rel = gtsam.Pose3(gtsam.Rot3(Rotation.from_rotvec([0.01, -0.02, 0.1]).as_matrix()), np.array([1.0, 0.1, 0.02]))
    pose_j = pose_i.compose(rel).retract(rng.normal(0, 1e-4, 6))
    cov = np.diag([1e-4] * 3 + [4e-4] * 3)
    R_m, p_m = rel.rotation().matrix(), rel.translation()
    factor = F.calibrated_vo_factor(R_m, p_m, cov, X(0), X(1), C(0))
    between = gtsam.BetweenFactorPose3(X(0), X(1), rel, F.gaussian(cov))

    def values(pi, pj, c):
        v = gtsam.Values()
        v.insert(X(0), pi)
        v.insert(X(1), pj)
        v.insert(C(0), np.asarray(c, dtype=float))
        return v

    v0 = values(pose_i, pose_j, np.zeros(2))
    np.testing.assert_allclose(factor.unwhitenedError(v0), between.unwhitenedError(v0), atol=1e-7)
    # A scale error s and heading bias psi: the measurement of a calibrated VO is (1 + s) R_z(psi) t.
    s, psi = 0.05, np.radians(3.0)
    Rz = Rotation.from_rotvec([0.0, 0.0, psi]).as_matrix()
    p_true = pose_i.rotation().matrix().T @ (pose_j.translation() - pose_i.translation())
    e, *_ = F.calibrated_vo_residual(R_m, (1 + s) * Rz @ p_true, pose_i, pose_j, np.array([s, psi]))
    np.testing.assert_allclose(e[3:], 0.0, atol=1e-12)

    c = np.array([0.03, -0.04])
    e, H_i, H_j, H_c = F.calibrated_vo_residual(R_m, p_m, pose_i, pose_j, c)
    np.testing.assert_allclose(factor.unwhitenedError(values(pose_i, pose_j, c)), e, atol=1e-12)
    num_i = _numerical_jacobian(lambda p: F.calibrated_vo_residual(R_m, p_m, p, pose_j, c)[0], pose_i)
    num_j = _numerical_jacobian(lambda p: F.calibrated_vo_residual(R_m, p_m, pose_i, p, c)[0], pose_j)
    h = 1e-6
    num_c = np.column_stack([
        (F.calibrated_vo_residual(R_m, p_m, pose_i, pose_j, c + h * d)[0]
         - F.calibrated_vo_residual(R_m, p_m, pose_i, pose_j, c - h * d)[0]) / (2 * h)
        for d in np.eye(2)
    ])
    for H, num in ((H_i, num_i), (H_j, num_j), (H_c, num_c)):
        np.testing.assert_allclose(H, num, atol=1e-6 * max(1.0, np.abs(num).max()))
    assert np.abs(H_c).max() > 0.5


def test_relative_residual_is_eq14_and_gauge_free():
    """Single fixes, no lever arm: r_ij = (c_j - c_i) - (p_j - p_i); a common shift of the
    map (the global gauge) leaves it unchanged."""
    cov = np.eye(3) * 0.1
    p_i, p_j = np.array([1.0, 2.0, 3.0]), np.array([4.0, -1.0, 0.5])
    c_i, c_j = np.array([1.2, 2.1, 2.9]), np.array([4.1, -0.7, 0.4])
    si = F.fuse_fixes(0, p_i[None], np.zeros((1, 3)), cov[None], np.array([-1]), None)
    sj = F.fuse_fixes(1, p_j[None], np.zeros((1, 3)), cov[None], np.array([-1]), None)
    pose = lambda c: gtsam.Pose3(gtsam.Rot3.Ypr(0.3, 0.1, -0.2), c)
    r, _, _ = F.relative_residual(si, sj, pose(c_i), pose(c_j))
    np.testing.assert_allclose(r, (c_j - c_i) - (p_j - p_i), atol=1e-12)
    shift = np.array([10.0, -5.0, 2.0])
    si2 = F.fuse_fixes(0, (p_i + shift)[None], np.zeros((1, 3)), cov[None], np.array([-1]), None)
    sj2 = F.fuse_fixes(1, (p_j + shift)[None], np.zeros((1, 3)), cov[None], np.array([-1]), None)
    np.testing.assert_allclose(F.relative_residual(si2, sj2, pose(c_i), pose(c_j))[0], r, atol=1e-12)
    np.testing.assert_allclose(F.relative_pair_covariance(si, sj, None), 2 * cov)


def test_shared_landmark_map_error_cancels_in_the_pair_and_counts_once_per_side():
    cov_map = np.diag([0.25, 0.25, 0.09])
    meas = np.diag([0.01, 0.02, 0.03])
    lever = np.zeros((1, 3))
    a = F.fuse_fixes(0, np.zeros((1, 3)), lever, (meas + cov_map)[None], np.array([7]), cov_map)
    b = F.fuse_fixes(1, np.zeros((1, 3)), lever, (meas + cov_map)[None], np.array([7]), cov_map)
    c = F.fuse_fixes(1, np.zeros((1, 3)), lever, (meas + cov_map)[None], np.array([8]), cov_map)
    np.testing.assert_allclose(F.relative_pair_covariance(a, b, cov_map), 2 * meas, atol=1e-12)  # same landmark
    np.testing.assert_allclose(F.relative_pair_covariance(a, c, cov_map), 2 * (meas + cov_map), atol=1e-12)
    # Two sightings of one landmark on one side: the measurement errors average, the map error does not.
    two = F.fuse_fixes(0, np.zeros((2, 3)), np.zeros((2, 3)), np.array([meas + cov_map] * 2), np.array([7, 7]), cov_map)
    np.testing.assert_allclose(two.cov, meas / 2 + cov_map, atol=1e-12)
    naive = F.fuse_fixes(0, np.zeros((2, 3)), np.zeros((2, 3)), np.array([meas + cov_map] * 2), np.array([7, 7]), None)
    np.testing.assert_allclose(naive.cov, (meas + cov_map) / 2, atol=1e-12)


def test_fused_residual_is_the_weighted_mean_of_the_fix_residuals():
    rng = np.random.default_rng(3)
    m = 4
    p_map, lever = rng.normal(0, 10, (m, 3)), rng.normal(0, 5, (m, 3))
    covs = np.array([_spd(rng) for _ in range(m)])
    side = F.fuse_fixes(2, p_map, lever, covs, np.arange(m), None)
    pose = _random_pose(rng)
    R, t = pose.rotation().matrix(), pose.translation()
    e = t + lever @ R.T - p_map
    W = np.linalg.inv(covs)
    expected = np.linalg.solve(W.sum(0), np.einsum("aij,aj->i", W, e))
    np.testing.assert_allclose(side.residual(R, t)[0], expected, atol=1e-10)
    np.testing.assert_allclose(side.cov, np.linalg.inv(W.sum(0)), atol=1e-12)


def test_absolute_position_factor_error_and_jacobian():
    """Acceptance (absolute form): GPSFactorArm's error is p + R l - p_map and its
    Jacobian matches numerical derivatives of that error."""
    rng = np.random.default_rng(4)
    pose = _random_pose(rng)
    lever, p_map, cov = rng.normal(0, 10, 3), rng.normal(0, 10, 3), _spd(rng)
    f = F.absolute_position_factor(X(0), p_map, lever, cov, huber_k=1e9)
    v = gtsam.Values()
    v.insert(X(0), pose)
    R, t = pose.rotation().matrix(), pose.translation()
    np.testing.assert_allclose(f.unwhitenedError(v), t + R @ lever - p_map, atol=1e-10)

    def err(p):
        return p.translation() + p.rotation().matrix() @ lever - p_map

    H = np.hstack([-R @ F.skew(lever), R])  # analytic: d/d omega, d/d v
    np.testing.assert_allclose(_numerical_jacobian(err, pose), H, atol=1e-6)
    A = f.linearize(v).jacobian()[0]
    Wh = np.linalg.cholesky(np.linalg.inv(cov)).T
    np.testing.assert_allclose(np.abs(A), np.abs(Wh @ H), rtol=1e-6, atol=1e-9)


def test_landmark_factor_zero_at_the_measurement_and_jacobian():
    """The landmark form: zero error where p + R lever = L; GTSAM's Jacobian w.r.t. the
    pose matches numerical derivatives; the (bearing, range) covariance is J cov J^T."""
    rng = np.random.default_rng(6)
    pose = _random_pose(rng)
    lever = np.array([12.0, -4.0, -0.8])
    cov_B = _spd(rng, 0.1)
    f = F.landmark_factor(X(0), L(3), lever, cov_B, huber_k=1e9)
    point = pose.translation() + pose.rotation().matrix() @ lever
    v = gtsam.Values()
    v.insert(X(0), pose)
    v.insert(L(3), point)
    np.testing.assert_allclose(f.unwhitenedError(v), 0.0, atol=1e-9)
    A = f.linearize(v).jacobian()[0]
    Wh = np.linalg.cholesky(np.linalg.inv(F.bearing_range_cov(lever, cov_B))).T

    def err(p):
        vv = gtsam.Values()
        vv.insert(X(0), p)
        vv.insert(L(3), point)
        return f.unwhitenedError(vv)

    num = _numerical_jacobian(err, pose)
    np.testing.assert_allclose(np.abs(A[:, :6]), np.abs(Wh @ num), rtol=1e-5, atol=1e-7)
    # Covariance mapping: a body-frame error dl moves the prediction like -dL.
    vi = gtsam.Values()
    vi.insert(X(0), gtsam.Pose3())
    vi.insert(L(3), lever)
    g = gtsam.BearingRangeFactor3D(X(0), L(3), gtsam.Unit3(lever), float(np.linalg.norm(lever)), gtsam.noiseModel.Unit.Create(3))
    H_L = g.linearize(vi).jacobian()[0][:, 6:]
    np.testing.assert_allclose(F.bearing_range_cov(lever, cov_B), H_L @ cov_B @ H_L.T, atol=1e-12)


def test_fuse_levers_information_weighted():
    c1, c2 = np.diag([0.01, 0.04, 0.09]), np.diag([0.04, 0.01, 0.09])
    l1, l2 = np.array([10.0, 0.0, 0.0]), np.array([10.2, 0.2, 0.1])
    lever, cov = F.fuse_levers(np.array([l1, l2]), np.array([c1, c2]))
    W1, W2 = np.linalg.inv(c1), np.linalg.inv(c2)
    np.testing.assert_allclose(cov, np.linalg.inv(W1 + W2))
    np.testing.assert_allclose(lever, cov @ (W1 @ l1 + W2 @ l2))


def test_pose_covariance_conversions_round_trip_and_frame():
    R = Rotation.from_euler("zyx", [0.7, -0.2, 0.1]).as_matrix()
    P_att, P_pos = _spd(RNG, 0.01), _spd(RNG, 0.5)
    c6 = F.pose_cov_body(R, P_att, P_pos)
    att, pos, cross = F.pose_cov_to_G(R, c6)
    np.testing.assert_allclose(att, P_att, atol=1e-14)
    np.testing.assert_allclose(pos, P_pos, atol=1e-14)
    np.testing.assert_allclose(cross, 0.0, atol=1e-14)
    # The frame: heading 90 deg (B's x along G's y), so an error about G's x (east) is one about B's -y,
    # and a position error along G's y (north) is one along B's x.
    Rz = Rotation.from_euler("z", 90.0, degrees=True).as_matrix()
    c6 = F.pose_cov_body(Rz, np.diag([1e-4, 0.0, 0.0]), np.diag([0.0, 0.25, 0.0]))
    np.testing.assert_allclose(c6[:3, :3], np.diag([0.0, 1e-4, 0.0]), atol=1e-18)
    np.testing.assert_allclose(c6[3:, 3:], np.diag([0.25, 0.0, 0.0]), atol=1e-16)


def test_second_order_inputs_match_the_strapdown_increment():
    """Preintegrating the fed inputs over 2 s of the noise-free traverse reproduces the
    truth to micrometres; GTSAM fed raw samples is >100x worse."""
    motion = commanded_motion(TrajectoryConfig(), SineTerrain())
    g = np.asarray(Config().gravity_mps2)
    imu, _ = simulate_imu(motion, ImuConfig(), g, np.random.default_rng(0), noise=False)
    i0, i1 = 20_000, 20_400  # mid traverse, turning
    t = imu.t_s[i0 : i1 + 1]
    params = F.imu_params(g, 1e-3, 1e-4, 1e-4, 1e-6, 1e-3)

    def predict(a, w, dt):
        pim = gtsam.PreintegratedCombinedMeasurements(params, gtsam.imuBias.ConstantBias())
        for j in range(len(dt)):
            pim.integrateMeasurement(a[j], w[j], dt[j])
        x0 = motion.nav_state(t[0])
        nav0 = gtsam.NavState(gtsam.Rot3(Rotation.from_quat(x0.q_BtoG).as_matrix()), x0.p_BinG_m, x0.v_BinG_mps)
        return pim.predict(nav0, gtsam.imuBias.ConstantBias()).position()

    truth = motion.position(t[-1:])[0]
    err_fed = np.linalg.norm(predict(*F.second_order_inputs(t, imu.accel_mps2[i0 : i1 + 1], imu.gyro_radps[i0 : i1 + 1])) - truth)
    err_raw = np.linalg.norm(predict(imu.accel_mps2[i0:i1], imu.gyro_radps[i0:i1], np.diff(t)) - truth)
    assert err_fed < 2e-5
    assert err_raw > 100 * err_fed


# --- schedule and observability ------------------------------------------------------


def _tiny_dataset(imu_t: np.ndarray, vo_times=None, sigma_scale=1.0) -> Dataset:
    cfg = Config()
    camera, stereo, imu_cal = calibration_from_config(cfg)
    n = len(imu_t)
    imu = ImuSeries(imu_t, np.tile([0.0, 0.0, 1.62], (n, 1)), np.zeros((n, 3)))
    x0 = NavState(t_s=float(imu_t[0]), q_BtoG=np.array([0, 0, 0, 1.0]), p_BinG_m=np.zeros(3), v_BinG_mps=np.zeros(3))
    s = np.full(3, 0.01 * sigma_scale)
    init = InitialState(x0, s, s, s, s, s)
    vo = None
    if vo_times is not None:
        vo = [VoMeasurement(a, b, np.array([0, 0, 0, 1.0]), np.zeros(3), np.eye(6) * 1e-4) for a, b in zip(vo_times[:-1], vo_times[1:])]
    return Dataset(seed=0, config=cfg, gravity_G=np.asarray(cfg.gravity_mps2), camera=camera, stereo=stereo,
                   imu_calibration=imu_cal, initial=init, imu=imu, vo=vo)


def test_keyframe_schedule_follows_vo_and_fills_gaps():
    cfg = Config()
    ds = _tiny_dataset(np.arange(0, 10.001, 0.005), vo_times=[0.0, 0.5, 1.0, 4.0, 4.5])
    np.testing.assert_allclose(keyframe_schedule(ds, cfg), [0.0, 0.5, 1.0, 2.0, 3.0, 4.0, 4.5, 5.5, 6.5, 7.5, 8.5, 9.5, 10.0])
    no_vo = _tiny_dataset(np.arange(0, 3.0001, 0.005))
    np.testing.assert_allclose(keyframe_schedule(no_vo, cfg), [0.0, 1.0, 2.0, 3.0])


def test_unobservable_data_raise_a_clear_error():
    cfg = Config()
    t = np.concatenate([np.arange(0, 2.0, 0.005), np.arange(13.0, 15.0, 0.005)])  # 11 s without IMU
    with pytest.raises(MllaError, match=r"the IMU measured nothing from t = 1\.995 s to 13\.000 s"):
        check_observable(_tiny_dataset(t), cfg)
    with pytest.raises(MllaError, match="sigmas must be positive"):
        check_observable(_tiny_dataset(np.arange(0, 2.0, 0.005), sigma_scale=0.0), cfg)
    late = _tiny_dataset(np.arange(0, 2.0, 0.005))
    late = replace(late, initial=replace(late.initial, state=replace(late.initial.state, t_s=5.0)))
    with pytest.raises(MllaError, match="outside the IMU samples"):
        check_observable(late, cfg)
    assert check_observable(_tiny_dataset(np.arange(0, 2.0, 0.005)), cfg) == []  # no gap to bridge
