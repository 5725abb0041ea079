"""Monte Carlo comparison of the estimators over seeds (the paper's Table 3 experiment).

One run = one seed: simulate the scenario, run every requested estimator on it, keep the
metrics, the per-time NEES and the error series (``error_series``). Runs are independent, so
they go to a process pool (``eval.experiments`` runs them at scale into a results database).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field

import numpy as np
from scipy.stats import chi2

from mlla_graph import MllaError
from mlla_graph.config import Config
from mlla_graph.estimators.base import EstimatorResult
from mlla_graph.eval.metrics import attitude_errors, nees, position_errors, result_metrics, scored_part
from mlla_graph.types import Dataset, Trajectory

# The paper's VINS and SLAM baselines (the "-nocal" estimators) estimate no VO scale or
# heading bias, so their VO errs beyond the covariance it states (a bias that grows with every
# step): they inflate its sigmas by these, chosen from seed sweeps (RESULTS.md, tuning record;
# the estimators with VO calibration keep the config's ekf / graph.vo_sigma_scale).
NOCAL_EKF_VO_SIGMA_SCALE = 4.0  # ekf.vo_sigma_scale of ekf-nocal
NOCAL_GRAPH_VO_SIGMA_SCALE = 8.0  # graph.vo_sigma_scale of graph-nocal and graph-nocal+mlla-relative

# Their overrides of the ekf and graph sections: no VO calibration states, the inflation above.
_NOCAL_EKF = {"vo_scale_sigma": 0.0, "vo_heading_sigma_deg": 0.0, "vo_sigma_scale": NOCAL_EKF_VO_SIGMA_SCALE}
_NOCAL_GRAPH = {"vo_scale_sigma": 0.0, "vo_heading_sigma_deg": 0.0, "vo_sigma_scale": NOCAL_GRAPH_VO_SIGMA_SCALE}


def _ekf(mlla: bool, vo_calibration: bool = True) -> Callable[[Dataset, Config], EstimatorResult]:
    """``vo_calibration=False`` holds the VO calibration states at zero, as the paper's
    VINS, which estimates no odometry scale or heading bias."""

    def run(ds: Dataset, cfg: Config) -> EstimatorResult:
        from mlla_graph.estimators.ekf import run_ekf

        if not vo_calibration:
            cfg = cfg.model_copy(update={"ekf": cfg.ekf.model_copy(update=_NOCAL_EKF)})
        return run_ekf(ds, cfg, use_mlla=mlla)

    return run


def _graph(mode: str, batch: bool = False, vo_calibration: bool = True) -> Callable[[Dataset, Config], EstimatorResult]:
    """``vo_calibration=False`` is the paper's SLAM: plain BetweenFactorPose3 VO factors
    (``_NOCAL_GRAPH``), every frame matched."""

    def run(ds: Dataset, cfg: Config) -> EstimatorResult:
        from mlla_graph.estimators.graph import run_batch, run_online

        if not vo_calibration:
            every_frame = cfg.sources.model_copy(update={"mlla": cfg.sources.mlla.model_copy(update={"rate_hz": None})})
            cfg = cfg.model_copy(update={"graph": cfg.graph.model_copy(update=_NOCAL_GRAPH), "sources": every_frame})
        return (run_batch if batch else run_online)(ds, cfg, mode)

    return run


ESTIMATORS: dict[str, Callable[[Dataset, Config], EstimatorResult]] = {
    "ekf-nocal": _ekf(False, vo_calibration=False),
    "ekf": _ekf(False),
    "ekf+mlla": _ekf(True),
    "graph-nocal": _graph("off", vo_calibration=False),
    "graph-nocal+mlla-relative": _graph("relative", vo_calibration=False),
    "graph": _graph("off"),
    "graph+mlla-relative": _graph("relative"),
    "graph+mlla-absolute": _graph("absolute"),
    "smoother+mlla-absolute": _graph("absolute", batch=True),
}


@dataclass(frozen=True)
class RunOutcome:
    """One estimator on one seed: its metrics (``result_metrics``), the estimate times and
    the position / attitude NEES at them, and ``series`` (``error_series``, empty when not
    kept)."""

    seed: int
    estimator: str
    metrics: dict
    t_s: np.ndarray
    nees_pos: np.ndarray
    nees_ori: np.ndarray
    series: dict[str, np.ndarray] = field(default_factory=dict)


def _nav_truth_at(gt_nav: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Columns 1-9 of ``groundtruth_nav`` (velocity, gyro bias, accel bias) at times t (linear)."""
    return np.column_stack([np.interp(t, gt_nav[:, 0], gt_nav[:, c]) for c in range(1, 10)])


