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


_JITTER_CLIP = 0.45  # largest offset of a sample from its slot [1 / rate]: keeps the order


def sample_times(t_start: float, t_end: float, cfg: ImuConfig, rng: np.random.Generator | None) -> np.ndarray:
    """Sample times over ``[t_start, t_end]``, irregular as ``cfg`` asks (``rng``: the
    "imu_timing" stream).

    Regular (``imu_times``) when ``cfg.regular_sampling``, and then nothing is drawn
    (``rng`` may be None). Otherwise draws, for every nominal slot, an offset (standard
    normal, scaled by the jitter and clipped to +-0.45 / rate) and a dropout uniform, in
    that order. A slot is dropped when its uniform is below ``dropout_fraction`` unless
    the slot before it is; the first sample stays at ``t_start`` and samples past ``t_end``
    are dropped. Times strictly increase; intervals lie in (0.1, 2.9) / rate. The samples
    are taken at these times (the truth is sampled there): irregular, not mis-stamped.
    """
    t = imu_times(t_start, t_end, cfg.rate_hz)
    if cfg.regular_sampling:
        return t
    if rng is None:
        raise ValueError("irregular IMU sampling needs a random generator (the imu_timing stream)")
    clip = _JITTER_CLIP / cfg.rate_hz
    offsets = np.clip(cfg.timing_jitter_s * rng.standard_normal(len(t)), -clip, clip)
    dropped = rng.random(len(t)) < cfg.dropout_fraction
    dropped[1:] &= ~dropped[:-1]
    offsets[0], dropped[0] = 0.0, False
    t = t + offsets
    return t[~dropped & (t <= t_end)]


def true_imu(motion: TruthMotion, t_s: np.ndarray, gravity_G: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Error-free specific force f_B [m/s^2] and angular rate omega_B [rad/s], each (N, 3)."""
    gravity_G = np.asarray(gravity_G, dtype=float)
    f_B = motion.rotation(t_s).inv().apply(motion.acceleration(t_s) - gravity_G)
    return f_B, motion.angular_rate_B(t_s)


def _bias_walk(rng: np.random.Generator, n: int, sigma0: float, sigma_step) -> tuple[np.ndarray, np.ndarray]:
    """An initial bias (3,) and its random-walk increments (n - 1, 3), drawn in that order
    (``sigma_step``: a scalar, or (n - 1, 1) per interval)."""
    return sigma0 * rng.standard_normal(3), sigma_step * rng.standard_normal((n - 1, 3))


def simulate_imu(
    motion: TruthMotion,
    cfg: ImuConfig,
    gravity_G: np.ndarray,
    rng: np.random.Generator,
    noise: bool = True,
    timing_rng: np.random.Generator | None = None,
) -> tuple[ImuSeries, ImuTruth]:
    """IMU samples over the whole motion and the true bias series.

    The sample times are ``sample_times`` drawn from ``timing_rng`` (needed only when the
    config asks for irregular sampling). ``noise=False`` gives the exact values with zero
    biases and draws nothing from ``rng``. With noise, draws in this fixed order: gyro
    initial bias (3), gyro bias steps (N-1, 3), accel initial bias (3), accel bias steps
    (N-1, 3), gyro white noise (N, 3), accel white noise (N, 3). A bias step's sigma is
    ``random_walk * sqrt(interval)``; the white noise of every sample is that of the
    nominal rate, ``density * sqrt(rate_hz)`` (the sensor's output filter does not change
    when a sample arrives late or its neighbour is dropped).
    """
    t = sample_times(motion.t_start, motion.t_end, cfg, timing_rng)
    f_B, omega_B = true_imu(motion, t, gravity_G)
    n = len(t)
    if not noise:
        zeros = np.zeros((n, 3))
        return ImuSeries(t_s=t, accel_mps2=f_B, gyro_radps=omega_B), ImuTruth(t, zeros, zeros.copy())
    sqrt_dt = math.sqrt(1.0 / cfg.rate_hz) if cfg.regular_sampling else np.sqrt(np.diff(t))[:, None]
    bg0, bg_steps = _bias_walk(rng, n, cfg.gyro_bias_repeatability_radps, cfg.gyro_bias_random_walk * sqrt_dt)
    ba0, ba_steps = _bias_walk(rng, n, cfg.accel_bias_repeatability_mps2, cfg.accel_bias_random_walk * sqrt_dt)
    bias_gyro = bg0 + np.vstack([np.zeros((1, 3)), np.cumsum(bg_steps, axis=0)])
    bias_accel = ba0 + np.vstack([np.zeros((1, 3)), np.cumsum(ba_steps, axis=0)])
    sqrt_rate = math.sqrt(cfg.rate_hz)
    eps_gyro = cfg.gyro_noise_density * sqrt_rate * rng.standard_normal((n, 3))
    eps_accel = cfg.accel_noise_density * sqrt_rate * rng.standard_normal((n, 3))
    series = ImuSeries(t_s=t, accel_mps2=f_B + bias_accel + eps_accel, gyro_radps=omega_B + bias_gyro + eps_gyro)
    return series, ImuTruth(t, bias_gyro, bias_accel)
