"""EKF propagation: the segment transition matrix against numerical perturbation of the
nominal integration, and covariance symmetry / positive definiteness."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from mlla_graph.estimators.ekf.propagation import ProcessNoise, imu_segment_through
from mlla_graph.estimators.ekf.propagation import propagate as propagate_with_snapshots
from mlla_graph.estimators.ekf.state import DIM, EkfState
from mlla_graph.geometry import exp_so3, log_so3
from mlla_graph.types import ImuSeries

G = np.array([0.0, 0.0, -1.62])


# Test adapters: a plain segment and the propagated state alone.
def imu_segment(imu, t_a, t_b):
    return imu_segment_through(imu, np.array([t_a, t_b]))[:3]


def propagate(*args):
    """The propagated state alone."""
    return propagate_with_snapshots(*args)[0]


def _imu(n=201, rate=200.0, seed=1):
    rng = np.random.default_rng(seed)
    t = np.arange(n) / rate
    w = np.column_stack([0.05 * np.sin(3 * t), 0.04 * np.cos(2 * t), 0.2 + 0.1 * np.sin(t)]) + 1e-3 * rng.normal(size=(n, 3))
    f = np.column_stack([0.3 * np.cos(2 * t), 0.2 * np.sin(3 * t), 1.62 + 0.1 * np.sin(5 * t)])
    return ImuSeries(t, f, w)


def _state(P=None):
    return EkfState(
        t_s=0.0, R_BtoG=exp_so3(np.array([0.05, -0.03, 0.8])), p_BinG=np.array([1.0, 2.0, 0.5]),
        v_BinG=np.array([0.8, 0.3, 0.01]), bias_gyro=np.array([1e-4, -2e-4, 5e-5]),
        bias_accel=np.array([0.01, -0.005, 0.002]), t_clone_s=0.0, R_clone_BtoG=np.eye(3),
        p_clone_BinG=np.zeros(3), P=np.eye(DIM) * 1e-6 if P is None else P,
    )


def _error(a: EkfState, b: EkfState) -> np.ndarray:
    """Error of a relative to b in the filter's convention (attitude in G)."""
    return np.concatenate([log_so3(a.R_BtoG @ b.R_BtoG.T), a.p_BinG - b.p_BinG, a.v_BinG - b.v_BinG,
                           a.bias_gyro - b.bias_gyro, a.bias_accel - b.bias_accel])


def _perturb(s: EkfState, dx: np.ndarray) -> EkfState:
    return replace(s, R_BtoG=exp_so3(dx[0:3]) @ s.R_BtoG, p_BinG=s.p_BinG + dx[3:6], v_BinG=s.v_BinG + dx[6:9],
                   bias_gyro=s.bias_gyro + dx[9:12], bias_accel=s.bias_accel + dx[12:15])


def _phi(s0, t, f, w) -> np.ndarray:
    """The segment transition read back from the covariance: propagation maps the
    core-clone cross-covariance P[core, clone] to Phi P[core, clone], so a unit entry at
    (k, clone slot) returns column k of Phi."""
    Phi = np.zeros((15, 15))
    for k in range(15):
        P0 = np.zeros((DIM, DIM))
        P0[k, 15] = P0[15, k] = 1.0
        Phi[:, k] = propagate(replace(s0, P=P0), t, f, w, ProcessNoise(0, 0, 0, 0), G).P[:15, 15]
    return Phi


def test_transition_matches_numerical_perturbation():
    imu = _imu()
    t, f, w = imu_segment(imu, 0.0, 1.0)
    s0 = _state()
    nominal = propagate(s0, t, f, w, ProcessNoise(0, 0, 0, 0), G)
    Phi = _phi(s0, t, f, w)
    assert not np.allclose(Phi, np.eye(15))
    rng = np.random.default_rng(3)
    scale = np.array([1e-4] * 3 + [1e-2] * 3 + [1e-3] * 3 + [1e-4] * 3 + [1e-3] * 3)
    for group in range(5):  # one state group at a time, so no block hides behind a larger one
        dx = np.zeros(15)
        dx[3 * group : 3 * group + 3] = scale[3 * group : 3 * group + 3] * rng.normal(size=3)
        actual = _error(propagate(_perturb(s0, dx), t, f, w, ProcessNoise(0, 0, 0, 0), G), nominal)
        predicted = Phi @ dx
        # First order: the residual is second order in dx, far below the first-order effect.
        for block in range(5):
            b = slice(3 * block, 3 * block + 3)
            np.testing.assert_allclose(actual[b], predicted[b], rtol=0, atol=1e-3 * np.abs(predicted[b]).max() + 1e-12)


