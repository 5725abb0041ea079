"""``mlla compare``: two campaigns paired by seed (eval/compare.py), on results databases
written with known metrics."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mlla_graph import DataError
from mlla_graph.config import Config
from mlla_graph.eval.compare import paired, paired_table
from mlla_graph.eval.experiments import CRB, canonical_json, config_hash
from mlla_graph.eval.store import CampaignMeta, RunRecord, open_campaign
from tests.test_cli import assert_one_line_error, mlla


def _campaign(path, rmse: dict[int, float], fixes: int, false: int, nees: float = 3.0, est: str = "ekf+mlla"):
    cfg = Config()
    with open_campaign(path, CampaignMeta(canonical_json(cfg), config_hash(cfg), None, "{}")) as store:
        for seed, x in rmse.items():
            metrics = {"rmse_pos_m": x, "nees_pos_mean": nees, "n_fixes_accepted": fixes, "n_false_fixes_accepted": false}
            store.add([RunRecord(seed, est, None, "h", "0.1.0", metrics),
                       RunRecord(seed, CRB, None, "h", "0.1.0", {"crb_pos_rms_m": 0.1})])
    return path


def test_the_seeds_both_hold_are_paired(tmp_path):
    """A on seeds 0-4, B on 1-5: seeds 1-4 pair; B - A per seed, its mean and standard error,
    B better in 3 of 4; the CRB rows (no RMSE) are no estimator to compare."""
    a = _campaign(tmp_path / "a", {0: 0.30, 1: 0.40, 2: 0.35, 3: 0.50, 4: 0.45}, fixes=100, false=2, nees=3.0)
    b = _campaign(tmp_path / "b", {1: 0.38, 2: 0.37, 3: 0.41, 4: 0.40, 5: 0.9}, fixes=120, false=6, nees=3.5)
    (row,) = paired([a], [b])
    d = np.array([0.38 - 0.40, 0.37 - 0.35, 0.41 - 0.50, 0.40 - 0.45])
    assert row.estimator == "ekf+mlla" and row.sweep_value is None and row.seeds == (1, 2, 3, 4)
    assert row.rmse_a == pytest.approx(0.425) and row.rmse_b == pytest.approx(0.39)
    assert row.diff_mean == pytest.approx(d.mean()) and row.diff_se == pytest.approx(d.std(ddof=1) / 2.0)
    assert row.n_better == 3
    assert (row.nees_a, row.nees_b, row.fixes_a, row.fixes_b) == (3.0, 3.5, 100.0, 120.0)
    assert row.false_a == pytest.approx(0.02) and row.false_b == pytest.approx(0.05)
    table = paired_table([row], "A", "B")
    assert "| ekf+mlla | 1-4 | 0.425 -> 0.390 | -0.035 +- 0.023 | 3 of 4 | 3.00 -> 3.50 | 100 -> 120 | 2.0 % -> 5.0 % |" in table


def test_a_side_of_several_directories_is_their_runs_together(tmp_path):
    whole = _campaign(tmp_path / "whole", {0: 0.3, 1: 0.4, 2: 0.5, 3: 0.6}, fixes=10, false=0)
    first = _campaign(tmp_path / "first", {0: 0.3, 1: 0.4}, fixes=10, false=0)
    second = _campaign(tmp_path / "second", {2: 0.5, 3: 0.6}, fixes=10, false=0)
    b = _campaign(tmp_path / "b", {0: 0.2, 1: 0.5, 2: 0.4, 3: 0.7}, fixes=10, false=1)
    assert paired([first, second], [b]) == paired([whole], [b])
    (row,) = paired([first, second], [b])
    assert row.seeds == (0, 1, 2, 3) and row.n_better == 2 and row.diff_mean == pytest.approx(0.0)
    with pytest.raises(DataError, match="holds ekf\\+mlla on seed 0 a second time"):
        paired([whole, first], [b])


def test_one_seed_has_no_standard_error(tmp_path):
    (row,) = paired([_campaign(tmp_path / "a", {7: 0.3}, 10, 0)], [_campaign(tmp_path / "b", {7: 0.25}, 0, 0)])
    assert math.isnan(row.diff_se) and math.isnan(row.false_b) and row.n_better == 1
    assert "| ekf+mlla | 7 | 0.300 -> 0.250 | -0.050 | 1 of 1 |" in paired_table([row], "A", "B")


def test_cli_compare_prints_the_table_and_refuses_bad_input(tmp_path):
    a = _campaign(tmp_path / "a", {0: 0.3, 1: 0.4, 2: 0.5}, fixes=50, false=1)
    b = _campaign(tmp_path / "b", {0: 0.3, 1: 0.3, 2: 0.63}, fixes=40, false=0)
    res = mlla("compare", "--a", str(a), "--b", str(b))
    assert res.returncode == 0, res.stderr
    assert res.stdout.splitlines()[:2] == [f"A: {a}  ", f"B: {b}"]
    assert "| ekf+mlla | 0-2 | 0.400 -> 0.410 | +0.010 +- 0.067 | 1 of 3 | 3.00 -> 3.00 | 50 -> 40 | 2.0 % -> 0.0 % |" in res.stdout
    assert_one_line_error(mlla("compare", "--a", str(a), "--b", str(tmp_path / "none")), "none/results.sqlite",
                          "no results database")
    other = _campaign(tmp_path / "other", {5: 0.3}, fixes=1, false=0)
    assert_one_line_error(mlla("compare", "--a", str(a), "--b", str(other)), "hold no run of the same estimator")
    assert_one_line_error(mlla("compare", "--a", str(a), str(a), "--b", str(b)), "a second time on its side")
