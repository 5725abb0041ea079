"""IMU propagation of the EKF: nominal state and error covariance over a segment of samples.

The nominal state is integrated by ``strapdown.integrate`` (the same scheme as dead
reckoning). The error-state transition over the whole segment is the exact
solution of the linear time-varying error dynamics with the attitude error in G,

    dtheta' = -R db_g,   dp' = dv,   dv' = -[s]x dtheta - R db_a,   db' = 0,

(s = R (f - b_a), the specific force in G), which needs only cumulative sums over the
segment, so a segment of n samples costs one vectorised pass instead of n 15x15 products.
This is why the filter keeps its own propagation instead of GTSAM's preintegration, whose
Python wrapper does not expose the bias Jacobians the transition needs.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from mlla_graph.estimators.ekf.state import BA, BG, CORE, DIM, P, TH, V, EkfState
from mlla_graph.geometry import skew, skew_batch
from mlla_graph.strapdown import integrate
from mlla_graph.types import ImuSeries


@dataclass(frozen=True)
class ProcessNoise:
    """Continuous-time noise densities of the filter's process model: the IMU's, and the
    random walk of the landmark states."""

    gyro: float  # rad/s/sqrt(Hz)
    accel: float  # m/s^2/sqrt(Hz)
    gyro_bias_rw: float  # rad/s^2/sqrt(Hz)
    accel_bias_rw: float  # m/s^3/sqrt(Hz)
    landmark_rw: float = 0.0  # m/sqrt(s), on each landmark state


def imu_segment(imu: ImuSeries, t_a: float, t_b: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Sample times in [t_a, t_b] with both ends, and the measurements there (linear
    interpolation at the ends when they fall between samples)."""
    i0 = int(np.searchsorted(imu.t_s, t_a, side="right"))
    i1 = int(np.searchsorted(imu.t_s, t_b, side="left"))
    t = np.concatenate([[t_a], imu.t_s[i0:i1], [t_b]])
    j0, j1 = max(i0 - 1, 0), min(i1 + 1, len(imu.t_s))
    tt = imu.t_s[j0:j1]
    f = np.column_stack([np.interp(t, tt, imu.accel_mps2[j0:j1, k]) for k in range(3)])
    w = np.column_stack([np.interp(t, tt, imu.gyro_radps[j0:j1, k]) for k in range(3)])
    return t, f, w


def propagate(s: EkfState, t: np.ndarray, f: np.ndarray, w: np.ndarray, noise: ProcessNoise, gravity_G: np.ndarray) -> EkfState:
    """Propagate state and covariance over sample times ``t`` (from ``s.t_s``) with the
    specific forces ``f`` and angular rates ``w`` at those times."""
    dt = np.diff(t)
    if len(dt) == 0 or dt.sum() <= 0:
        return replace(s, t_s=float(t[-1]))
    nom = integrate(t, w, f, s.R_BtoG, s.p_BinG, s.v_BinG, s.bias_gyro, s.bias_accel, gravity_G)
    T = float(dt.sum())

    # Transition of the 15 core error states, trapezoidal sums over the segment's steps.
    dt3 = dt[:, None, None]
    Rdt = 0.5 * (nom.R_BtoG[:-1] + nom.R_BtoG[1:]) * dt3
    s_G = 0.5 * (nom.f_G_mps2[:-1] + nom.f_G_mps2[1:])
    S_R = np.concatenate([np.zeros((1, 3, 3)), np.cumsum(Rdt, axis=0)])  # int R dt up to each sample
    S_R_mid = S_R[:-1] + 0.5 * Rdt
    sdt = s_G * dt[:, None]
    C_s = np.vstack([np.zeros(3), np.cumsum(sdt, axis=0)])[:-1]
    vbg_step = np.einsum("kij,kjl->kil", skew_batch(s_G), S_R_mid) * dt3
    V_bg = np.concatenate([np.zeros((1, 3, 3)), np.cumsum(vbg_step, axis=0)])[:-1]
    Phi = np.eye(15)
    Phi[TH, BG] = -S_R[-1]
    Phi[V, TH] = -skew(sdt.sum(axis=0))
    Phi[V, BG] = V_bg[-1] + vbg_step[-1]
    Phi[V, BA] = -S_R[-1]
    Phi[P, V] = T * np.eye(3)
    Phi[P, TH] = -skew((C_s * dt[:, None] + 0.5 * sdt * dt[:, None]).sum(axis=0))
    Phi[P, BG] = (V_bg * dt3 + 0.5 * vbg_step * dt3).sum(axis=0)
    Phi[P, BA] = -(S_R[:-1] * dt3 + 0.5 * Rdt * dt3).sum(axis=0)

    qa, qg = noise.accel**2, noise.gyro**2
    Q = np.zeros((15, 15))
    Q[TH, TH] = qg * T * np.eye(3)
    Q[V, V] = qa * T * np.eye(3)
    Q[P, P] = qa * T**3 / 3.0 * np.eye(3)
    Q[P, V] = Q[V, P] = qa * T**2 / 2.0 * np.eye(3)
    Q[BG, BG] = noise.gyro_bias_rw**2 * T * np.eye(3)
    Q[BA, BA] = noise.accel_bias_rw**2 * T * np.eye(3)

    Pm = s.P.copy()
    Pm[CORE, CORE] = Phi @ s.P[CORE, CORE] @ Phi.T + Q
    if noise.landmark_rw > 0 and len(Pm) > DIM:
        idx = np.arange(DIM, len(Pm))
        Pm[idx, idx] += noise.landmark_rw**2 * T
    Pm[CORE, 15:] = Phi @ s.P[CORE, 15:]
    Pm[15:, CORE] = Pm[CORE, 15:].T
    return replace(
        s, t_s=float(t[-1]), R_BtoG=nom.R_BtoG[-1], v_BinG=nom.v_BinG_mps[-1], p_BinG=nom.p_BinG_m[-1],
        P=0.5 * (Pm + Pm.T),
    )
