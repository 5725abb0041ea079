"""Figures of estimator outputs against ground truth (the kinds of the paper's Fig. 13-15);
the only module that imports matplotlib.

``read_estimate`` loads an estimator's output directory (``trajectory.tum`` and
``covariance.csv`` written by ``eval.export``); ``plot_estimates`` writes,
into a new directory (atomically):

* ``trajectory.png``: top view (east, north) of the truth and every estimate;
* ``position_error.png``: east / north / up error of each estimate over time with its
  stated 3-sigma bound;
* ``nees.png``: position NEES (3 dof) over time with the 95 % two-sided chi-square bounds
  of a single run.

The figures are drawn on ``matplotlib.figure.Figure`` with the Agg canvas: no pyplot
state, no display, no font download (matplotlib ships its fonts).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from scipy.stats import chi2

from mlla_graph import data_error
from mlla_graph.data.atomic import atomic_directory
from mlla_graph.data.csvio import read_table
from mlla_graph.data.tum import read_tum
from mlla_graph.eval.export import COV_COLUMNS
from mlla_graph.eval.metrics import nees, truth_at
from mlla_graph.types import Trajectory

_DPI = 120
_AXES = ("east", "north", "up")


@dataclass(frozen=True, eq=False)
class EstimateOutput:
    """One estimator output directory: its name (the directory's), trajectory and position
    covariances (N, 3, 3) [m^2] at the trajectory's times."""

    name: str
    trajectory: Trajectory
    cov_pos: np.ndarray


@dataclass(frozen=True, eq=False)
class EstimateErrors:
    """Position errors (N, 3) [m, in G], their stated sigmas (N, 3) [m] and NEES (N,)."""

    t_s: np.ndarray
    err_m: np.ndarray
    sigma_m: np.ndarray
    nees: np.ndarray


def read_estimate(out_dir: str | Path) -> EstimateOutput:
    """Read an estimator output directory; DataError naming the file when one is missing,
    malformed or disagrees with the trajectory's times."""
    out_dir = Path(out_dir)
    if not out_dir.is_dir():
        raise data_error(out_dir, "not an estimator output directory")
    traj = read_tum(out_dir / "trajectory.tum")
    cov_path = out_dir / "covariance.csv"
    table = read_table(cov_path, COV_COLUMNS)
    if len(table["t"]) != len(traj) or not np.allclose(table["t"], traj.t_s, atol=1e-5):
        raise data_error(cov_path, f"times differ from trajectory.tum ({len(table['t'])} rows, {len(traj)} poses)")
    cov = np.empty((len(traj), 3, 3))
    for i in range(3):
        for j in range(i, 3):
            cov[:, i, j] = cov[:, j, i] = table[f"p{'xyz'[i]}{'xyz'[j]}"]
    if np.any(np.linalg.eigvalsh(cov)[:, 0] <= 0):
        raise data_error(cov_path, "a position covariance is not positive definite")
    return EstimateOutput(name=out_dir.name, trajectory=traj, cov_pos=cov)


def estimate_errors(gt: Trajectory, est: EstimateOutput) -> EstimateErrors:
    """Errors of an estimate against the truth interpolated at its times."""
    p_true, _ = truth_at(gt, est.trajectory.t_s)
    err = est.trajectory.p_BinG_m - p_true
    sigma = np.sqrt(np.einsum("nii->ni", est.cov_pos))
    return EstimateErrors(est.trajectory.t_s, err, sigma, nees(err, est.cov_pos))


def _save(fig: Figure, path: Path) -> Path:
    FigureCanvasAgg(fig)
    fig.savefig(path, dpi=_DPI)
    return path


def plot_estimates(gt: Trajectory, estimates: list[EstimateOutput], out: str | Path, force: bool = False) -> list[Path]:
    """Write the three figures (module doc) into the new directory ``out``; returns their
    final paths."""
    if not estimates:
        raise ValueError("plot_estimates needs at least one estimate")
    errors = [estimate_errors(gt, e) for e in estimates]
    colors = [f"C{k % 10}" for k in range(len(estimates))]
    names = ["trajectory.png", "position_error.png", "nees.png"]
    with atomic_directory(out, force) as tmp:
        fig = Figure(figsize=(7, 6), layout="constrained")
        ax = fig.add_subplot()
        ax.plot(gt.p_BinG_m[:, 0], gt.p_BinG_m[:, 1], color="k", lw=2, label="truth")
        for e, er, c in zip(estimates, errors, colors):
            rmse = float(np.sqrt(np.mean(np.sum(er.err_m**2, axis=1))))
            ax.plot(e.trajectory.p_BinG_m[:, 0], e.trajectory.p_BinG_m[:, 1], color=c, lw=1, label=f"{e.name} (RMSE {rmse:.3g} m)")
        ax.set(xlabel="east [m]", ylabel="north [m]", aspect="equal", title="trajectory (top view)")
        ax.legend(fontsize="small")
        _save(fig, tmp / names[0])

        fig = Figure(figsize=(9, 8), layout="constrained")
        axes = fig.subplots(3, 1, sharex=True)
        for k, ax in enumerate(axes):
            for e, er, c in zip(estimates, errors, colors):
                ax.plot(er.t_s, er.err_m[:, k], color=c, lw=1, label=e.name if k == 0 else None)
                ax.plot(er.t_s, 3 * er.sigma_m[:, k], color=c, lw=0.8, ls="--")
                ax.plot(er.t_s, -3 * er.sigma_m[:, k], color=c, lw=0.8, ls="--")
            ax.set_ylabel(f"{_AXES[k]} error [m]")
            ax.grid(alpha=0.3)
        axes[0].set_title("position error and its stated 3-sigma bound (dashed)")
        axes[0].legend(fontsize="small")
        axes[-1].set_xlabel("time [s]")
        _save(fig, tmp / names[1])

        fig = Figure(figsize=(9, 4.5), layout="constrained")
        ax = fig.add_subplot()
        lo, hi = chi2.ppf([0.025, 0.975], 3)
        for e, er, c in zip(estimates, errors, colors):
            ax.plot(er.t_s, er.nees, color=c, lw=0.8, label=f"{e.name} (mean {np.mean(er.nees):.3g})")
        ax.axhline(lo, color="k", ls=":", lw=1)
        ax.axhline(hi, color="k", ls=":", lw=1, label=f"95 % of one run, 3 dof [{lo:.2f}, {hi:.2f}]")
        ax.set(yscale="log", xlabel="time [s]", ylabel="position NEES", title="position NEES")
        ax.legend(fontsize="small")
        _save(fig, tmp / names[2])
    return [Path(out) / n for n in names]

