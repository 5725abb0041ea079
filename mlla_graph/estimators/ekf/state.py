"""The EKF state as data: nominal values, one stochastic clone, and the error covariance.

Error state: OpenVINS order [theta, p, v, b_g, b_a] (15), the clone [theta_c, p_c] (6),
the visual odometry's calibration [scale error, heading bias] (2: the VO's translation is
``(1 + s) R_z(psi)`` times the true one, an odometer scale factor and boresight; constant,
observable from the IMU in turns, and better once absolute fixes pin the path), then 3 per
map landmark held in the state (its position error, prior Sigma_map of eq. 9), as OpenVINS
keeps SLAM features. A landmark's map error is the same at every sighting, so
repeated fixes on it are correlated; carrying it as a state counts it once instead of
once per frame. Attitude errors are rotation vectors in G: R_BtoG = Exp(dtheta) R_hat
(the same convention as the initial attitude sigmas); all other errors are additive.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from mlla_graph.geometry import exp_so3, quat_to_matrix
from mlla_graph.types import InitialState

TH, POS, V, BG, BA = slice(0, 3), slice(3, 6), slice(6, 9), slice(9, 12), slice(12, 15)
CTH, CP = slice(15, 18), slice(18, 21)
VS, VH = 21, 22  # VO scale error [-], VO heading bias [rad]
CORE = slice(0, 15)
POSE = np.r_[0:3, 3:6]
CLONE = np.r_[15:18, 18:21]
DIM = 23  # without landmarks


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
    P: np.ndarray  # (23 + 3 L, 23 + 3 L)
    vo_scale: float = 0.0
    vo_heading_rad: float = 0.0
    landmark_ids: tuple[int, ...] = ()
    landmark_pos: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))  # (L, 3) estimates in G
    landmark_seen_s: np.ndarray = field(default_factory=lambda: np.zeros(0))  # (L,) last sighting
    # Landmarks marginalised out: their map error is in the state's history, correlated
    # with it in a way the filter no longer holds, so they are not added again.
    retired_ids: frozenset[int] = frozenset()


def initial_state(init: InitialState, vo_scale_sigma: float = 0.0, vo_heading_sigma_rad: float = 0.0) -> EkfState:
    """Filter start from the run's initial state and its sigmas; the clone is the start
    pose; the VO calibration starts at zero with the given sigmas (0: held at zero)."""
    x0 = init.state
    sig = np.concatenate(
        [init.sigma_att_rad, init.sigma_pos_m, init.sigma_vel_mps, init.sigma_bias_gyro_radps, init.sigma_bias_accel_mps2]
    )
    P = np.zeros((DIM, DIM))
    P[CORE, CORE] = np.diag(sig**2)
    P[VS, VS], P[VH, VH] = vo_scale_sigma**2, vo_heading_sigma_rad**2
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
        p_BinG=s.p_BinG + dx[POS],
        v_BinG=s.v_BinG + dx[V],
        bias_gyro=s.bias_gyro + dx[BG],
        bias_accel=s.bias_accel + dx[BA],
        R_clone_BtoG=exp_so3(dx[CTH]) @ s.R_clone_BtoG,
        p_clone_BinG=s.p_clone_BinG + dx[CP],
        vo_scale=s.vo_scale + float(dx[VS]),
        vo_heading_rad=s.vo_heading_rad + float(dx[VH]),
        landmark_pos=s.landmark_pos + dx[DIM:].reshape(-1, 3),
        P=0.5 * (P_new + P_new.T),
    )


def add_landmarks(s: EkfState, ids: list[int], p_map_G: np.ndarray, cov: np.ndarray) -> EkfState:
    """Append map landmarks at their map positions, uncorrelated, with covariance ``cov``:
    Sigma_map (3, 3) for all, or one (k, 3, 3) for each."""
    if not ids:
        return s
    n, k = s.P.shape[0], 3 * len(ids)
    P = np.zeros((n + k, n + k))
    P[:n, :n] = s.P
    for i, c in enumerate(np.broadcast_to(cov, (len(ids), 3, 3))):
        P[n + 3 * i : n + 3 * i + 3, n + 3 * i : n + 3 * i + 3] = c
    return replace(
        s,
        landmark_ids=s.landmark_ids + tuple(int(i) for i in ids),
        landmark_pos=np.vstack([s.landmark_pos, np.asarray(p_map_G, dtype=float).reshape(-1, 3)]),
        landmark_seen_s=np.concatenate([s.landmark_seen_s, np.full(len(ids), s.t_s)]),
        P=P,
    )


def keep_landmarks(s: EkfState, keep: np.ndarray, retire: bool = False) -> EkfState:
    """Marginalise the landmarks where ``keep`` is False (drop their rows and columns);
    with ``retire`` they join ``retired_ids``."""
    keep = np.asarray(keep, dtype=bool)
    if keep.all():
        return s
    kept = np.flatnonzero(keep)
    rows = np.concatenate([np.arange(DIM), (DIM + 3 * kept[:, None] + np.arange(3)).ravel()]).astype(int)
    dropped = (i for i, k in zip(s.landmark_ids, keep) if not k)
    return replace(
        s,
        retired_ids=s.retired_ids.union(dropped) if retire else s.retired_ids,
        landmark_ids=tuple(i for i, k in zip(s.landmark_ids, keep) if k),
        landmark_pos=s.landmark_pos[keep],
        landmark_seen_s=s.landmark_seen_s[keep],
        P=s.P[np.ix_(rows, rows)],
    )
