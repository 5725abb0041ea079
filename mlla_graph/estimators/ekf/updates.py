"""EKF measurement updates as pure functions (state in, state and outcome out).

Every update is ``r = H dx + n`` with the error state of ``state.py``; the covariance update
is Joseph's form, and the normalised innovation squared (NIS) is kept for gating and
consistency checks.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from mlla_graph.estimators.ekf.state import CORE, CP, CTH, DIM, POS, TH, VH, VS, EkfState, add_landmarks, inject, keep_landmarks
from mlla_graph.estimators.state_sources import Observation
from mlla_graph.geometry import log_so3, quat_to_matrix, skew, skew_batch
from mlla_graph.mlla.consistency import chi_square_threshold
from mlla_graph.mlla.measurement import LandmarkMeasurement
from mlla_graph.types import PositionFix, VoMeasurement


@dataclass(frozen=True)
class UpdateOutcome:
    nis: float
    dof: int
    accepted: bool


def gate(probability: float | None, dof: int) -> float:
    """Chi-square gate for ``dof`` degrees of freedom (inf when gating is off)."""
    return np.inf if probability is None else chi_square_threshold(probability, dof)


def nis(state: EkfState, r: np.ndarray, H: np.ndarray, R_meas: np.ndarray) -> float:
    S = H @ state.P @ H.T + R_meas
    return float(r @ np.linalg.solve(S, r))


def kalman_update(state: EkfState, r: np.ndarray, H: np.ndarray, R_meas: np.ndarray) -> EkfState:
    """Joseph-form update, then injection of the correction into the nominal state.

    (I - KH) P (I - KH)^T + K R K^T is evaluated expanded, P - KHP - (KHP)^T + K S K^T,
    which is the same matrix in O(n^2 m) instead of O(n^3) for n states and m rows."""
    Pm = state.P
    PHt = Pm @ H.T
    S = H @ PHt + R_meas
    K = np.linalg.solve(S, PHt.T).T
    KHP = K @ PHt.T
    P_new = Pm - KHP - KHP.T + K @ S @ K.T
    return inject(state, K @ r, P_new)


def inflation_to_admit(state: EkfState, r: np.ndarray, H: np.ndarray, R_meas: np.ndarray, dof: int = 3) -> float:
    """The factor a >= 1 on the core covariance that puts a residual at the median of its
    chi-square: r^T (a H_c P_c H_c^T + H P H^T - H_c P_c H_c^T + R)^-1 r = median, found by
    bisection on log a (the NIS falls monotonically as a grows)."""
    target = chi_square_threshold(0.5, dof)
    Hc, Ho = H[:, CORE], H[:, 15:]
    core = Hc @ state.P[CORE, CORE] @ Hc.T
    other = Ho @ state.P[15:, 15:] @ Ho.T
    cross = H @ state.P @ H.T - core - other  # scaled by sqrt(a) (inflate_core)

    def nis_at(a: float) -> float:
        S = a * core + math.sqrt(a) * cross + other + R_meas
        return float(r @ np.linalg.solve(S, r))

    if nis_at(1.0) <= target:
        return 1.0
    lo, hi = 0.0, 40.0  # log a
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if nis_at(math.exp(mid)) > target else (lo, mid)
    return math.exp(hi)


def inflate_core(state: EkfState, a: float) -> EkfState:
    """Scale the core states' covariance by ``a`` (their cross terms by sqrt(a), which keeps
    P positive definite): the filter's answer to evidence that its state ran away."""
    if a == 1.0:
        return state
    d = np.ones(len(state.P))
    d[CORE] = math.sqrt(a)
    return replace(state, P=state.P * np.outer(d, d))


def position_fix_model(state: EkfState, fix: PositionFix) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Residual, Jacobian and noise of an absolute position fix (paper eq. 17 with the
    lever arm): p_fix = p_map - R_BtoG p_LinB, so r = p_fix - p_hat = dp - [R_hat p_LinB]x dtheta."""
    H = np.zeros((3, len(state.P)))
    H[:, POS] = np.eye(3)
    if fix.p_LinB_m is not None:
        H[:, TH] = -skew(state.R_BtoG @ fix.p_LinB_m)
    return fix.p_BinG_m - state.p_BinG, H, fix.cov_m2


def state_observation_model(state: EkfState, obs: Observation) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Residual, Jacobian and noise of a state source's sample: its Jacobian on the
    attitude, position and velocity errors (``TH``, ``POS``, ``V``: the first 9 columns)."""
    H = np.zeros((len(obs.r), len(state.P)))
    H[:, :9] = obs.J
    return obs.r, H, obs.cov


def landmark_measurement_model(state: EkfState, m: LandmarkMeasurement, i: int):
    """A sighting of landmark ``i`` of the state: the landmark at x_L = p + R p_LinB + n, so
    with the landmark's estimate r = x_L_hat - R_hat p_LinB - p_hat = dp - [R_hat p_LinB]x
    dtheta - dx_L + n, and the noise is the measurement's alone (the map error is the state,
    and so is the part of the noise the landmark's sightings share)."""
    r, H, R = landmark_measurement_models(state, [m], np.array([i]))
    return r[0], H[0], R[0]


