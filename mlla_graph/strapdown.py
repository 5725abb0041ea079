"""Strapdown inertial mechanisation in G (planetary rotation neglected), pure functions.

Each step from t_k to t_k+1 uses the two IMU samples that bound it, bias-corrected with the
state's bias estimates (held constant over a segment):

* attitude: ``R_k+1 = R_k Exp(phi)`` with ``phi = (w_k + w_k+1) dt / 2 + (w_k x w_k+1) dt^2 / 12``
  (midpoint rate plus the two-sample coning term: exact to third order for a linearly
  varying rate), using the exact SO(3) exponential;
* velocity and position: acceleration in G, ``a = R f + g``, taken as linear between
  ``a_k`` (with R_k) and ``a_k+1`` (with R_k+1): ``v_k+1 = v_k + (a_k + a_k+1) dt / 2``,
  ``p_k+1 = p_k + v_k dt + (2 a_k + a_k+1) dt^2 / 6`` (exact for linear acceleration).

Gravity is always an argument (``Config.gravity_mps2``), never a constant here.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from scipy.spatial.transform import Rotation

from mlla_graph.types import ImuSeries, NavState, Trajectory

_TIME_TOL_S = 1e-9


def attitude_increment(gyro_k_radps: np.ndarray, gyro_k1_radps: np.ndarray, dt_s) -> np.ndarray:
    """Rotation vector of R_k^T R_k+1 from two bias-corrected gyro samples (..., 3) [rad].

    Vectorised over leading axes; ``dt_s`` is a scalar or has the leading shape.
    """
    dt = np.asarray(dt_s, dtype=float)[..., None]
    return 0.5 * (gyro_k_radps + gyro_k1_radps) * dt + np.cross(gyro_k_radps, gyro_k1_radps) * (dt * dt / 12.0)


class Integration(NamedTuple):
    """Nominal states at every sample time of an integrated segment."""

    R_BtoG: np.ndarray  # (n, 3, 3)
    p_BinG_m: np.ndarray  # (n, 3)
    v_BinG_mps: np.ndarray  # (n, 3)
    f_G_mps2: np.ndarray  # (n, 3) bias-corrected specific force rotated into G


def integrate(
    t_s: np.ndarray,
    gyro_radps: np.ndarray,
    accel_mps2: np.ndarray,
    R0_BtoG: np.ndarray,
    p0_BinG_m: np.ndarray,
    v0_BinG_mps: np.ndarray,
    bias_gyro_radps: np.ndarray,
    bias_accel_mps2: np.ndarray,
    gravity: np.ndarray,
) -> Integration:
    """Integrate samples at times ``t_s`` (n) from the state at ``t_s[0]`` with constant
    bias estimates. The attitude increments, the rotation of the specific force into G
    and the velocity and position sums are vectorised; only the chain of attitude
    products is a loop."""
    t = np.asarray(t_s, dtype=float)
    g_G = np.asarray(gravity, dtype=float)
    dt = np.diff(t)
    w = gyro_radps - bias_gyro_radps
    f = accel_mps2 - bias_accel_mps2
    dR = Rotation.from_rotvec(attitude_increment(w[:-1], w[1:], dt)).as_matrix()
    R = np.empty((len(t), 3, 3))
    R[0] = R0_BtoG
    matmul = np.matmul
    for R_k, dR_k, R_next in zip(R[:-1], dR, R[1:]):  # R[k + 1] = R[k] @ dR[k], written in place
        matmul(R_k, dR_k, out=R_next)
    f_G = np.einsum("nij,nj->ni", R, f)
    a = f_G + g_G
    v = np.empty_like(a)
    v[0] = v0_BinG_mps
    np.cumsum(0.5 * dt[:, None] * (a[:-1] + a[1:]), axis=0, out=v[1:])
    v[1:] += v0_BinG_mps
    p = np.empty_like(a)
    p[0] = p0_BinG_m
    dt2 = (dt * dt / 6.0)[:, None]
    np.cumsum(v[:-1] * dt[:, None] + (2.0 * a[:-1] + a[1:]) * dt2, axis=0, out=p[1:])
    p[1:] += p0_BinG_m
    return Integration(R, p, v, f_G)


def dead_reckon(imu: ImuSeries, x0: NavState, gravity: np.ndarray) -> Trajectory:
    """Integrate the whole series from ``x0`` (at the first sample's time)."""
    t = np.asarray(imu.t_s, dtype=float)
    if len(t) == 0 or abs(x0.t_s - t[0]) > _TIME_TOL_S:
        raise ValueError(f"x0 at {x0.t_s!r} s must be at the first IMU sample ({t[0] if len(t) else None!r} s)")
    out = integrate(
        t, imu.gyro_radps, imu.accel_mps2, Rotation.from_quat(x0.q_BtoG).as_matrix(), x0.p_BinG_m, x0.v_BinG_mps,
        x0.bias_gyro_radps, x0.bias_accel_mps2, gravity,
    )
    return Trajectory(
        t_s=t, p_BinG_m=out.p_BinG_m, q_BtoG=Rotation.from_matrix(out.R_BtoG).as_quat(canonical=True),
        v_BinG_mps=out.v_BinG_mps,
    )
