"""IMU propagation of the EKF: nominal state and error covariance over a segment of samples.

The nominal state is integrated by ``strapdown.integrate`` (the same scheme as dead
reckoning). The error-state transition over the whole segment is the exact
solution of the linear time-varying error dynamics with the attitude error in G,

    dtheta' = -R db_g,   dp' = dv,   dv' = -[s]x dtheta - R db_a,   db' = 0,

(s = R (f - b_a), the specific force in G), which needs only cumulative sums over the
segment, so a segment of n samples costs one vectorised pass instead of n 15x15 products.
This is why the filter keeps its own propagation instead of GTSAM's preintegration, whose
Python wrapper does not expose the bias Jacobians the transition needs.

The process noise Q of a segment is that of constant-rate white noise over its length T
(attitude, velocity, position, biases); it leaves out the second-order couplings (gyro
noise into velocity through the specific force, bias random walk into attitude), ~1 % of
the attitude sigma after 244 s of IMU alone, and ~1e-5 m in the estimates against
stopping at every 0.2 s frame.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import NamedTuple

import numpy as np

from mlla_graph.estimators.ekf.state import BA, BG, CORE, DIM, POS, TH, EkfState, V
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


def imu_segment_through(imu: ImuSeries, times: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """IMU sample times from ``times[0]`` to ``times[-1]`` (ascending) with every one of
    ``times`` a sample, the measurements there (linear interpolation where a time falls
    between two samples), and the index of each of ``times`` in the sample times."""
    t_a, t_b = float(times[0]), float(times[-1])
    i0 = int(np.searchsorted(imu.t_s, t_a, side="right"))
    i1 = int(np.searchsorted(imu.t_s, t_b, side="left"))
    inner = imu.t_s[i0:i1]
    t = np.union1d(inner, times)
    j0, j1 = max(i0 - 1, 0), min(i1 + 1, len(imu.t_s))
    tt = imu.t_s[j0:j1]
    f = np.column_stack([np.interp(t, tt, imu.accel_mps2[j0:j1, k]) for k in range(3)])
    w = np.column_stack([np.interp(t, tt, imu.gyro_radps[j0:j1, k]) for k in range(3)])
    return t, f, w, np.searchsorted(t, times)


@dataclass(frozen=True)
class Snapshot:
    """The recorded part of the state at one time: nominal values and the position and
    attitude covariances."""

    t_s: float
    R_BtoG: np.ndarray
    p_BinG: np.ndarray
    v_BinG: np.ndarray
    bias_gyro: np.ndarray
    bias_accel: np.ndarray
    cov_pos: np.ndarray
    cov_att: np.ndarray

    @classmethod
    def of(cls, s: EkfState) -> "Snapshot":
        return cls(s.t_s, s.R_BtoG, s.p_BinG, s.v_BinG, s.bias_gyro, s.bias_accel, s.P[POS, POS], s.P[TH, TH])


def propagate(
    s: EkfState, t: np.ndarray, f: np.ndarray, w: np.ndarray, noise: ProcessNoise, gravity_G: np.ndarray,
    record_at: tuple[int, ...] | np.ndarray = (),
) -> tuple[EkfState, list[Snapshot]]:
    """Propagate state and covariance over sample times ``t`` (from ``s.t_s``) with the
    specific forces ``f`` and angular rates ``w`` at those times; also snapshots at the
    sample indices ``record_at`` inside the segment, from the same pass: the transition to
    any sample is read off the cumulative sums, so recording frames between updates costs
    no propagation of its own."""
    dt = np.diff(t)
    if len(dt) == 0 or dt.sum() <= 0:
        return replace(s, t_s=float(t[-1])), [replace(Snapshot.of(s), t_s=float(t[k])) for k in record_at]
    nom = integrate(t, w, f, s.R_BtoG, s.p_BinG, s.v_BinG, s.bias_gyro, s.bias_accel, gravity_G)
    cum = _cumulative(dt, nom)
    P_core = s.P[CORE, CORE]
    shots = []
    for k in record_at:
        Phi, Q = _transition(cum, int(k), noise)
        Pk = Phi @ P_core @ Phi.T + Q
        shots.append(
            Snapshot(float(t[k]), nom.R_BtoG[k], nom.p_BinG_m[k], nom.v_BinG_mps[k], s.bias_gyro, s.bias_accel,
                     Pk[POS, POS], Pk[TH, TH])
        )
    Phi, Q = _transition(cum, len(dt), noise)
    T = cum.T[-1]
    Pm = s.P.copy()
    Pm[CORE, CORE] = Phi @ P_core @ Phi.T + Q
    if noise.landmark_rw > 0 and len(Pm) > DIM:
        idx = np.arange(DIM, len(Pm))
        Pm[idx, idx] += noise.landmark_rw**2 * T
    Pm[CORE, 15:] = Phi @ s.P[CORE, 15:]
    Pm[15:, CORE] = Pm[CORE, 15:].T
    state = replace(
        s, t_s=float(t[-1]), R_BtoG=nom.R_BtoG[-1], v_BinG=nom.v_BinG_mps[-1], p_BinG=nom.p_BinG_m[-1],
        P=0.5 * (Pm + Pm.T),
    )
    return state, shots


class _Cumulative(NamedTuple):
    """Sums over the segment's first k steps (index k, 0..n) of the transition's terms,
    trapezoidal per step."""

    T: np.ndarray  # elapsed time
    S_R: np.ndarray  # int R dt
    C_s: np.ndarray  # int s dt (s = R (f - b_a), specific force in G)
    V_bg: np.ndarray  # velocity's bias-gyro term
    P_th: np.ndarray  # position's attitude term (before the skew)
    P_bg: np.ndarray  # position's bias-gyro term
    P_ba: np.ndarray  # position's bias-accel term (before the sign)


def _cumulative(dt: np.ndarray, nom) -> _Cumulative:
    dt3 = dt[:, None, None]
    Rdt = 0.5 * (nom.R_BtoG[:-1] + nom.R_BtoG[1:]) * dt3
    s_G = 0.5 * (nom.f_G_mps2[:-1] + nom.f_G_mps2[1:])
    sdt = s_G * dt[:, None]
    S_R = _with_zero(np.cumsum(Rdt, axis=0))
    C_s = _with_zero(np.cumsum(sdt, axis=0))
    vbg_step = np.einsum("kij,kjl->kil", skew_batch(s_G), S_R[:-1] + 0.5 * Rdt) * dt3
    V_bg = _with_zero(np.cumsum(vbg_step, axis=0))
    return _Cumulative(
        T=_with_zero(np.cumsum(dt)),
        S_R=S_R,
        C_s=C_s,
        V_bg=V_bg,
        P_th=_with_zero(np.cumsum(C_s[:-1] * dt[:, None] + 0.5 * sdt * dt[:, None], axis=0)),
        P_bg=_with_zero(np.cumsum(V_bg[:-1] * dt3 + 0.5 * vbg_step * dt3, axis=0)),
        P_ba=_with_zero(np.cumsum(S_R[:-1] * dt3 + 0.5 * Rdt * dt3, axis=0)),
    )


def _with_zero(a: np.ndarray) -> np.ndarray:
    return np.concatenate([np.zeros((1,) + a.shape[1:]), a])


def _transition(c: _Cumulative, k: int, noise: ProcessNoise) -> tuple[np.ndarray, np.ndarray]:
    """Transition and process noise of the 15 core error states over the first k steps."""
    T = float(c.T[k])
    Phi = np.eye(15)
    Phi[TH, BG] = -c.S_R[k]
    Phi[V, TH] = -skew(c.C_s[k])
    Phi[V, BG] = c.V_bg[k]
    Phi[V, BA] = -c.S_R[k]
    Phi[POS, V] = T * np.eye(3)
    Phi[POS, TH] = -skew(c.P_th[k])
    Phi[POS, BG] = c.P_bg[k]
    Phi[POS, BA] = -c.P_ba[k]
    qa, qg = noise.accel**2, noise.gyro**2
    Q = np.zeros((15, 15))
    Q[TH, TH] = qg * T * np.eye(3)
    Q[V, V] = qa * T * np.eye(3)
    Q[POS, POS] = qa * T**3 / 3.0 * np.eye(3)
    Q[POS, V] = Q[V, POS] = qa * T**2 / 2.0 * np.eye(3)
    Q[BG, BG] = noise.gyro_bias_rw**2 * T * np.eye(3)
    Q[BA, BA] = noise.accel_bias_rw**2 * T * np.eye(3)
    return Phi, Q
