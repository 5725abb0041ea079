"""Error metrics of an estimate against ground truth (no alignment: the start is known)."""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from mlla_graph import MllaError
from mlla_graph.estimators.base import EstimatorResult
from mlla_graph.types import Landmarks, Trajectory


def truth_at(gt: Trajectory, t: np.ndarray) -> tuple[np.ndarray, Rotation]:
    """Ground-truth positions (linear) and attitudes (slerp) at times ``t``."""
    if t.min() < gt.t_s[0] - 1e-6 or t.max() > gt.t_s[-1] + 1e-6:
        raise MllaError("estimate times fall outside the ground truth")
    tc = np.clip(t, gt.t_s[0], gt.t_s[-1])
    p = np.column_stack([np.interp(tc, gt.t_s, gt.p_BinG_m[:, k]) for k in range(3)])
    return p, Slerp(gt.t_s, Rotation.from_quat(gt.q_BtoG))(tc)


def scored_part(result: EstimatorResult, gt: Trajectory) -> tuple[EstimatorResult, int]:
    """The estimates inside the ground truth's time span (the truth is interpolated, never
    extrapolated) and how many were left out."""
    t = result.trajectory.t_s
    keep = (t >= gt.t_s[0] - 1e-6) & (t <= gt.t_s[-1] + 1e-6)
    n_out = int((~keep).sum())
    if n_out == 0:
        return result, 0
    if not keep.any():
        raise MllaError("no estimate falls inside the ground truth's time span")
    tr = result.trajectory
    sub = Trajectory(tr.t_s[keep], tr.p_BinG_m[keep], tr.q_BtoG[keep], None if tr.v_BinG_mps is None else tr.v_BinG_mps[keep])
    return replace(
        result, trajectory=sub, cov_pos=result.cov_pos[keep], cov_att=result.cov_att[keep],
        bias_gyro=result.bias_gyro[keep], bias_accel=result.bias_accel[keep],
    ), n_out


@dataclass(frozen=True)
class ErrorMetrics:
    rmse_pos_m: float
    rmse_ori_deg: float
    max_pos_err_m: float
    final_pos_err_m: float
    path_length_m: float
    nees_pos_mean: float
    nees_ori_mean: float
    final_bias_gyro_err_dph: float | None = None
    final_bias_accel_err_mg: float | None = None
    n_estimates_unscored: int = 0  # estimates outside the ground truth's span, left out

    def as_dict(self) -> dict:
        return asdict(self)


def position_errors(result: EstimatorResult, gt: Trajectory) -> np.ndarray:
    p_true, _ = truth_at(gt, result.trajectory.t_s)
    return result.trajectory.p_BinG_m - p_true


