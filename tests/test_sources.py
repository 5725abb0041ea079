"""The measurement-source layer: IMU gaps, the event stream, judging fixes (gate on the
innovation, the innovation-counted Huber threshold, re-acquisition) and the EKF's
covariance inflation."""

from __future__ import annotations

import numpy as np
import pytest

from mlla_graph import MllaError
from mlla_graph.config import Config, ConfigError, config_from_dict
from mlla_graph.estimators.ekf.state import initial_state
from mlla_graph.estimators.ekf.updates import inflate_core, inflation_to_admit, position_fix_model
from mlla_graph.estimators.sources import FixJudge, gap_at, gap_densities, imu_gaps, matched_frames, stated_covariance
from mlla_graph.mlla.consistency import chi_square_threshold
from mlla_graph.types import ImuSeries, InitialState, NavState, PositionFix


def _noisy_imu(t: np.ndarray, seed: int = 0) -> ImuSeries:
    rng = np.random.default_rng(seed)
    acc = np.array([0.0, 0.0, 9.81]) + 0.05 * rng.standard_normal((len(t), 3))
    return ImuSeries(t_s=t, accel_mps2=acc, gyro_radps=1e-3 * rng.standard_normal((len(t), 3)))


def _fill_linearly(imu: ImuSeries, i0: int, i1: int) -> ImuSeries:
    """Samples i0+1 .. i1-1 replaced by the line between samples i0 and i1, as a logger fills a dropout."""
    a, w = imu.accel_mps2.copy(), imu.gyro_radps.copy()
    u = ((imu.t_s[i0 + 1 : i1] - imu.t_s[i0]) / (imu.t_s[i1] - imu.t_s[i0]))[:, None]
    a[i0 + 1 : i1] = (1 - u) * a[i0] + u * a[i1]
    w[i0 + 1 : i1] = (1 - u) * w[i0] + u * w[i1]
    return ImuSeries(imu.t_s, a, w)


def test_imu_gaps_finds_missing_and_filled_stretches():
    cfg = Config().sources.imu
    t = np.arange(0.0, 20.0, 0.01)
    t = np.delete(t, np.arange(500, 540))  # 0.41 s without samples after t = 4.99 s
    imu = _fill_linearly(_noisy_imu(t), 1000, 1150)  # a 1.5 s filled stretch
    gaps = imu_gaps(imu, cfg)
    assert len(gaps) == 2
    np.testing.assert_allclose(gaps[0], (4.99, 5.40), atol=1e-9)
    np.testing.assert_allclose(gaps[1], (t[1000], t[1150]), atol=1e-9)
    assert gap_at(gaps, t[1000] + 0.5) == gaps[1] and gap_at(gaps, 3.0) is None
    # Nine collinear samples are not enough (filled_min_samples = 10), jitter alone is no gap.
    assert imu_gaps(_fill_linearly(_noisy_imu(np.arange(0, 20.0, 0.01)), 100, 108), cfg) == []


def test_imu_gaps_leave_noise_free_series_alone_and_refuse_long_gaps():
    cfg = Config().sources.imu
    t = np.arange(0.0, 10.0, 0.005)
    still = ImuSeries(t, np.tile([0.0, 0.0, 1.62], (len(t), 1)), np.zeros((len(t), 3)))
    assert imu_gaps(still, cfg) == []  # constant, hence collinear, but nothing says it was filled
    t_long = np.concatenate([np.arange(0, 2.0, 0.01), np.arange(14.0, 16.0, 0.01)])
    with pytest.raises(MllaError, match=r"measured nothing from t = 1\.990 s to 14\.000 s \(12\.01 s > sources\.imu\.max_gap_s"):
        imu_gaps(_noisy_imu(t_long), cfg)


def test_gap_densities_carry_the_gap_sigma():
    cfg = Config().sources.imu
    a, g = gap_densities(1e-3, 1e-4, 1.5, cfg)
    # velocity sigma over the gap = density * sqrt(T) = sigma * T (plus the sensor's own)
    assert a * np.sqrt(1.5) == pytest.approx(np.hypot(cfg.gap_accel_sigma_mps2 * 1.5, 1e-3 * np.sqrt(1.5)))
    assert g * np.sqrt(1.5) == pytest.approx(np.hypot(cfg.gap_gyro_sigma_radps * 1.5, 1e-4 * np.sqrt(1.5)))