def test_covariance_stays_symmetric_positive_definite():
    """10 s near rest in 1 s steps, with the process noise and without: the covariance stays
    symmetric positive definite, and the noise adds what its random walks give over T = 10 s:
    sigma_g^2 T to the attitude, sigma_a^2 T to the vertical velocity (the accelerometer bias's
    walk sigma_ba^2 T^3 / 3 beside it), sigma_a^2 T^3 / 3 to the position."""
    imu = _imu(n=2001)
    sg, sa, sbg, sba = 1.45e-5, 4.9e-4, 1e-7, 1e-5
    P = []
    for noise in (ProcessNoise(sg, sa, sbg, sba), ProcessNoise(0.0, 0.0, 0.0, 0.0)):
        s = _state(P=np.eye(DIM) * 1e-4)
        for k in range(10):
            t, f, w = imu_segment(imu, s.t_s, s.t_s + 1.0)
            s = propagate(s, t, f, w, noise, G)
        assert s.t_s == pytest.approx(10.0)
        np.testing.assert_array_equal(s.P, s.P.T)
        assert np.linalg.eigvalsh(s.P).min() > 0
        P.append(s.P)
    added, T = np.diag(P[0] - P[1]), 10.0
    np.testing.assert_allclose(added[0:3], sg**2 * T, rtol=0.01)
    assert added[8] == pytest.approx(sa**2 * T + sba**2 * T**3 / 3, rel=0.01)
    np.testing.assert_allclose(added[3:6], sa**2 * T**3 / 3, rtol=0.05)


def test_segment_end_points_interpolated():
    imu = _imu()
    t, f, w = imu_segment(imu, 0.0025, 0.5025)
    assert t[0] == 0.0025 and t[-1] == 0.5025
    np.testing.assert_allclose(f[0], 0.5 * (imu.accel_mps2[0] + imu.accel_mps2[1]))
    assert np.all(np.diff(t) > 0)


def test_recorded_snapshots_equal_propagating_to_each_time():
    """Snapshots read off one pass equal separate propagations to their times; the
    record times become samples even between the IMU's."""
    imu = _imu()
    noise = ProcessNoise(1e-3, 2e-2, 1e-5, 1e-4)
    rng = np.random.default_rng(3)
    A = rng.normal(size=(DIM, DIM)) * 1e-3
    s0 = _state(P=A @ A.T + np.eye(DIM) * 1e-6)
    times = np.array([0.0, 0.2, 0.4525, 0.8, 1.0])  # 0.4525 s falls between two samples
    t, f, w, idx = imu_segment_through(imu, times)
    np.testing.assert_array_equal(t[idx], times)
    end, shots = propagate_with_snapshots(s0, t, f, w, noise, G, idx[1:-1])
    direct = propagate(s0, *imu_segment(imu, 0.0, 1.0), noise, G)
    # The inserted sample refines the trapezoid sums a little.
    np.testing.assert_allclose(end.P, direct.P, rtol=1e-6, atol=1e-11)
    np.testing.assert_allclose(end.p_BinG, direct.p_BinG, atol=1e-9)
    assert [sh.t_s for sh in shots] == list(times[1:-1])
    for sh in shots:
        to_it = propagate(s0, *imu_segment(imu, 0.0, sh.t_s), noise, G)
        np.testing.assert_allclose(sh.p_BinG, to_it.p_BinG, atol=1e-12)
        np.testing.assert_allclose(sh.R_BtoG, to_it.R_BtoG, atol=1e-12)
        np.testing.assert_allclose(sh.cov_pos, to_it.P[3:6, 3:6], rtol=1e-7, atol=1e-15)
        np.testing.assert_allclose(sh.cov_att, to_it.P[0:3, 0:3], rtol=1e-7, atol=1e-15)
    # A zero-length segment moves nothing; its snapshot is the state itself.
    same, (shot,) = propagate_with_snapshots(s0, np.array([0.0, 0.0]), f[:2], w[:2], noise, G, [1])
    np.testing.assert_array_equal(same.P, s0.P)
    np.testing.assert_array_equal(shot.p_BinG, s0.p_BinG)
    np.testing.assert_array_equal(shot.cov_pos, s0.P[3:6, 3:6])
