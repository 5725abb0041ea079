"""Monte Carlo helpers: the NEES consistency test against chi-square, the summary table,
and the estimator registry."""

from __future__ import annotations

import numpy as np
import pytest

from mlla_graph.config import Config
from mlla_graph.eval.montecarlo import RunOutcome, consistency, run_monte_carlo, summarize


def test_consistency_of_honest_and_overconfident_nees():
    rng = np.random.default_rng(11)
    honest = [np.sum(rng.standard_normal((500, 3)) ** 2, axis=1) for _ in range(20)]
    c = consistency(honest, 3)
    assert (c.lower, c.upper) == pytest.approx((2.02, 4.16), abs=0.01)  # chi2(60) / 20
    assert c.lower < c.mean < c.upper
    assert c.fraction_inside > 0.9
    over = consistency([4.0 * x for x in honest], 3)  # sigmas half the true ones
    assert over.mean > c.upper and over.fraction_inside < 0.05


def test_summary_table():
    def outcome(seed, name, rmse):
        m = {"rmse_pos_m": rmse, "rmse_ori_deg": 0.1, "n_false_fixes_accepted": seed, "realtime_factor": 100.0}
        x = np.full(10, 3.0)
        return RunOutcome(seed, name, m, np.arange(10.0), x, x)

    table = summarize([outcome(0, "a", 1.0), outcome(1, "a", 3.0), outcome(0, "b", 0.5)])
    assert list(table) == ["a", "b"]
    assert table["a"]["runs"] == 2 and table["a"]["rmse_pos_m_mean"] == 2.0
    assert table["a"]["rmse_pos_m_std"] == pytest.approx(np.sqrt(2.0))
    assert table["b"]["rmse_pos_m_std"] == 0.0 and table["a"]["false_fixes_accepted_mean"] == 0.5


def test_unknown_estimator_is_refused():
    """(ekf-nocal against ekf: tests/test_ekf.py, test_paper_scenario_mlla_removes_the_drift.)"""
    with pytest.raises(ValueError, match="unknown estimator"):
        run_monte_carlo(Config(), [0], ["ekf-magic"])
