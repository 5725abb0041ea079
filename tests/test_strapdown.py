"""Strapdown mechanisation: the acceptance test (noise-free dead reckoning of the 241 m
traverse), agreement of the one-step and whole-series forms, gravity as an argument; and
the perturbed initial state the estimators start from."""

from __future__ import annotations


import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mlla_graph.config import Config, ImuConfig, InitialConfig, TrajectoryConfig
from mlla_graph.sim.imu import simulate_imu
from mlla_graph.sim.initial import perturb_initial
from mlla_graph.sim.trajectory import commanded_motion
from mlla_graph.strapdown import attitude_increment, dead_reckon, integrate
from mlla_graph.types import ImuSeries, NavState
from tests.analytic import SineTerrain

LUNAR_G = np.asarray(Config().gravity_mps2)


@pytest.fixture(scope="module")
def traverse():
    motion = commanded_motion(TrajectoryConfig(), SineTerrain())
    imu, _ = simulate_imu(motion, ImuConfig(), LUNAR_G, np.random.default_rng(0), noise=False)
    return motion, imu


def _state(q=(0, 0, 0, 1.0), p=(0, 0, 0.0), v=(0, 0, 0.0), t=0.0, bg=(0, 0, 0.0), ba=(0, 0, 0.0)):
    return NavState(t_s=t, q_BtoG=np.array(q), p_BinG_m=np.array(p), v_BinG_mps=np.array(v),
                    bias_gyro_radps=np.array(bg), bias_accel_mps2=np.array(ba))


def test_dead_reckoning_reproduces_the_241m_traverse(traverse):
    """Acceptance: noise-free IMU from the true initial state, end-point error < 0.05 m.

    Measured: 2.0e-5 m at the end (48,801 samples, 244 s), attitude error < 1e-7 rad.
    """
    motion, imu = traverse
    x0 = motion.nav_state(motion.t_start)
    traj = dead_reckon(imu, x0, LUNAR_G)
    end_error = np.linalg.norm(traj.p_BinG_m[-1] - motion.position(motion.t_end)[0])
    assert end_error < 0.05
    assert end_error < 1e-3  # the scheme's real margin
    assert np.linalg.norm(traj.p_BinG_m - motion.position(imu.t_s), axis=1).max() < 1e-3
    assert np.abs(traj.v_BinG_mps - motion.velocity(imu.t_s)).max() < 1e-4
    att = (Rotation.from_quat(traj.q_BtoG).inv() * motion.rotation(imu.t_s)).magnitude()
    assert att.max() < 1e-6


def test_split_integration_equals_whole(traverse):
    """The EKF integrates segment by segment: splitting a series must not change the result."""
    motion, imu = traverse
    n, k0 = 400, 20_000  # mid-traverse, turning and climbing
    sl = slice(k0, k0 + n)
    x = motion.nav_state(imu.t_s[k0])
    bg, ba = np.array([1e-4, -2e-4, 3e-4]), np.array([0.01, 0.02, -0.01])
    R0 = Rotation.from_quat(x.q_BtoG).as_matrix()
    whole = integrate(imu.t_s[sl], imu.gyro_radps[sl], imu.accel_mps2[sl], R0, x.p_BinG_m, x.v_BinG_mps, bg, ba, LUNAR_G)
    m = k0 + 150
    first = integrate(imu.t_s[k0:m + 1], imu.gyro_radps[k0:m + 1], imu.accel_mps2[k0:m + 1], R0, x.p_BinG_m,
                      x.v_BinG_mps, bg, ba, LUNAR_G)
    second = integrate(imu.t_s[m:k0 + n], imu.gyro_radps[m:k0 + n], imu.accel_mps2[m:k0 + n], first.R_BtoG[-1],
                       first.p_BinG_m[-1], first.v_BinG_mps[-1], bg, ba, LUNAR_G)
    np.testing.assert_allclose(second.p_BinG_m[-1], whole.p_BinG_m[-1], atol=1e-10)
    np.testing.assert_allclose(second.v_BinG_mps[-1], whole.v_BinG_mps[-1], atol=1e-10)
    np.testing.assert_allclose(second.R_BtoG[-1], whole.R_BtoG[-1], atol=1e-12)
    assert not np.allclose(whole.p_BinG_m[-1], x.p_BinG_m)  # it moved


def _constant_series(accel, gyro, n=1001, rate=200.0):
    t = np.arange(n) / rate
    return ImuSeries(t, np.tile(accel, (n, 1)), np.tile(gyro, (n, 1)))


def test_gravity_is_an_argument():
    imu = _constant_series([0.0, 0.0, 1.62], [0.0, 0.0, 0.0])  # at rest on the Moon
    moon = dead_reckon(imu, _state(), LUNAR_G)
    np.testing.assert_allclose(moon.p_BinG_m, 0.0, atol=1e-12)
    mars = dead_reckon(imu, _state(), np.array([0.0, 0.0, -3.71]))  # same reading, stronger pull
    t = imu.t_s[-1]
    np.testing.assert_allclose(mars.p_BinG_m[-1], [0, 0, -0.5 * (3.71 - 1.62) * t**2], atol=1e-12)


