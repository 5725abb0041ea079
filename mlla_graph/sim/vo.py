"""Visual odometry between keyframes: true relative pose plus distance-dependent noise.

Stands in for the VINS/SLAM visual front end. Between keyframes k and k+1 (frames B0, B1)
the true relative pose is ``R_B1toB0 = R_B0toG^T R_B1toG``, ``p_B1inB0 = R_B0toG^T (p1 - p0)``.
The measurement is ``T_meas = T_true * Exp(xi)`` with ``xi = [dtheta, dp]`` in B0 (GTSAM's
Pose3 tangent, rotation first) and per-axis sigmas that grow with the distance d travelled
between the keyframes: ``rot_sigma_floor + rot_sigma_per_m * d`` and
``trans_sigma_floor + trans_sigma_per_m * d``; ``cov`` is the diagonal of their squares.

Real visual odometry drifts mostly through systematic errors, which no amount of averaging
removes: a relative scale error and a bias of the translation direction about body z
(``scale_error``, ``heading_error_deg``) are applied to the true translation before the
noise. They are not in ``cov`` (a front end does not know its own bias), so they are what
makes the VINS/SLAM baselines drift linearly with distance, as in the paper's Table 3.
"""

from __future__ import annotations

import math

import gtsam
import numpy as np
from scipy.spatial.transform import Rotation

from mlla_graph.config import VoConfig
from mlla_graph.sim.trajectory import TruthMotion
from mlla_graph.types import VoMeasurement

_TIME_TOL_S = 1e-9
_GAUSS_NODES = 8  # Gauss-Legendre nodes per keyframe interval for the path length


def keyframe_times(t_start: float, t_end: float, cfg: VoConfig) -> np.ndarray:
    """Keyframes every ``keyframe_interval_s`` from ``t_start`` up to ``t_end`` inclusive."""
    n = math.floor((t_end - t_start) / cfg.keyframe_interval_s + _TIME_TOL_S) + 1
    return t_start + cfg.keyframe_interval_s * np.arange(n)


def distance_travelled(motion: TruthMotion, t0_s: np.ndarray, t1_s: np.ndarray) -> np.ndarray:
    """Path length of B between each pair of times (N,) [m] (Gauss-Legendre on the speed)."""
    t0_s, t1_s = np.asarray(t0_s, float), np.asarray(t1_s, float)
    x, w = np.polynomial.legendre.leggauss(_GAUSS_NODES)
    half = 0.5 * (t1_s - t0_s)[:, None]
    t = (0.5 * (t0_s + t1_s))[:, None] + half * x
    speed = np.linalg.norm(motion.velocity(t.ravel()), axis=1).reshape(t.shape)
    return (half * w * speed).sum(axis=1)


def vo_sigmas(distance_m: np.ndarray, cfg: VoConfig) -> tuple[np.ndarray, np.ndarray]:
    """Per-axis rotation [rad] and translation [m] sigmas for the distances travelled (N,)."""
    d = np.asarray(distance_m, dtype=float)
    return cfg.rot_sigma_floor_rad + cfg.rot_sigma_rad_per_m * d, cfg.trans_sigma_floor_m + cfg.trans_sigma_per_m * d


def simulate_vo(
    motion: TruthMotion, times: np.ndarray, cfg: VoConfig, rng: np.random.Generator, noise: bool = True
) -> list[VoMeasurement]:
    """One relative-pose measurement per consecutive pair of keyframe ``times``.

    Draws one (N-1, 6) standard-normal array (rows: dtheta_x, _y, _z, dp_x, _y, _z) when
    ``noise``; ``noise=False`` returns the true relative poses (no systematic errors either,
    with the same ``cov``) and draws nothing.
    """
    times = np.asarray(times, dtype=float)
    if times.ndim != 1 or len(times) < 2 or np.any(np.diff(times) <= 0):
        raise ValueError("keyframe times must be a strictly increasing 1-D array of at least 2")
    R = motion.rotation(times).as_matrix()
    p = motion.position(times)
    R_B1toB0 = np.einsum("nji,njk->nik", R[:-1], R[1:])
    p_B1inB0 = np.einsum("nji,nj->ni", R[:-1], p[1:] - p[:-1])
    if noise:
        bias = (1.0 + cfg.scale_error) * Rotation.from_euler("z", cfg.heading_error_deg, degrees=True).as_matrix()
        p_B1inB0 = p_B1inB0 @ bias.T
    sig_rot, sig_trans = vo_sigmas(distance_travelled(motion, times[:-1], times[1:]), cfg)
    sigmas = np.column_stack([np.repeat(sig_rot[:, None], 3, axis=1), np.repeat(sig_trans[:, None], 3, axis=1)])
    xi = sigmas * rng.standard_normal(sigmas.shape) if noise else np.zeros_like(sigmas)
    out = []
    for k in range(len(times) - 1):
        T = gtsam.Pose3(gtsam.Rot3(R_B1toB0[k]), p_B1inB0[k]).compose(gtsam.Pose3.Expmap(xi[k]))
        out.append(
            VoMeasurement(
                t0_s=float(times[k]),
                t1_s=float(times[k + 1]),
                q_B1toB0=Rotation.from_matrix(T.rotation().matrix()).as_quat(canonical=True),
                p_B1inB0_m=np.array(T.translation(), dtype=float),  # a writable copy
                cov=np.diag(sigmas[k] ** 2),
            )
        )
    return out
