"""IMU simulation: inverse kinematics of the truth motion plus noise and biases (paper eq. 1).

True values (planetary rotation neglected, as in the paper):
``f_B = R_BtoG^T (a_G - g_G)`` (specific force) and ``omega_B`` (body rate of B w.r.t. G).
Measurements: ``f~ = f_B + b_a,k + eps_a,k``, ``omega~ = omega_B + b_g,k + eps_g,k`` with
white noise of per-sample sigma ``noise_density * sqrt(rate)``, biases starting from
``N(0, repeatability^2)`` and random-walking with per-step sigma ``random_walk * sqrt(dt)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mlla_graph.config import ImuConfig
from mlla_graph.sim.trajectory import TruthMotion
from mlla_graph.types import ImuSeries


@dataclass(frozen=True, eq=False)
class ImuTruth:
    """The true IMU biases at each sample (for evaluation; estimators never read it)."""

    t_s: np.ndarray  # (N,)
    bias_gyro_radps: np.ndarray  # (N, 3)
    bias_accel_mps2: np.ndarray  # (N, 3)


def imu_times(t_start: float, t_end: float, rate_hz: float) -> np.ndarray:
    """Sample times ``t_start + k / rate`` up to ``t_end`` inclusive (1e-9 s tolerance)."""
    n = math.floor((t_end - t_start) * rate_hz + 1e-9) + 1
    return t_start + np.arange(n) / rate_hz


def true_imu(motion: TruthMotion, t_s: np.ndarray, gravity_G: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Error-free specific force f_B [m/s^2] and angular rate omega_B [rad/s], each (N, 3)."""
    gravity_G = np.asarray(gravity_G, dtype=float)
    f_B = motion.rotation(t_s).inv().apply(motion.acceleration(t_s) - gravity_G)
    return f_B, motion.angular_rate_B(t_s)


def _bias_walk(rng: np.random.Generator, n: int, sigma0: float, sigma_step: float) -> tuple[np.ndarray, np.ndarray]:
    """An initial bias (3,) and its random-walk increments (n - 1, 3), drawn in that order."""
    return sigma0 * rng.standard_normal(3), sigma_step * rng.standard_normal((n - 1, 3))


def simulate_imu(
    motion: TruthMotion,
    cfg: ImuConfig,
    gravity_G: np.ndarray,
    rng: np.random.Generator,
    noise: bool = True,
) -> tuple[ImuSeries, ImuTruth]:
    """IMU samples at ``cfg.rate_hz`` over the whole motion and the true bias series.

    ``noise=False`` gives the exact values with zero biases and draws nothing from
    ``rng``. With noise, draws in this fixed order: gyro initial bias (3), gyro bias
    steps (N-1, 3), accel initial bias (3), accel bias steps (N-1, 3), gyro white noise
    (N, 3), accel white noise (N, 3).
    """
    t = imu_times(motion.t_start, motion.t_end, cfg.rate_hz)
    f_B, omega_B = true_imu(motion, t, gravity_G)
    n = len(t)
    if not noise:
        zeros = np.zeros((n, 3))
        return ImuSeries(t_s=t, accel_mps2=f_B, gyro_radps=omega_B), ImuTruth(t, zeros, zeros.copy())
    sqrt_dt = math.sqrt(1.0 / cfg.rate_hz)
    bg0, bg_steps = _bias_walk(rng, n, cfg.gyro_bias_repeatability_radps, cfg.gyro_bias_random_walk * sqrt_dt)
    ba0, ba_steps = _bias_walk(rng, n, cfg.accel_bias_repeatability_mps2, cfg.accel_bias_random_walk * sqrt_dt)
    bias_gyro = bg0 + np.vstack([np.zeros((1, 3)), np.cumsum(bg_steps, axis=0)])
    bias_accel = ba0 + np.vstack([np.zeros((1, 3)), np.cumsum(ba_steps, axis=0)])
    sqrt_rate = math.sqrt(cfg.rate_hz)
    eps_gyro = cfg.gyro_noise_density * sqrt_rate * rng.standard_normal((n, 3))
    eps_accel = cfg.accel_noise_density * sqrt_rate * rng.standard_normal((n, 3))
    series = ImuSeries(t_s=t, accel_mps2=f_B + bias_accel + eps_accel, gyro_radps=omega_B + bias_gyro + eps_gyro)
    return series, ImuTruth(t, bias_gyro, bias_accel)
