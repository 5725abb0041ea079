"""The GTSAM reference baseline (estimators/graph/reference.py) on the simulated traverse with
synthetic fixes: keyframes at the fixes, accurate and consistent; and its script."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np

from mlla_graph.data.dataset import write_dataset
from mlla_graph.estimators.graph.reference import run_reference
from mlla_graph.eval.heldout import score_heldout, split_fixes
from mlla_graph.eval.metrics import compute_metrics
from tests.test_alignment import gnss_run

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "gtsam_reference.py"


def test_reference_on_simulated_fixes(paper):
    ds = gnss_run(paper.dataset, 20.0, 80.0, sigma_m=0.1)
    r = run_reference(ds)
    np.testing.assert_allclose(r.trajectory.t_s, np.arange(20.0, 80.5, 1.0))  # the start and every later fix
    assert len(r.fixes) == 60 and all(f.accepted and f.source == "external" for f in r.fixes)
    m = compute_metrics(r, ds.groundtruth)
    assert m.rmse_pos_m < 0.15  # measured 0.11 m with 0.1 m fixes
    assert m.nees_pos_mean < 4.5 and m.nees_ori_mean < 4.5  # 3 dof; measured 2.7 and 1.0
    given, held = split_fixes(ds)
    s = score_heldout(run_reference(given).trajectory, held, truth=ds.groundtruth)
    # causal: 1 s of IMU prediction after the last given fix (measured 0.18 m)
    assert s["n"] == 30 and s["n_left_out"] == 0 and s["rmse_m"] < 0.25


def test_script_writes_the_estimator_outputs(paper, tmp_path):
    run = write_dataset(gnss_run(paper.dataset, 20.0, 40.0), tmp_path / "run")
    res = subprocess.run([sys.executable, str(SCRIPT), str(run), "--out", str(tmp_path / "ref")], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    assert res.stdout.startswith("initial state from the data")
    for name in ("trajectory.tum", "covariance.csv", "metrics.json"):
        assert (tmp_path / "ref" / name).exists()
    metrics = json.loads((tmp_path / "ref" / "metrics.json").read_text())
    assert metrics["n_fixes_accepted"] == 20 and metrics["rmse_pos_m"] < 0.2
    bad = subprocess.run([sys.executable, str(SCRIPT), str(tmp_path / "nope"), "--out", str(tmp_path / "x")], capture_output=True, text=True)
    assert bad.returncode == 2 and len(bad.stderr.strip().splitlines()) == 1 and "not a run directory" in bad.stderr
