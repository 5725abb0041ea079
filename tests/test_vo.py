"""Visual odometry: keyframes, noise-free relative poses equal the truth, noisy ones have the
configured, distance-dependent spread in GTSAM's Pose3 tangent (rotation, translation in B0)."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mlla_graph.config import TrajectoryConfig, VoConfig
from mlla_graph.sim.trajectory import TruthMotion, commanded_motion
from mlla_graph.sim.vo import distance_travelled, keyframe_times, simulate_vo, vo_sigmas


class RollingTerrain:
    def height(self, x, y):
        return 0.5 * np.sin(x / 9.0) + 0.4 * np.cos(y / 13.0)

    def gradient(self, x, y):
        return 0.5 / 9.0 * np.cos(x / 9.0), -0.4 / 13.0 * np.sin(y / 13.0)


@pytest.fixture(scope="module")
def motion() -> TruthMotion:
    return commanded_motion(TrajectoryConfig(), RollingTerrain())


def _pose(q, p):
    return gtsam.Pose3(gtsam.Rot3(Rotation.from_quat(q).as_matrix()), np.asarray(p))


def test_keyframe_times():
    cfg = VoConfig()
    np.testing.assert_allclose(keyframe_times(0.0, 244.0, cfg), np.arange(245.0))
    np.testing.assert_allclose(keyframe_times(1.0, 3.5, VoConfig(keyframe_interval_s=0.5)), [1, 1.5, 2, 2.5, 3, 3.5])
    assert len(keyframe_times(0.0, 2.9, cfg)) == 3


def test_noise_free_vo_is_the_true_relative_pose(motion):
    times = keyframe_times(motion.t_start, motion.t_end, VoConfig())
    meas = simulate_vo(motion, times, VoConfig(), np.random.default_rng(0), noise=False)
    assert len(meas) == len(times) - 1
    R = motion.rotation(times)
    p = motion.position(times)
    for k, m in enumerate(meas):
        assert (m.t0_s, m.t1_s) == (times[k], times[k + 1])
        # chaining the relative pose onto keyframe k lands on keyframe k+1
        R1 = R[k] * Rotation.from_quat(m.q_B1toB0)
        assert (R1.inv() * R[k + 1]).magnitude() < 1e-12
        np.testing.assert_allclose(p[k] + R[k].apply(m.p_B1inB0_m), p[k + 1], atol=1e-12)
    cruise = meas[100]
    assert cruise.p_B1inB0_m[0] == pytest.approx(1.0, abs=0.02)  # 1 m ahead along body x
    assert np.abs(cruise.p_B1inB0_m[1:]).max() < 0.02


def test_covariance_grows_with_distance(motion):
    cfg = VoConfig()
    times = keyframe_times(motion.t_start, motion.t_end, cfg)
    meas = simulate_vo(motion, times, cfg, np.random.default_rng(0))
    d = distance_travelled(motion, times[:-1], times[1:])
    assert d.sum() == pytest.approx(241.0, abs=0.5)  # horizontal length 241 m plus a little climb
    assert d[0] < 0.1 and d[120] == pytest.approx(1.0, abs=0.02)
    cruise = meas[120].cov
    np.testing.assert_allclose(cruise, np.diag(np.diag(cruise)))
    rot_sigma = np.radians(0.005 + 0.02 * d[120])
    trans_sigma = 0.002 + 0.02 * d[120]
    np.testing.assert_allclose(np.sqrt(np.diag(cruise)), [rot_sigma] * 3 + [trans_sigma] * 3, rtol=1e-12)
    assert meas[0].cov[3, 3] < cruise[3, 3]


def test_noisy_vo_has_the_configured_spread(motion):
    """Tangent residual Log(T_true^-1 T_meas) / sigma: unit std per axis within 5 %, zero mean
    (systematic errors off)."""
    cfg = VoConfig(keyframe_interval_s=0.1, scale_error=0.0, heading_error_deg=0.0)
    times = keyframe_times(motion.t_start, motion.t_end, cfg)  # 2440 pairs
    truth = simulate_vo(motion, times, cfg, np.random.default_rng(0), noise=False)
    noisy = simulate_vo(motion, times, cfg, np.random.default_rng(17))
    z = []
    for t, m in zip(truth, noisy):
        xi = gtsam.Pose3.Logmap(_pose(t.q_B1toB0, t.p_B1inB0_m).between(_pose(m.q_B1toB0, m.p_B1inB0_m)))
        z.append(xi / np.sqrt(np.diag(m.cov)))
    z = np.array(z)
    np.testing.assert_allclose(z.std(axis=0), 1.0, atol=0.05)
    assert np.abs(z.mean(axis=0)).max() < 0.1
    sig_rot, sig_trans = vo_sigmas(distance_travelled(motion, times[:-1], times[1:]), cfg)
    np.testing.assert_allclose(np.sqrt(np.array([m.cov[0, 0] for m in noisy])), sig_rot)
    np.testing.assert_allclose(np.sqrt(np.array([m.cov[5, 5] for m in noisy])), sig_trans)


def test_systematic_errors_scale_and_turn_the_translation(motion):
    cfg = VoConfig(trans_sigma_per_m=0.0, trans_sigma_floor_m=0.0, rot_sigma_deg_per_m=0.0, rot_sigma_floor_deg=0.0,
                   scale_error=0.07, heading_error_deg=4.3)
    times = keyframe_times(motion.t_start, motion.t_end, cfg)
    truth = simulate_vo(motion, times, cfg, np.random.default_rng(0), noise=False)
    biased = simulate_vo(motion, times, cfg, np.random.default_rng(0))
    a, b = truth[120].p_B1inB0_m, biased[120].p_B1inB0_m
    assert np.linalg.norm(b) / np.linalg.norm(a) == pytest.approx(1.07, rel=1e-9)
    turn = np.degrees(np.arctan2(b[1], b[0]) - np.arctan2(a[1], a[0]))
    assert turn == pytest.approx(4.3, abs=0.05)


def test_vo_is_seeded(motion):
    times = keyframe_times(0.0, 20.0, VoConfig())
    a = simulate_vo(motion, times, VoConfig(), np.random.default_rng(3))
    b = simulate_vo(motion, times, VoConfig(), np.random.default_rng(3))
    for ma, mb in zip(a, b):
        np.testing.assert_array_equal(ma.q_B1toB0, mb.q_B1toB0)
        np.testing.assert_array_equal(ma.p_B1inB0_m, mb.p_B1inB0_m)


def test_bad_keyframe_times(motion):
    with pytest.raises(ValueError, match="strictly increasing"):
        simulate_vo(motion, np.array([0.0, 2.0, 1.0]), VoConfig(), np.random.default_rng(0))
