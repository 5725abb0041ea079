"""The estimators' starting state: the truth perturbed by its configured uncertainty."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from mlla_graph.config import ImuConfig, InitialConfig
from mlla_graph.types import InitialState, NavState


def perturb_initial(truth: NavState, cfg: InitialConfig, imu_cfg: ImuConfig, rng: np.random.Generator) -> InitialState:
    """Truth plus N(0, sigma) errors, with zero bias estimates.

    Draws in this order: attitude error (3, a rotation vector in G, applied on the left:
    ``R = Exp(dtheta) R_true``), position error (3), velocity error (3). The bias
    estimates are zero, their sigmas the IMU's bias repeatabilities (the true biases are
    the IMU simulation's initial draws).
    """
    sigma_att = np.asarray(cfg.sigma_att_rad)
    sigma_pos = np.asarray(cfg.sigma_pos_m, dtype=float)
    sigma_vel = np.asarray(cfg.sigma_vel_mps, dtype=float)
    dtheta_G = sigma_att * rng.standard_normal(3)
    dp = sigma_pos * rng.standard_normal(3)
    dv = sigma_vel * rng.standard_normal(3)
    R_BtoG = Rotation.from_rotvec(dtheta_G) * Rotation.from_quat(truth.q_BtoG)
    state = NavState(
        t_s=truth.t_s,
        q_BtoG=R_BtoG.as_quat(canonical=True),
        p_BinG_m=np.asarray(truth.p_BinG_m, dtype=float) + dp,
        v_BinG_mps=np.asarray(truth.v_BinG_mps, dtype=float) + dv,
        bias_gyro_radps=np.zeros(3),
        bias_accel_mps2=np.zeros(3),
    )
    return InitialState(
        state=state,
        sigma_att_rad=sigma_att,
        sigma_pos_m=sigma_pos,
        sigma_vel_mps=sigma_vel,
        sigma_bias_gyro_radps=np.full(3, imu_cfg.gyro_bias_repeatability_radps),
        sigma_bias_accel_mps2=np.full(3, imu_cfg.accel_bias_repeatability_mps2),
    )