def landmark_measurement_models(state: EkfState, ms: list[LandmarkMeasurement], index: np.ndarray):
    """``landmark_measurement_model`` of sightings ``ms`` of the state's landmarks ``index``
    (m,) at once: residuals (m, 3), Jacobians (m, 3, n) and noises (m, 3, 3), the same bits
    per sighting."""
    p_LinB = np.array([m.p_LinB_m for m in ms]).reshape(-1, 3)
    w_G = (state.R_BtoG @ p_LinB[:, :, None])[:, :, 0]  # row by row R_hat p_LinB
    H = np.zeros((len(ms), 3, len(state.P)))
    H[:, :, POS] = _I3
    H[:, :, TH] = -skew_batch(w_G)
    cols = DIM + 3 * np.asarray(index)[:, None] + np.arange(3)  # (m, 3): each landmark's columns
    H[np.arange(len(ms))[:, None, None], np.arange(3)[None, :, None], cols[:, None, :]] = -_I3
    r = state.landmark_pos[index] - w_G - state.p_BinG
    return r, H, np.array([m.cov_own_G_m2 for m in ms]).reshape(-1, 3, 3)


_I3 = np.eye(3)


def _block_diag(blocks: list[np.ndarray]) -> np.ndarray:
    """Block-diagonal matrix of square blocks. Written out because scipy.linalg.block_diag
    took 0.5 ms per call here (a tenth of the EKF's time per frame), this loop ~20 us."""
    n = sum(len(b) for b in blocks)
    out = np.zeros((n, n))
    k = 0
    for b in blocks:
        out[k : k + len(b), k : k + len(b)] = b
        k += len(b)
    return out


def _apply_gated(state: EkfState, items: list, threshold: float) -> tuple[EkfState, list[UpdateOutcome]]:
    """``items``: (r, H, R, nis) per measurement. Those with nis <= threshold are applied in
    one stacked update, so that all measurements of a frame share one linearisation point."""
    outcomes = [UpdateOutcome(d2, len(r), d2 <= threshold) for r, _, _, d2 in items]
    accepted = [it for it, out in zip(items, outcomes) if out.accepted]
    if accepted:
        state = kalman_update(
            state,
            np.concatenate([it[0] for it in accepted]),
            np.vstack([it[1] for it in accepted]),
            _block_diag([it[2] for it in accepted]),
        )
    return state, outcomes


def update_landmark_measurements(
    state: EkfState, measurements: list[LandmarkMeasurement], gate_probability: float | None,
) -> tuple[EkfState, list[UpdateOutcome]]:
    """MLLA measurements with the map error carried in the state: landmarks not yet in it
    are added at their map points with prior Sigma_map (and the part of the first
    sighting's noise its sightings share, which each sighting's noise then leaves out:
    ``landmark_measurement_models``); each sighting is gated alone
    (chi-square, 3 dof), the accepted ones are applied together, and landmarks added only
    for rejected sightings are taken out again. Accepted sightings refresh a landmark's
    last-seen time. Sightings of retired (marginalised) landmarks are refused: added again
    with the prior Sigma_map, their map error would count twice."""
    if any(m.landmark_id in state.retired_ids for m in measurements):
        live = [m.landmark_id not in state.retired_ids for m in measurements]
        state, outs = update_landmark_measurements(
            state, [m for m, ok in zip(measurements, live) if ok], gate_probability
        )
        it = iter(outs)
        return state, [next(it) if ok else UpdateOutcome(math.nan, 3, False) for ok in live]
    known = set(state.landmark_ids)
    new: dict[int, LandmarkMeasurement] = {}
    for m in measurements:
        if m.landmark_id not in known and m.landmark_id not in new:
            new[m.landmark_id] = m
    n_before = len(state.landmark_ids)
    state = _add_new_landmarks(state, list(new.values()))
    index = {lid: i for i, lid in enumerate(state.landmark_ids)}
    if not measurements:
        return state, []
    lm = np.array([index[m.landmark_id] for m in measurements])
    r, Hs, Rm = landmark_measurement_models(state, measurements, lm)
    # NIS of every sighting at once: H is zero outside attitude, position and its landmark.
    cols = np.concatenate([np.broadcast_to(np.arange(6), (len(lm), 6)), DIM + 3 * lm[:, None] + np.arange(3)], axis=1)
    Hc = np.take_along_axis(Hs, np.repeat(cols[:, None, :], 3, axis=1), axis=2)
    S = Hc @ state.P[cols[:, :, None], cols[:, None, :]] @ Hc.transpose(0, 2, 1) + Rm
    d2 = np.einsum("ni,ni->n", r, np.linalg.solve(S, r[:, :, None])[:, :, 0])
    items = [(r[k], Hs[k], Rm[k], float(d2[k])) for k in range(len(lm))]
    state, outcomes = _apply_gated(state, items, gate(gate_probability, 3))
    used = np.zeros(len(state.landmark_ids), dtype=bool)
    used[[index[m.landmark_id] for m, out in zip(measurements, outcomes) if out.accepted]] = True
    state = replace(state, landmark_seen_s=np.where(used, state.t_s, state.landmark_seen_s))
    keep = np.ones(len(used), dtype=bool)
    keep[n_before:] = used[n_before:]
    return keep_landmarks(state, keep), outcomes


