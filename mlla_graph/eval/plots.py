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

For a Monte Carlo campaign (``eval.report`` prepares the statistics over runs), each
written atomically to its path: ``plot_mc_trajectories`` (Fig. 1: truth and estimates over
the terrain and the orbital map), ``plot_rms_panels`` (Fig. 13-15: RMS errors over runs per
axis with the mean stated 3-sigma), ``plot_mc_nees`` (run-averaged NEES with the N-run
bounds) and ``plot_sweep`` (Fig. 16: RMSE against a swept config value).

The figures are drawn on ``matplotlib.figure.Figure`` with the Agg canvas: no pyplot
state, no display, no font download (matplotlib ships its fonts).
"""

from __future__ import annotations

import os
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
from mlla_graph.types import LandmarkClass, Trajectory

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



# ---------------------------------------------------------------- Monte Carlo figures


@dataclass(frozen=True, eq=False)
class AxisCurves:
    """A statistic over runs at times ``t_s`` (N,): ``value`` (N, 3) per axis of G, and a
    ``bound`` (N, 3) drawn dashed, or None."""

    t_s: np.ndarray
    value: np.ndarray
    bound: np.ndarray | None


def _save_atomic(fig: Figure, path: Path) -> Path:
    """Save to a hidden sibling, then rename into place."""
    path = Path(path)
    tmp = path.parent / f".{path.stem}.partial-{os.getpid()}{path.suffix}"
    _save(fig, tmp)
    os.replace(tmp, path)
    return path


def plot_rms_panels(path: Path, title: str, ylabels: list[str], curves: dict[str, list[AxisCurves]]) -> Path:
    """One row per quantity (``ylabels``), one column per axis; per estimator its
    ``AxisCurves`` of each row (log scale)."""
    fig = Figure(figsize=(12, 3.2 * len(ylabels) + 0.8), layout="constrained")
    axes = np.atleast_2d(fig.subplots(len(ylabels), 3, sharex=True, squeeze=False))
    for k, (name, rows) in enumerate(curves.items()):
        c = f"C{k % 10}"
        for i, cur in enumerate(rows):
            for j in range(3):
                ax = axes[i, j]
                ax.plot(cur.t_s, cur.value[:, j], color=c, lw=1, label=name if i == j == 0 else None)
                if cur.bound is not None:
                    ax.plot(cur.t_s, cur.bound[:, j], color=c, lw=0.8, ls="--")
    for i, label in enumerate(ylabels):
        for j in range(3):
            axes[i, j].set(yscale="log", title=f"{_AXES[j]}" if i == 0 else None)
            axes[i, j].grid(alpha=0.3)
        axes[i, 0].set_ylabel(label)
    for j in range(3):
        axes[-1, j].set_xlabel("time [s]")
    fig.suptitle(title)
    fig.legend(loc="outside lower center", ncols=min(4, len(curves)), fontsize="small")
    return _save_atomic(fig, path)


def plot_mc_nees(path: Path, curves: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]], bounds: tuple[float, float],
                 n_runs: int) -> Path:
    """Run-averaged position and attitude NEES (``curves``: name -> (t, pos, ori)) with the
    two-sided 95 % bounds of ``n_runs`` runs, 3 dof."""
    fig = Figure(figsize=(10, 7), layout="constrained")
    axes = fig.subplots(2, 1, sharex=True)
    for k, (name, (t, pos, ori)) in enumerate(curves.items()):
        axes[0].plot(t, pos, color=f"C{k % 10}", lw=0.8, label=f"{name} (mean {np.mean(pos):.3g})")
        axes[1].plot(t, ori, color=f"C{k % 10}", lw=0.8, label=f"{name} (mean {np.mean(ori):.3g})")
    for ax, what in zip(axes, ("position", "attitude")):
        ax.axhline(bounds[0], color="k", ls=":", lw=1)
        ax.axhline(bounds[1], color="k", ls=":", lw=1, label=f"95 % of {n_runs} runs [{bounds[0]:.2f}, {bounds[1]:.2f}]")
        ax.set(yscale="log", ylabel=f"{what} NEES (3 dof)")
        ax.legend(fontsize="x-small")
    axes[0].set_title(f"NEES averaged over {n_runs} runs")
    axes[1].set_xlabel("time [s]")
    return _save_atomic(fig, path)


def plot_mc_trajectories(path: Path, scene, map_landmarks, truth_xy: np.ndarray, estimates: dict[str, np.ndarray],
                         seed: int) -> Path:
    """Top view of one seed: its terrain (heights, when the run has a scene), the orbital
    map's landmarks, the truth and every estimate (name -> (N, 2) east, north)."""
    fig = Figure(figsize=(8, 7), layout="constrained")
    ax = fig.add_subplot()
    if scene is not None:
        t = scene.terrain
        im = ax.imshow(t.heights_m.T, origin="lower", cmap="gray", extent=(t.x_m[0], t.x_m[-1], t.y_m[0], t.y_m[-1]))
        fig.colorbar(im, ax=ax, shrink=0.7, label="terrain height [m]")
    if map_landmarks is not None and len(map_landmarks):
        rock = map_landmarks.cls == LandmarkClass.ROCK
        for sel, marker, color, label in ((~rock, "o", "tab:orange", "map craters"), (rock, "^", "tab:cyan", "map rocks")):
            p = map_landmarks.position_m[sel]
            ax.scatter(p[:, 0], p[:, 1], s=9, marker=marker, c=color, alpha=0.8, lw=0, label=label)
    ax.plot(truth_xy[:, 0], truth_xy[:, 1], color="k", lw=2, label="truth")
    for k, (name, xy) in enumerate(estimates.items()):
        ax.plot(xy[:, 0], xy[:, 1], color=f"C{k % 10}", lw=1, label=name)
    shown = np.vstack([truth_xy, *estimates.values()])
    lo, hi = shown.min(axis=0) - 20.0, shown.max(axis=0) + 20.0
    ax.set(xlim=(lo[0], hi[0]), ylim=(lo[1], hi[1]), xlabel="east [m]", ylabel="north [m]", aspect="equal",
           title=f"seed {seed}: trajectories over the orbital map")
    ax.legend(fontsize="small")
    return _save_atomic(fig, path)


def plot_sweep(path: Path, param: str, curves: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]]) -> Path:
    """RMSE mean with its std over runs (error bars) against the swept value, per estimator
    (``curves``: name -> (values, mean, std))."""
    fig = Figure(figsize=(8, 5), layout="constrained")
    ax = fig.add_subplot()
    for k, (name, (v, mean, std)) in enumerate(curves.items()):
        ax.errorbar(v, mean, yerr=std, color=f"C{k % 10}", marker="o", ms=4, capsize=3, lw=1, label=name)
    ax.set(xlabel=param, ylabel="position RMSE [m]", title=f"RMSE against {param} (mean ± std over runs)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize="small")
    return _save_atomic(fig, path)