def test_bias_estimates_are_removed():
    bg, ba = np.array([1e-3, -2e-3, 5e-4]), np.array([0.02, -0.01, 0.03])
    imu = _constant_series(np.array([0.0, 0.0, 1.62]) + ba, bg)
    traj = dead_reckon(imu, _state(bg=bg, ba=ba), LUNAR_G)
    np.testing.assert_allclose(traj.p_BinG_m, 0.0, atol=1e-12)
    np.testing.assert_allclose(Rotation.from_quat(traj.q_BtoG).magnitude(), 0.0, atol=1e-12)


def test_constant_rate_rotation_is_exact():
    w = np.array([0.1, -0.2, 0.3])
    imu = _constant_series([0.0, 0.0, 0.0], w)
    traj = dead_reckon(imu, _state(), np.zeros(3))
    expected = Rotation.from_rotvec(np.outer(imu.t_s, w))
    assert (Rotation.from_quat(traj.q_BtoG).inv() * expected).magnitude().max() < 1e-12


def test_coning_term_makes_the_attitude_step_third_order():
    """Rate varying linearly about a moving axis: the one-step error falls as dt^4 (not dt^3)."""
    w0, w_dot = np.array([0.3, 0.0, 0.1]), np.array([-0.5, 0.6, 0.2])

    def exact(dt, n=4000):  # fine midpoint integration of R' = R [w(t)]x
        R = Rotation.identity()
        h = dt / n
        for i in range(n):
            R = R * Rotation.from_rotvec((w0 + w_dot * (i + 0.5) * h) * h)
        return R

    def step_error(dt, coning):
        phi = attitude_increment(w0, w0 + w_dot * dt, dt)
        if not coning:
            phi = phi - np.cross(w0, w0 + w_dot * dt) * dt**2 / 12.0
        return (Rotation.from_rotvec(phi).inv() * exact(dt)).magnitude()

    with_coning = step_error(0.4, True) / step_error(0.2, True)
    without = step_error(0.4, False) / step_error(0.2, False)
    assert with_coning > 13.0  # local error O(dt^4) or better (measured ratio 32)
    assert 7.0 < without < 9.0  # ~8: the midpoint rule alone is O(dt^3) per step


def test_dead_reckon_checks_the_start_time():
    imu = _constant_series([0.0, 0.0, 1.62], [0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="first IMU sample"):
        dead_reckon(imu, _state(t=0.5), LUNAR_G)


# --- initial state ----------------------------------------------------------------------


def test_perturbed_initial_state_statistics():
    truth = _state(q=Rotation.from_euler("z", 0.7).as_quat(), p=(-90, -70, 1.0), v=(0.0, 0.0, 0.0),
                   bg=(1e-5, 1e-5, 1e-5), ba=(0.01, 0.01, 0.01))
    cfg, imu_cfg = InitialConfig(), ImuConfig()
    rng = np.random.default_rng(21)
    d_att, d_pos, d_vel = [], [], []
    for _ in range(5000):  # sample std within 5 %: >3 standard errors (1 %)
        init = perturb_initial(truth, cfg, imu_cfg, rng)
        x = init.state
        d_att.append((Rotation.from_quat(x.q_BtoG) * Rotation.from_quat(truth.q_BtoG).inv()).as_rotvec())
        d_pos.append(x.p_BinG_m - truth.p_BinG_m)
        d_vel.append(x.v_BinG_mps - truth.v_BinG_mps)
        assert np.all(x.bias_gyro_radps == 0) and np.all(x.bias_accel_mps2 == 0)
    for samples, sigma in ((d_att, np.radians(cfg.sigma_att_deg)), (d_pos, cfg.sigma_pos_m), (d_vel, cfg.sigma_vel_mps)):
        np.testing.assert_allclose(np.std(samples, axis=0) / sigma, 1.0, atol=0.05)
    np.testing.assert_allclose(init.sigma_att_rad, np.radians(cfg.sigma_att_deg))
    np.testing.assert_allclose(init.sigma_bias_gyro_radps, imu_cfg.gyro_bias_repeatability_radps)
    np.testing.assert_allclose(init.sigma_bias_accel_mps2, imu_cfg.accel_bias_repeatability_mps2)
    assert x.t_s == truth.t_s and not np.allclose(x.p_BinG_m, truth.p_BinG_m, atol=1e-6, rtol=0)


def test_perturbed_initial_state_is_seeded():
    truth = _state()
    a = perturb_initial(truth, InitialConfig(), ImuConfig(), np.random.default_rng(1)).state
    b = perturb_initial(truth, InitialConfig(), ImuConfig(), np.random.default_rng(1)).state
    np.testing.assert_array_equal(a.q_BtoG, b.q_BtoG)
    np.testing.assert_array_equal(a.p_BinG_m, b.p_BinG_m)