def _add_new_landmarks(state: EkfState, new: list[LandmarkMeasurement]) -> EkfState:
    """The landmarks first seen now, at their map points with their prior: Sigma_map and
    the part of the first sighting's noise that the landmark's sightings share
    (``LandmarkMeasurement.cov_shared_G_m2``)."""
    if not new:
        return state
    covs = [m.cov_map_m2 if m.cov_shared_G_m2 is None else m.cov_map_m2 + m.cov_shared_G_m2 for m in new]
    return add_landmarks(state, [m.landmark_id for m in new], np.array([m.p_map_G_m for m in new]), np.array(covs))


def update_position_fixes(
    state: EkfState, fixes: list[PositionFix], gate_probability: float | None
) -> tuple[EkfState, list[UpdateOutcome]]:
    """Independent fixes (external, or MLLA without map-error states: ``position_fixes``):
    each gated alone (chi-square, 3 dof), the accepted ones applied together."""
    items = []
    for fix in fixes:
        r, H, Rm = position_fix_model(state, fix)
        items.append((r, H, Rm, nis(state, r, H, Rm)))
    return _apply_gated(state, items, gate(gate_probability, 3))


def update_pose_fix(
    state: EkfState, R_BtoG_meas: np.ndarray, p_BinG_meas: np.ndarray, cov: np.ndarray, gate_probability: float | None
) -> tuple[EkfState, UpdateOutcome]:
    """Full pose update (paper eq. 16-17): r = [Log(R_meas R_hat^T); p_meas - p_hat], with
    ``cov`` over [rotation error in G, position] (6x6)."""
    r = np.concatenate([log_so3(R_BtoG_meas @ state.R_BtoG.T), p_BinG_meas - state.p_BinG])
    H = np.zeros((6, len(state.P)))
    H[0:3, TH] = np.eye(3)
    H[3:6, POS] = np.eye(3)
    d2 = nis(state, r, H, cov)
    ok = d2 <= gate(gate_probability, 6)
    return (kalman_update(state, r, H, cov) if ok else state), UpdateOutcome(d2, 6, ok)


def vo_model(state: EkfState, vo: VoMeasurement, sigma_scale: float = 1.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Relative pose between the clone (at vo.t0) and the current pose (at vo.t1).

    Prediction: R_rel = R_c^T R, p_rel = A R_c^T (p - p_c) with the VO calibration
    A = (1 + s) R_z(psi). With T_meas = T_rel Exp([n_th, n_p]),
    r_th = Log(R_rel_hat^T R_meas) = R_hat^T (dth - dth_c) + n_th and
    r_p = p_meas - p_rel_hat = A R_c^T (dp - dp_c) + A R_c^T [p - p_c]x dth_c
    + R_z R_c^T (p - p_c) ds + [e_z]x A R_c^T (p - p_c) dpsi + R_rel n_p.
    """
    Rc, R = state.R_clone_BtoG, state.R_BtoG
    R_rel = Rc.T @ R
    d = state.p_BinG - state.p_clone_BinG
    c, s = np.cos(state.vo_heading_rad), np.sin(state.vo_heading_rad)
    Rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    A_Rc = (1.0 + state.vo_scale) * Rz @ Rc.T
    p_rel = A_Rc @ d
    R_meas = quat_to_matrix(vo.q_B1toB0)
    r = np.concatenate([log_so3(R_rel.T @ R_meas), vo.p_B1inB0_m - p_rel])
    H = np.zeros((6, len(state.P)))
    H[0:3, TH] = R.T
    H[0:3, CTH] = -R.T
    H[3:6, POS] = A_Rc
    H[3:6, CP] = -A_Rc
    H[3:6, CTH] = A_Rc @ skew(d)
    H[3:6, VS] = Rz @ Rc.T @ d
    H[3:6, VH] = [-p_rel[1], p_rel[0], 0.0]  # [e_z]x p_rel
    M = np.eye(6)
    M[3:6, 3:6] = R_rel
    return r, H, sigma_scale**2 * (M @ vo.cov @ M.T)


def update_vo(
    state: EkfState, vo: VoMeasurement, gate_probability: float | None, sigma_scale: float = 1.0
) -> tuple[EkfState, UpdateOutcome]:
    """VO update; ``sigma_scale`` inflates the stated VO sigmas."""
    r, H, Rm = vo_model(state, vo, sigma_scale)
    d2 = nis(state, r, H, Rm)
    ok = d2 <= gate(gate_probability, 6)
    return (kalman_update(state, r, H, Rm) if ok else state), UpdateOutcome(d2, 6, ok)