def test_matched_frames_keep_the_rate():
    t = np.arange(0, 3.0001, 0.2)
    np.testing.assert_array_equal(np.flatnonzero(matched_frames(t, 1.0)), [0, 5, 10, 15])
    assert matched_frames(t, None).all()


def test_stated_covariance_scales_and_floors():
    cfg = config_from_dict({"sources": {"external": {"sigma_scale": 2.0, "sigma_floor_m": 0.5}}}).sources.external
    cov = stated_covariance(np.diag([0.01, 0.04, 1.0]), cfg)
    np.testing.assert_allclose(np.sqrt(np.diag(cov)), [0.5, 0.5, 2.0])


def _judge(**over) -> FixJudge:
    return FixJudge(config_from_dict({"sources": {"external": over}}).sources.external)


def test_gate_and_kernel_are_counted_in_innovation_sigmas():
    judge = _judge()
    R = 0.25 * np.eye(3)
    S = R + 4.0 * np.eye(3)  # the prediction drifted: 2 m sigma against a 0.5 m fix
    v = judge.judge(0.0, np.array([3.0, 0.0, 0.0]), R, S)  # 6 fix sigmas, 1.4 innovation sigmas
    assert v.accepted and v.nis == pytest.approx(9.0 / 4.25)
    assert v.huber_k == pytest.approx(1.345 * 6.0 / np.sqrt(9.0 / 4.25))  # quadratic up to 1.345 sigma of S
    assert _judge(kernel_whitening="measurement").judge(0.0, np.array([3.0, 0, 0]), R, S).huber_k == 1.345
    assert _judge(kernel="none").judge(0.0, np.array([3.0, 0, 0]), R, S).huber_k is None
    out = judge.judge(1.0, np.array([30.0, 0.0, 0.0]), R, S)
    assert not out.accepted and out.nis > chi_square_threshold(0.99, 3)


def test_agreeing_refusals_reacquire_and_scattered_outliers_do_not():
    R, S = 0.25 * np.eye(3), 0.5 * np.eye(3)
    run_away = _judge()
    verdicts = [run_away.judge(t, np.array([20.0 + 2.0 * t + 0.3 * t * t, -5.0, 0.0]), R, S) for t in range(4)]
    assert [v.accepted for v in verdicts] == [False, False, False, True]
    assert verdicts[3].reacquire and verdicts[3].reacquired == (0, 1, 2)
    assert run_away.health() == {"n_reacquisitions": 1, "longest_refusal_streak": 4, "refusing_at_end": 0}
    scattered = _judge()
    rng = np.random.default_rng(3)
    for t in range(12):
        direction = rng.standard_normal(3)
        assert not scattered.judge(t, rng.uniform(5, 30) * direction / np.linalg.norm(direction), R, S).accepted
    assert scattered.n_reacquisitions == 0 and scattered.health()["refusing_at_end"] == 12
    never = _judge(reacquire_after=0)
    assert not any(never.judge(t, np.array([20.0 + t, 0, 0]), R, S).accepted for t in range(8))
    with pytest.raises(ConfigError, match="reacquire_after"):
        config_from_dict({"sources": {"external": {"reacquire_after": 2}}})


def test_inflation_puts_the_fix_at_the_chi_square_median():
    init = InitialState(
        NavState(0.0, np.array([0, 0, 0, 1.0]), np.zeros(3), np.zeros(3)), np.full(3, 1e-3), np.full(3, 1.0),
        np.full(3, 0.1), np.full(3, 1e-5), np.full(3, 1e-3),
    )
    s = initial_state(init)
    fix = PositionFix(0.0, np.array([20.0, 0.0, 0.0]), 0.25 * np.eye(3))
    r, H, R = position_fix_model(s, fix)
    a = inflation_to_admit(s, r, H, R)
    big = inflate_core(s, a)
    nis = float(r @ np.linalg.solve(H @ big.P @ H.T + R, r))
    assert nis == pytest.approx(chi_square_threshold(0.5, 3), rel=1e-6)
    assert a == pytest.approx((400.0 / chi_square_threshold(0.5, 3) - 0.25), rel=1e-6)  # isotropic: (r^2 / m - R) / P
    assert np.linalg.eigvalsh(big.P).min() >= -1e-12  # still positive semi-definite (the unused VO states are 0)
    assert inflation_to_admit(s, np.array([0.1, 0, 0]), H, R) == 1.0