def error_series(res: EstimatorResult, gt: Trajectory, gt_nav: np.ndarray | None) -> dict[str, np.ndarray]:
    """Per-time errors of a scored result (``scored_part``) against the truth, and its
    stated covariances: ``t_s`` (N,), ``err_pos_m`` (N, 3, G), ``cov_pos_m2`` (N, 3, 3),
    ``nees_pos`` (N,), ``err_att_rad`` (N, 3, rotation vector in G), ``cov_att_rad2``
    (N, 3, 3), ``nees_ori`` (N,), and with ``gt_nav`` ``err_vel_mps``,
    ``err_bias_gyro_radps``, ``err_bias_accel_mps2`` (N, 3; velocity NaN when the
    estimator reports none). Estimate minus truth throughout."""
    e_p, e_th = position_errors(res, gt), attitude_errors(res, gt)
    out = {
        "t_s": res.trajectory.t_s, "err_pos_m": e_p, "cov_pos_m2": res.cov_pos, "nees_pos": nees(e_p, res.cov_pos),
        "err_att_rad": e_th, "cov_att_rad2": res.cov_att, "nees_ori": nees(e_th, res.cov_att),
    }
    if gt_nav is not None:
        truth = _nav_truth_at(gt_nav, res.trajectory.t_s)
        v = res.trajectory.v_BinG_mps
        out["err_vel_mps"] = np.full_like(e_p, np.nan) if v is None else v - truth[:, 0:3]
        out["err_bias_gyro_radps"] = res.bias_gyro - truth[:, 3:6]
        out["err_bias_accel_mps2"] = res.bias_accel - truth[:, 6:9]
    return {k: np.asarray(a, dtype=float) for k, a in out.items()}


def run_estimators(ds: Dataset, cfg: Config, estimators: Sequence[str], seed: int) -> list[RunOutcome]:
    """Every estimator on one run (the same measurements), with its error series."""
    if ds.groundtruth is None:
        raise MllaError("montecarlo: the run has no ground truth to score the estimators against")
    gt = ds.groundtruth
    duration = float(ds.imu.t_s[-1] - ds.imu.t_s[0])
    out = []
    for name in estimators:
        res = ESTIMATORS[name](ds, cfg)
        m = result_metrics(res, gt, ds.groundtruth_nav, duration, ds.true_landmarks)
        res, _ = scored_part(res, gt)
        series = error_series(res, gt, ds.groundtruth_nav)
        out.append(RunOutcome(seed, name, m, series["t_s"], series["nees_pos"], series["nees_ori"], series))
    return out


def run_seed(cfg: Config, seed: int, estimators: Sequence[str]) -> list[RunOutcome]:
    from mlla_graph.sim.scenario import simulate

    return run_estimators(simulate(cfg, seed).dataset, cfg, estimators, seed)


def run_monte_carlo(cfg: Config, seeds: Sequence[int], estimators: Sequence[str], workers: int = 1) -> list[RunOutcome]:
    unknown = [e for e in estimators if e not in ESTIMATORS]
    if unknown:
        raise ValueError(f"unknown estimator(s) {unknown}; choose from {sorted(ESTIMATORS)}")
    if workers <= 1:
        return [o for s in seeds for o in run_seed(cfg, s, estimators)]
    with ProcessPoolExecutor(max_workers=workers) as pool:
        futures = [pool.submit(run_seed, cfg, s, estimators) for s in seeds]
        return [o for f in futures for o in f.result()]


@dataclass(frozen=True)
class Consistency:
    """Average NEES over N runs at each time against the two-sided 95 % chi-square
    interval of chi2(dof N) / N."""

    mean: float  # time average of the run-averaged NEES
    lower: float
    upper: float
    fraction_inside: float  # share of times whose run-averaged NEES is inside


def consistency(nees_runs: list[np.ndarray], dof: int) -> Consistency:
    n = len(nees_runs)
    length = min(len(x) for x in nees_runs)
    avg = np.mean([x[:length] for x in nees_runs], axis=0)
    lo, hi = chi2.ppf([0.025, 0.975], dof * n) / n
    return Consistency(float(avg.mean()), float(lo), float(hi), float(np.mean((avg >= lo) & (avg <= hi))))


def summarize(outcomes: list[RunOutcome]) -> dict[str, dict]:
    """Per estimator: mean and std of the RMSEs over the runs, NEES consistency, runtime."""
    table: dict[str, dict] = {}
    for name in dict.fromkeys(o.estimator for o in outcomes):
        runs = [o for o in outcomes if o.estimator == name]
        rmse = np.array([o.metrics["rmse_pos_m"] for o in runs])
        ori = np.array([o.metrics["rmse_ori_deg"] for o in runs])
        table[name] = {
            "runs": len(runs),
            "rmse_pos_m_mean": float(rmse.mean()),
            "rmse_pos_m_std": float(rmse.std(ddof=1)) if len(runs) > 1 else 0.0,
            "rmse_ori_deg_mean": float(ori.mean()),
            "nees_pos": consistency([o.nees_pos for o in runs], 3),
            "nees_ori": consistency([o.nees_ori for o in runs], 3),
            "false_fixes_accepted_mean": float(np.mean([o.metrics["n_false_fixes_accepted"] for o in runs])),
            "false_fixes_overlapping_mean": (float(np.mean([o.metrics["n_false_fixes_overlapping"] for o in runs]))
                                             if all("n_false_fixes_overlapping" in o.metrics for o in runs) else None),
            "realtime_factor_mean": float(np.mean([o.metrics["realtime_factor"] for o in runs])),
        }
    return table
