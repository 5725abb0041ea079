"""Figures of estimator outputs (eval/plots.py, `mlla plot`): the plotted errors are the
metrics' errors, the PNGs are written whole, bad input ends in one line and exit status 2."""

from __future__ import annotations

import shutil
from dataclasses import replace

import numpy as np
import pytest
from matplotlib.image import imread

from mlla_graph import DataError
from mlla_graph.config import Config
from mlla_graph.data.dataset import write_dataset
from mlla_graph.estimators.ekf import run_ekf
from mlla_graph.eval.export import write_result
from mlla_graph.eval.metrics import nees, position_errors
from mlla_graph.eval.plots import estimate_errors, plot_estimates, read_estimate
from tests.test_cli import assert_one_line_error, mlla


@pytest.fixture(scope="module")
def outputs(paper, tmp_path_factory):
    """The paper run (frames cut to 20 s) and the EKF's output with and without MLLA."""
    tmp = tmp_path_factory.mktemp("plots")
    ds = replace(paper.dataset, frames=paper.dataset.frames[:100])
    run = write_dataset(ds, tmp / "run")
    out = {}
    for name, use in (("vins", False), ("mlla", True)):
        res = run_ekf(ds, Config(), use_mlla=use)
        out[name] = (res, write_result(tmp / name, res, {}))
    return ds, run, out


def test_plotted_errors_are_the_metrics_errors(outputs):
    ds, _, out = outputs
    res, path = out["mlla"]
    est = read_estimate(path)
    assert est.name == "mlla"
    e = estimate_errors(ds.groundtruth, est)
    # trajectory.tum keeps 9 decimals of position, covariance.csv 10 significant digits.
    np.testing.assert_allclose(e.err_m, position_errors(res, ds.groundtruth), atol=1e-6)
    np.testing.assert_allclose(e.sigma_m, np.sqrt(np.einsum("nii->ni", res.cov_pos)), rtol=1e-6)
    np.testing.assert_allclose(e.nees, nees(position_errors(res, ds.groundtruth), res.cov_pos), rtol=1e-4)


def test_cli_plot_writes_three_figures(outputs, tmp_path):
    _, run, out = outputs
    res = mlla("plot", str(run), str(out["vins"][1]), str(out["mlla"][1]), "--out", str(tmp_path / "fig"))
    assert res.returncode == 0, res.stderr
    for name, size in (("trajectory.png", (7, 6)), ("position_error.png", (9, 8)), ("nees.png", (9, 4.5))):
        img = imread(tmp_path / "fig" / name)
        assert img.shape[:2] == (round(size[1] * 120), round(size[0] * 120))
        assert img[..., :3].std() > 0.05  # not blank
    assert_one_line_error(mlla("plot", str(run), str(out["vins"][1]), "--out", str(tmp_path / "fig")), "already exists")


def test_plot_bad_input(outputs, tmp_path):
    ds, run, out = outputs
    no_gt = tmp_path / "no_gt"
    shutil.copytree(run, no_gt)
    (no_gt / "groundtruth.tum").unlink()
    assert_one_line_error(mlla("plot", str(no_gt), str(out["vins"][1]), "--out", str(tmp_path / "f1")), "groundtruth.tum")
    assert not (tmp_path / "f1").exists()

    short = tmp_path / "short"
    shutil.copytree(out["vins"][1], short)
    lines = (short / "covariance.csv").read_text().splitlines()
    (short / "covariance.csv").write_text("\n".join(lines[:-1]) + "\n")
    with pytest.raises(DataError, match="covariance.csv: times differ"):
        read_estimate(short)
    assert_one_line_error(mlla("plot", str(run), str(short), "--out", str(tmp_path / "f2")), "covariance.csv")
    assert not (tmp_path / "f2").exists() and not list(tmp_path.glob(".f2*"))

    with pytest.raises(DataError, match="not an estimator output directory"):
        read_estimate(tmp_path / "missing")
    with pytest.raises(ValueError, match="at least one estimate"):
        plot_estimates(ds.groundtruth, [], tmp_path / "f3")
