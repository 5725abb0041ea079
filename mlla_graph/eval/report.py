"""The report of a results database (``eval.store``): the paper's Table 3 and its figures.

``write_report(DIR)`` writes

* ``DIR/table.md``: per estimator (per sweep value) the RMSE over runs, the improvement
  over its baseline, the paper's values, the NEES against the 95 % interval of N runs,
  false fixes and RMSE / sqrt(CRB). Only values that the runs determine: the same
  database gives the same bytes (whether or not the campaign was interrupted);
* ``DIR/timing.md``: the wall-clock-dependent columns (real-time factor, runtime,
  latency), apart so that ``table.md`` stays deterministic;
* the figures (``eval.plots``) into DIR or ``fig_dir``: without a sweep
  ``trajectories.png`` (Fig. 1: the first seed over its terrain and orbital map,
  re-simulated from the stored config), ``position_error.png`` (Fig. 13),
  ``velocity_attitude_error.png`` (Fig. 14), ``bias_error.png`` (Fig. 15) and
  ``nees.png``; with a sweep ``rmse_vs_value.png`` (Fig. 16).

Time series of an estimator's runs are put on the first run's times (linear
interpolation, inside the span all runs share) before the statistics over runs.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.stats import chi2

from mlla_graph import DataError
from mlla_graph.data.atomic import atomic_write_text
from mlla_graph.eval.experiments import CRB, TIMING_KEYS
from mlla_graph.eval.montecarlo import ESTIMATORS, RunOutcome, summarize
from mlla_graph.eval.store import RunRecord, inputs_of, open_results

# The paper's Table 3 [m]: its VINS and SLAM estimate no odometry calibration (the -nocal rows).
PAPER = {"ekf-nocal": 12.01, "ekf+mlla": 0.41, "graph-nocal": 6.06, "graph-nocal+mlla-relative": 3.53}
PAPER_BASELINE = {"ekf+mlla": "ekf-nocal", "graph-nocal+mlla-relative": "graph-nocal"}
# Each MLLA estimator's baseline: the same estimator without MLLA, the calibrated one
# first when the database holds it, else the paper's uncalibrated VINS / SLAM.
BASELINES = {
    "ekf+mlla": ("ekf", "ekf-nocal"),
    "graph-nocal+mlla-relative": ("graph-nocal",),
    "graph+mlla-relative": ("graph", "graph-nocal"),
    "graph+mlla-absolute": ("graph", "graph-nocal"),
    "smoother+mlla-absolute": ("graph", "graph-nocal"),
}
_DPH = math.degrees(1.0) * 3600.0  # rad/s -> deg/h
_MG = 1.0 / 9.80665e-3  # m/s^2 -> mg


@dataclass(frozen=True)
class ReportFiles:
    table: Path
    timing: Path
    figures: list[Path]


def _order(names) -> list[str]:
    known = [n for n in ESTIMATORS if n in names]
    return known + sorted(n for n in names if n not in ESTIMATORS and n != CRB)


def _groups(records: list[RunRecord]) -> dict[float | None, dict[str, list[RunRecord]]]:
    """Records by sweep value (ascending) and estimator (registry order), seeds ascending."""
    out: dict = {}
    for v in sorted({r.sweep_value for r in records}, key=lambda x: -math.inf if x is None else x):
        at = [r for r in records if r.sweep_value == v]
        by = {n: sorted((r for r in at if r.estimator == n), key=lambda r: r.seed) for n in _order({r.estimator for r in at})}
        by.update({CRB: sorted((r for r in at if r.estimator == CRB), key=lambda r: r.seed)})
        out[v] = by
    return out


def _outcomes(runs: list[RunRecord]) -> list[RunOutcome]:
    return [RunOutcome(r.seed, r.estimator, r.metrics, r.series["t_s"], r.series["nees_pos"], r.series["nees_ori"]) for r in runs]


def _crb_ratio(runs: list[RunRecord], bound: list[RunRecord]) -> str:
    """RMS over runs of the RMSE over sqrt of the mean CRB trace, both over the seeds they share."""
    traces = {r.seed: r.metrics["crb_pos_trace_mean_m2"] for r in bound}
    seeds = [r.seed for r in runs if r.seed in traces]
    if not seeds:
        return "-"
    mse = np.mean([r.metrics["rmse_pos_m"] ** 2 for r in runs if r.seed in traces])
    return f"{math.sqrt(mse / np.mean([traces[s] for s in seeds])):.2f}"


def _improvement(name: str, table: dict) -> tuple[str, str]:
    base = next((b for b in BASELINES.get(name, ()) if b in table), None)
    if base is None:
        return "-", "-"
    gain = 100.0 * (1.0 - table[name]["rmse_pos_m_mean"] / table[base]["rmse_pos_m_mean"])
    return base, f"{gain:.1f} %"


def _paper_improvement(name: str) -> str:
    base = PAPER_BASELINE.get(name)
    return "-" if base is None else f"{100.0 * (1.0 - PAPER[name] / PAPER[base]):.1f} %"


_HEAD = ("| estimator | runs | RMSE pos [m] mean ± std | baseline | improvement | paper [m] | paper improvement "
         "| RMSE ori [deg] | NEES pos (95 % interval, time inside) | NEES ori (time inside) | false fixes accepted "
         "| RMSE / sqrt(CRB) |")


def _rows(by: dict[str, list[RunRecord]], lead: str = "") -> list[str]:
    table = summarize([o for n, runs in by.items() if n != CRB for o in _outcomes(runs)])
    rows = []
    for name, r in table.items():
        base, gain = _improvement(name, table)
        npos, nori = r["nees_pos"], r["nees_ori"]
        rows.append(
            f"| {lead}{name} | {r['runs']} | {r['rmse_pos_m_mean']:.3f} ± {r['rmse_pos_m_std']:.3f} | {base} | {gain} "
            f"| {PAPER.get(name, '-')} | {_paper_improvement(name)} | {r['rmse_ori_deg_mean']:.3f} "
            f"| {npos.mean:.2f} ([{npos.lower:.2f}, {npos.upper:.2f}], {100 * npos.fraction_inside:.0f} %) "
            f"| {nori.mean:.2f} ({100 * nori.fraction_inside:.0f} %) | {_false_fixes(r)} "
            f"| {_crb_ratio(by[name], by[CRB])} |"
        )
    return rows


def _false_fixes(r: dict) -> str:
    """The false fixes accepted a run, and of them those on a landmark overlapping the true one where counted."""
    shown = f"{r['false_fixes_accepted_mean']:.1f}"
    if r.get("false_fixes_overlapping_mean") is not None:
        shown += f" ({r['false_fixes_overlapping_mean']:.1f} overlapping)"
    return shown


def _header(store, records: list[RunRecord]) -> list[str]:
    seeds = sorted({r.seed for r in records})
    versions = ", ".join(sorted({r.version for r in records}))
    sweep = f"; sweep of `{store.meta.sweep_param}`" if store.meta.sweep_param else ""
    files = inputs_of(store.path, store.meta.inputs_json or "{}")
    read = ("Files the runs read beside the config (SHA-256, `eval/store.py`): "
            + "; ".join(f"{k} `{v}`" if isinstance(v, str) else f"at {k}: " + ", ".join(f"{n} `{h}`" for n, h in v.items())
                        for k, v in sorted(files.items())) + ".") if files else ""
    return [
        "# Monte Carlo results", "",
        f"Config sha256 `{store.meta.config_hash}`; mlla_graph {versions}; seeds {seeds[0]}-{seeds[-1]} "
        f"({len(seeds)} seeds){sweep}.", "", *([read, ""] if read else []),
        "RMSE: per run over the estimates against the truth (no alignment), then mean ± std over runs. Improvement: "
        "1 - RMSE / RMSE of the baseline (the same estimator without MLLA). NEES: the run-averaged NEES (3 dof) at each "
        "time, its time mean, the two-sided 95 % interval of chi2(3N) / N and the share of times inside. False fixes: "
        "accepted fixes of a wrong landmark, mean per run (overlapping: of them, those on a landmark that overlaps the true "
        "one, nearer than the sum of their radii, where the runs counted them). RMSE / sqrt(CRB): RMS over runs of the "
        "RMSE over the root of the mean trace of the smoothing CRB of the positions (eval/crb.py; 1 = efficient). "
        "Timing: timing.md.", "",
    ]


def format_table(store, records: list[RunRecord]) -> str:
    groups = _groups(records)
    lines = _header(store, records)
    sweep = store.meta.sweep_param
    if sweep:
        lines += _pivot(sweep, groups) + [""]
    lines += [(f"| {sweep} " if sweep else "") + _HEAD, "|---" * (_HEAD.count("|") - 1 + bool(sweep)) + "|"]
    for v, by in groups.items():
        lines += _rows(by, "" if v is None else f"{v:g} | ")
    return "\n".join(lines) + "\n"


def _pivot(param: str, groups: dict) -> list[str]:
    names = _order({n for by in groups.values() for n in by if by[n]})
    lines = [f"| {param} | " + " | ".join(f"{n} RMSE [m]" for n in names) + " |", "|---|" + "---|" * len(names)]
    for v, by in groups.items():
        cells = []
        for n in names:
            x = np.array([r.metrics["rmse_pos_m"] for r in by.get(n, [])])
            cells.append(f"{x.mean():.3f} ± {x.std(ddof=1) if len(x) > 1 else 0.0:.3f}" if len(x) else "-")
        lines.append(f"| {v:g} | " + " | ".join(cells) + " |")
    return lines


def format_timing(store, records: list[RunRecord]) -> str:
    lines = ["# Monte Carlo timing", "", "Wall-clock-dependent metrics (mean over runs); they differ from run to run.", "",
             "| sweep value | estimator | runs | real-time factor | runtime [s] | latency p99 [ms] |", "|---|---|---|---|---|---|"]
    for v, by in _groups(records).items():
        for name, runs in by.items():
            if name == CRB or not runs:
                continue
            mean = {k: np.mean([r.metrics[k] for r in runs if r.metrics.get(k) is not None] or [np.nan]) for k in TIMING_KEYS}
            p99 = "-" if np.isnan(mean["latency_p99_ms"]) else f"{mean['latency_p99_ms']:.1f}"
            lines.append(f"| {'-' if v is None else f'{v:g}'} | {name} | {len(runs)} | {mean['realtime_factor']:.0f}x "
                         f"| {mean['runtime_s']:.2f} | {p99} |")
    return "\n".join(lines) + "\n"


def on_grid(runs: Sequence[RunRecord], names: Sequence[str]) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """The runs' series ``names`` on the first run's times inside the common span:
    (times (N,), name -> (runs, N, ...))."""
    t0 = runs[0].series["t_s"]
    lo, hi = max(r.series["t_s"][0] for r in runs), min(r.series["t_s"][-1] for r in runs)
    t = t0[(t0 >= lo - 1e-9) & (t0 <= hi + 1e-9)]
    out = {}
    for name in names:
        stack = []
        for r in runs:
            y = r.series[name].reshape(len(r.series["t_s"]), -1)
            cols = [np.interp(t, r.series["t_s"], y[:, c]) for c in range(y.shape[1])]
            stack.append(np.column_stack(cols).reshape((len(t),) + r.series[name].shape[1:]))
        out[name] = np.array(stack)
    return t, out


def _rms(x: np.ndarray) -> np.ndarray:
    return np.sqrt(np.nanmean(x**2, axis=0))


def _sigma3(cov: np.ndarray) -> np.ndarray:
    """3 sigma per axis from the mean over runs of the variances (runs, N, 3, 3) -> (N, 3)."""
    return 3.0 * np.sqrt(np.mean(np.einsum("rnii->rni", cov), axis=0))


def _time_figures(by: dict[str, list[RunRecord]], out: Path) -> list[Path]:
    from mlla_graph.eval import plots

    pos, vel_att, bias, nees = {}, {}, {}, {}
    n_runs = 0
    for name, runs in by.items():
        if name == CRB or not runs:
            continue
        t, s = on_grid(runs, ["err_pos_m", "cov_pos_m2", "err_att_rad", "cov_att_rad2", "err_vel_mps",
                              "err_bias_gyro_radps", "err_bias_accel_mps2", "nees_pos", "nees_ori"])
        pos[name] = [plots.AxisCurves(t, _rms(s["err_pos_m"]), _sigma3(s["cov_pos_m2"]))]
        vel_att[name] = [plots.AxisCurves(t, _rms(s["err_vel_mps"]), None),
                         plots.AxisCurves(t, np.degrees(_rms(s["err_att_rad"])), np.degrees(_sigma3(s["cov_att_rad2"])))]
        bias[name] = [plots.AxisCurves(t, _DPH * _rms(s["err_bias_gyro_radps"]), None),
                      plots.AxisCurves(t, _MG * _rms(s["err_bias_accel_mps2"]), None)]
        nees[name] = (t, s["nees_pos"].mean(axis=0), s["nees_ori"].mean(axis=0))
        n_runs = max(n_runs, len(runs))
    lo, hi = chi2.ppf([0.025, 0.975], 3 * n_runs) / n_runs
    return [
        plots.plot_rms_panels(out / "position_error.png", "position error: RMS over runs (solid), mean stated 3σ (dashed)",
                              ["position [m]"], pos),
        plots.plot_rms_panels(out / "velocity_attitude_error.png", "velocity and attitude errors: RMS over runs, mean stated 3σ",
                              ["velocity [m/s]", "attitude [deg]"], vel_att),
        plots.plot_rms_panels(out / "bias_error.png", "IMU bias errors: RMS over runs",
                              ["gyro bias [deg/h]", "accel bias [mg]"], bias),
        plots.plot_mc_nees(out / "nees.png", nees, (lo, hi), n_runs),
    ]


def _trajectory_figure(store, by: dict[str, list[RunRecord]], out: Path) -> Path:
    from mlla_graph.config import config_from_dict
    from mlla_graph.eval import plots
    from mlla_graph.eval.metrics import truth_at
    from mlla_graph.sim.scenario import simulate

    seed = min(r.seed for n, runs in by.items() if n != CRB for r in runs)
    sim = simulate(config_from_dict(json.loads(store.meta.config_json)), seed)
    gt = sim.dataset.groundtruth
    if gt is None:  # a simulated run always has its ground truth
        raise ValueError(f"report: the simulated run of seed {seed} has no ground truth")
    estimates = {}
    for name, runs in by.items():
        run = next((r for r in runs if r.seed == seed and name != CRB), None)
        if run is not None:
            p_true, _ = truth_at(gt, run.series["t_s"])
            estimates[name] = (p_true + run.series["err_pos_m"])[:, :2]
    return plots.plot_mc_trajectories(out / "trajectories.png", sim.scene, sim.dataset.map_landmarks,
                                      gt.p_BinG_m[:, :2], estimates, seed)


def _sweep_figure(store, groups: dict, out: Path) -> Path:
    from mlla_graph.eval import plots

    curves: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
    for name in _order({n for by in groups.values() for n in by if by[n]}) + [CRB]:
        key = "crb_pos_rms_m" if name == CRB else "rmse_pos_m"
        pts = [(v, np.array([r.metrics[key] for r in by[name]])) for v, by in groups.items() if by.get(name)]
        if pts:
            curves["sqrt(CRB)" if name == CRB else name] = (
                np.array([v for v, _ in pts]), np.array([x.mean() for _, x in pts]),
                np.array([x.std(ddof=1) if len(x) > 1 else 0.0 for _, x in pts]))
    return plots.plot_sweep(out / "rmse_vs_value.png", store.meta.sweep_param, curves)


def write_report(out_dir, fig_dir=None) -> ReportFiles:
    """Write table.md, timing.md and the figures (module doc) of ``out_dir/results.sqlite``."""
    out_dir = Path(out_dir)
    with open_results(out_dir) as store:
        records = store.records()
        if not any(r.estimator != CRB for r in records):
            raise DataError(f"{store.path}: holds no finished run yet")
        table = atomic_write_text(out_dir / "table.md", format_table(store, records))
        timing = atomic_write_text(out_dir / "timing.md", format_timing(store, records))
        figs = Path(fig_dir) if fig_dir is not None else out_dir
        figs.mkdir(parents=True, exist_ok=True)
        groups = _groups(records)
        if store.meta.sweep_param:
            figures = [_sweep_figure(store, groups, figs)]
        else:
            by = groups[None]
            figures = [_trajectory_figure(store, by, figs)] + _time_figures(by, figs)
    return ReportFiles(table, timing, figures)