def nees(err: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """Normalised estimation error squared per sample: e^T P^-1 e."""
    return np.einsum("ni,ni->n", err, np.linalg.solve(cov, err[:, :, None])[:, :, 0])


def attitude_errors(result: EstimatorResult, gt: Trajectory) -> np.ndarray:
    """Rotation vectors in G of R_est R_true^T (the filters' attitude error convention)."""
    _, R_true = truth_at(gt, result.trajectory.t_s)
    return (Rotation.from_quat(result.trajectory.q_BtoG) * R_true.inv()).as_rotvec()


def compute_metrics(result: EstimatorResult, gt: Trajectory, gt_nav: np.ndarray | None = None) -> ErrorMetrics:
    """Errors of the estimates inside the truth's span (``n_estimates_unscored`` counts the rest)."""
    result, n_out = scored_part(result, gt)
    e_p = position_errors(result, gt)
    e_th = attitude_errors(result, gt)
    d_p = np.linalg.norm(e_p, axis=1)
    path = float(np.linalg.norm(np.diff(gt.p_BinG_m, axis=0), axis=1).sum())
    bg = ba = None
    if gt_nav is not None:
        t_last = result.trajectory.t_s[-1]
        k = int(np.argmin(np.abs(gt_nav[:, 0] - t_last)))
        bg = float(np.degrees(np.linalg.norm(result.bias_gyro[-1] - gt_nav[k, 4:7])) * 3600.0)
        ba = float(np.linalg.norm(result.bias_accel[-1] - gt_nav[k, 7:10]) / 9.80665e-3)
    return ErrorMetrics(
        rmse_pos_m=float(np.sqrt(np.mean(d_p**2))),
        rmse_ori_deg=float(np.degrees(np.sqrt(np.mean(np.sum(e_th**2, axis=1))))),
        max_pos_err_m=float(d_p.max()),
        final_pos_err_m=float(d_p[-1]),
        path_length_m=path,
        nees_pos_mean=float(np.mean(nees(e_p, result.cov_pos))),
        nees_ori_mean=float(np.mean(nees(e_th, result.cov_att))),
        final_bias_gyro_err_dph=bg,
        final_bias_accel_err_mg=ba,
        n_estimates_unscored=n_out,
    )


def fix_counts(result: EstimatorResult, true_landmarks: Landmarks | None = None) -> dict[str, int]:
    """Accepted and rejected fixes, the false ones among them (``FixRecord.is_false``) and,
    given the run's true landmarks, the accepted false fixes whose landmark overlaps the
    true one (``overlapping``)."""
    accepted = [f for f in result.fixes if f.accepted]
    out = {
        "n_fixes_accepted": len(accepted),
        "n_fixes_rejected": len(result.fixes) - len(accepted),
        "n_false_fixes_accepted": sum(f.is_false for f in accepted),
        "n_false_fixes_offered": sum(f.is_false for f in result.fixes),
    }
    if true_landmarks is not None:
        false = [f for f in accepted if f.is_false]
        out["n_false_fixes_overlapping"] = int(overlapping(true_landmarks, np.array([f.landmark_id for f in false], int),
                                                           np.array([f.true_id for f in false], int)).sum())
    return out


def overlapping(landmarks: Landmarks, ids_a: np.ndarray, ids_b: np.ndarray) -> np.ndarray:
    """Per pair of landmark ids (n,) each: whether the two landmarks of ``landmarks`` overlap,
    horizontally nearer than the sum of their radii (half their ``horizontal_size_m``): one
    inside the other or their rims crossing, so that a box can show parts of both. False
    where an id is not among them (-1: a box of no landmark)."""
    row = {int(i): k for k, i in enumerate(landmarks.id)}
    a = np.array([row.get(int(i), -1) for i in ids_a], dtype=np.intp)
    b = np.array([row.get(int(i), -1) for i in ids_b], dtype=np.intp)
    known = (a >= 0) & (b >= 0)
    a, b = a[known], b[known]
    apart = np.linalg.norm(landmarks.position_m[a, :2] - landmarks.position_m[b, :2], axis=1)
    out = np.zeros(len(known), dtype=bool)
    out[known] = apart < 0.5 * (landmarks.horizontal_size_m[a] + landmarks.horizontal_size_m[b])
    return out


def result_metrics(result: EstimatorResult, gt: Trajectory | None, gt_nav: np.ndarray | None, duration_s: float,
                   true_landmarks: Landmarks | None = None) -> dict:
    """Everything ``metrics.json`` holds: error metrics (with ground truth), fix counts
    (with the true landmarks, the false ones on a landmark overlapping the true one),
    matcher outcome counts, runtime and real-time factor (traverse duration / runtime)."""
    out: dict = {}
    if gt is not None:
        out.update(compute_metrics(result, gt, gt_nav).as_dict())
    out.update(fix_counts(result, true_landmarks))
    out.update(result.health)
    out["matcher"] = dict(sorted(result.matches.items()))
    out["runtime_s"] = result.runtime_s
    out["realtime_factor"] = duration_s / result.runtime_s if result.runtime_s > 0 else None
    if result.latency_ms is not None and len(result.latency_ms):
        out["latency_p50_ms"] = float(np.percentile(result.latency_ms, 50))
        out["latency_p99_ms"] = float(np.percentile(result.latency_ms, 99))
        out["latency_max_ms"] = float(np.max(result.latency_ms))
    return out
