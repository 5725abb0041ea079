"""IMU simulation: inverse kinematics (lunar gravity), noise and bias statistics, determinism."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mlla_graph.config import Config, ImuConfig, TrajectoryConfig
from mlla_graph.sim.imu import imu_times, simulate_imu, true_imu
from mlla_graph.sim.trajectory import TruthMotion, commanded_motion

LUNAR_G = np.asarray(Config().gravity_mps2)  # (0, 0, -1.62)
QUIET = dict(
    accel_noise_density=0.0, gyro_noise_density=0.0, accel_bias_random_walk=0.0,
    gyro_bias_random_walk=0.0, accel_bias_repeatability_mg=0.0, gyro_bias_repeatability_dph=0.0,
)


class FlatTerrain:
    def height(self, x, y):
        return np.zeros(np.shape(x))

    def gradient(self, x, y):
        return np.zeros(np.shape(x)), np.zeros(np.shape(x))


class TiltedTerrain:
    """A plane rising 5 % to the north-east plus a 0.3 m ripple."""

    def height(self, x, y):
        return 0.05 * (x + y) + 0.3 * np.sin(x / 7.0)

    def gradient(self, x, y):
        return 0.05 + 0.3 / 7.0 * np.cos(x / 7.0), np.full(np.shape(y), 0.05)


@pytest.fixture(scope="module")
def flat_motion() -> TruthMotion:
    return commanded_motion(TrajectoryConfig(), FlatTerrain())


def _short_motion(duration_s=2.0) -> TruthMotion:
    t = np.linspace(0.0, duration_s, 21)
    p = np.column_stack([0.3 * t, 0.1 * np.sin(t), np.zeros_like(t)])
    return TruthMotion(t, p, Rotation.from_euler("z", 0.2 * t[:, None]))


def test_at_rest_on_flat_terrain_reads_plus_g_along_body_z(flat_motion):
    imu, _ = simulate_imu(flat_motion, ImuConfig(), LUNAR_G, np.random.default_rng(0), noise=False)
    for k in (0, -1):  # the traverse starts and ends at rest
        np.testing.assert_allclose(imu.accel_mps2[k], [0.0, 0.0, 1.62], atol=1e-8)
        np.testing.assert_allclose(imu.gyro_radps[k], 0.0, atol=1e-6)
    # on flat ground body z stays up: the z axis reads |g| during the whole drive
    np.testing.assert_allclose(imu.accel_mps2[:, 2], 1.62, atol=1e-9)
    assert np.abs(imu.accel_mps2[:, :2]).max() > 0.01  # while x, y see the manoeuvres


def test_samples_cover_the_motion_inclusive(flat_motion):
    imu, truth = simulate_imu(flat_motion, ImuConfig(), LUNAR_G, np.random.default_rng(0), noise=False)
    assert len(imu) == 244 * 200 + 1 and imu.t_s[0] == 0.0 and imu.t_s[-1] == pytest.approx(244.0)
    np.testing.assert_allclose(np.diff(imu.t_s), 1 / 200.0)
    assert np.all(truth.bias_gyro_radps == 0) and np.all(truth.bias_accel_mps2 == 0)
    assert len(imu_times(0.0, 1.0, 3.0)) == 4 and len(imu_times(0.0, 0.99, 3.0)) == 3


def test_inverse_kinematics_on_sloped_terrain():
    m = commanded_motion(TrajectoryConfig(), TiltedTerrain())
    t = np.linspace(0.0, m.t_end, 997)
    f_B, omega_B = true_imu(m, t, LUNAR_G)
    R = m.rotation(t)
    np.testing.assert_allclose(R.apply(f_B) + LUNAR_G, m.acceleration(t), atol=1e-12)
    np.testing.assert_allclose(omega_B, m.angular_rate_B(t))
    # at rest on a 5 % slope the accelerometer sees gravity tilted into body x and y
    assert np.linalg.norm(f_B[0]) == pytest.approx(1.62, abs=1e-8)
    assert f_B[0, 2] < 1.62 - 1e-3


def test_no_noise_draws_nothing():
    rng = np.random.default_rng(5)
    simulate_imu(_short_motion(), ImuConfig(), LUNAR_G, rng, noise=False)
    assert rng.random() == np.random.default_rng(5).random()


def test_white_noise_statistics(flat_motion):
    """Sample std of the white noise within 5 % of density * sqrt(rate) (146k samples per sensor)."""
    cfg = ImuConfig(**{**QUIET, "accel_noise_density": 4.9e-4, "gyro_noise_density": 1.45e-5})
    exact, _ = simulate_imu(flat_motion, cfg, LUNAR_G, np.random.default_rng(0), noise=False)
    noisy, truth = simulate_imu(flat_motion, cfg, LUNAR_G, np.random.default_rng(11))
    assert np.all(truth.bias_accel_mps2 == 0) and np.all(truth.bias_gyro_radps == 0)
    for err, density in ((noisy.accel_mps2 - exact.accel_mps2, 4.9e-4), (noisy.gyro_radps - exact.gyro_radps, 1.45e-5)):
        expected = density * math.sqrt(200.0)
        assert abs(err.std() / expected - 1.0) < 0.05
        assert abs(err.mean()) < 0.05 * expected
        assert np.abs(np.corrcoef(err[:-1, 0], err[1:, 0])[0, 1]) < 0.02  # white


def test_bias_random_walk_statistics(flat_motion):
    cfg = ImuConfig(**{**QUIET, "accel_bias_random_walk": 1e-5, "gyro_bias_random_walk": 1e-7})
    _, truth = simulate_imu(flat_motion, cfg, LUNAR_G, np.random.default_rng(12))
    for bias, rw in ((truth.bias_accel_mps2, 1e-5), (truth.bias_gyro_radps, 1e-7)):
        np.testing.assert_array_equal(bias[0], 0.0)  # zero repeatability: starts at zero
        steps = np.diff(bias, axis=0)
        assert abs(steps.std() / (rw * math.sqrt(1 / 200.0)) - 1.0) < 0.05


def test_initial_bias_repeatability():
    cfg = ImuConfig(**{**QUIET, "accel_bias_repeatability_mg": 1.0, "gyro_bias_repeatability_dph": 1.0})
    motion = _short_motion()
    rng = np.random.default_rng(13)
    b_g, b_a = [], []
    for _ in range(600):
        _, truth = simulate_imu(motion, cfg, LUNAR_G, rng)
        b_g.append(truth.bias_gyro_radps[0])
        b_a.append(truth.bias_accel_mps2[0])
        assert np.all(truth.bias_accel_mps2 == truth.bias_accel_mps2[0])  # no random walk
    assert abs(np.std(b_g) / cfg.gyro_bias_repeatability_radps - 1) < 0.05
    assert abs(np.std(b_a) / cfg.accel_bias_repeatability_mps2 - 1) < 0.05
    assert cfg.accel_bias_repeatability_mps2 == pytest.approx(9.80665e-3)  # 1 mg


def test_measurements_are_truth_plus_bias_plus_noise():
    motion = _short_motion()
    exact, _ = simulate_imu(motion, ImuConfig(), LUNAR_G, np.random.default_rng(0), noise=False)
    cfg = ImuConfig(accel_noise_density=0.0, gyro_noise_density=0.0)
    noisy, truth = simulate_imu(motion, cfg, LUNAR_G, np.random.default_rng(3))
    np.testing.assert_allclose(noisy.accel_mps2, exact.accel_mps2 + truth.bias_accel_mps2, atol=1e-15)
    np.testing.assert_allclose(noisy.gyro_radps, exact.gyro_radps + truth.bias_gyro_radps, atol=1e-15)


def test_same_seed_same_samples():
    motion = _short_motion()
    a, ta = simulate_imu(motion, ImuConfig(), LUNAR_G, np.random.default_rng(42))
    b, tb = simulate_imu(motion, ImuConfig(), LUNAR_G, np.random.default_rng(42))
    np.testing.assert_array_equal(a.accel_mps2, b.accel_mps2)
    np.testing.assert_array_equal(a.gyro_radps, b.gyro_radps)
    np.testing.assert_array_equal(ta.bias_gyro_radps, tb.bias_gyro_radps)
