"""The EKF state as data: nominal values, one stochastic clone, and the error covariance.

Error state (21): OpenVINS order [theta, p, v, b_g, b_a] (15) then the clone [theta_c, p_c]
(6). Attitude errors are rotation vectors in G: R_BtoG = Exp(dtheta) R_hat (the same
convention as the initial attitude sigmas); all other errors are additive.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from mlla_graph.geometry import exp_so3, quat_to_matrix
from mlla_graph.types import InitialState

TH, P, V, BG, BA = slice(0, 3), slice(3, 6), slice(6, 9), slice(9, 12), slice(12, 15)
CTH, CP = slice(15, 18), slice(18, 21)
CORE = slice(0, 15)
POSE = np.r_[0:3, 3:6]
CLONE = np.r_[15:18, 18:21]
DIM = 21


@dataclass(frozen=True, eq=False)
class EkfState:
    t_s: float
    R_BtoG: np.ndarray
    p_BinG: np.ndarray
    v_BinG: np.ndarray
    bias_gyro: np.ndarray
    bias_accel: np.ndarray
    t_clone_s: float
    R_clone_BtoG: np.ndarray
    p_clone_BinG: np.ndarray
    P: np.ndarray  # (21, 21)


def initial_state(init: InitialState) -> EkfState:
    """Filter start from the run's initial state and its sigmas; the clone is the start pose."""
    x0 = init.state
    sig = np.concatenate(
        [init.sigma_att_rad, init.sigma_pos_m, init.sigma_vel_mps, init.sigma_bias_gyro_radps, init.sigma_bias_accel_mps2]
    )
    P = np.zeros((DIM, DIM))
    P[CORE, CORE] = np.diag(sig**2)
    R0 = quat_to_matrix(x0.q_BtoG)
    s = EkfState(
        t_s=x0.t_s, R_BtoG=R0, p_BinG=np.array(x0.p_BinG_m, float), v_BinG=np.array(x0.v_BinG_mps, float),
        bias_gyro=np.array(x0.bias_gyro_radps, float), bias_accel=np.array(x0.bias_accel_mps2, float),
        t_clone_s=x0.t_s, R_clone_BtoG=R0, p_clone_BinG=np.array(x0.p_BinG_m, float), P=P,
    )
    return clone_pose(s)


def clone_pose(s: EkfState) -> EkfState:
    """Stochastic cloning: the clone becomes the current pose, with its correlations."""
    P = s.P.copy()
    P[CLONE, :] = P[POSE, :]
    P[:, CLONE] = P[:, POSE]
    return replace(s, t_clone_s=s.t_s, R_clone_BtoG=s.R_BtoG, p_clone_BinG=s.p_BinG.copy(), P=P)


def inject(s: EkfState, dx: np.ndarray, P_new: np.ndarray) -> EkfState:
    """Apply an error-state correction to the nominal state."""
    return replace(
        s,
        R_BtoG=exp_so3(dx[TH]) @ s.R_BtoG,
        p_BinG=s.p_BinG + dx[P],
        v_BinG=s.v_BinG + dx[V],
        bias_gyro=s.bias_gyro + dx[BG],
        bias_accel=s.bias_accel + dx[BA],
        R_clone_BtoG=exp_so3(dx[CTH]) @ s.R_clone_BtoG,
        p_clone_BinG=s.p_clone_BinG + dx[CP],
        P=0.5 * (P_new + P_new.T),
    )
