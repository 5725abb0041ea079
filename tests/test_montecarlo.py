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
    assert table["a"]["false_fixes_overlapping_mean"] is None  # runs that did not count them
    counted = [outcome(0, "a", 1.0), outcome(1, "a", 3.0)]
    for k, o in enumerate(counted):
        o.metrics["n_false_fixes_overlapping"] = k
    assert summarize(counted)["a"]["false_fixes_overlapping_mean"] == 0.5


def test_false_fixes_on_an_overlapping_landmark_are_counted_apart():
    """A 6 m crater (id 1) with a 2 m one inside it 1.5 m from its centre (id 2), a 2 m crater
    4.5 m away (id 3, rims 0.5 m apart) and a rock 1 m from it (id 4, 0.4 m: they touch):
    fixes of 2 for 1 and of 4 for 3 are false on an overlapping landmark, of 3 for 1 false
    only, of 1 for 1 right, of 2 for a box of no landmark (-1) false; a rejected one is not
    counted."""
    from types import SimpleNamespace

    from mlla_graph.estimators.base import FixRecord
    from mlla_graph.eval.metrics import fix_counts, overlapping
    from mlla_graph.types import LandmarkClass, Landmarks

    lm = Landmarks(id=np.array([1, 2, 3, 4]), cls=np.array([0, 0, 1, int(LandmarkClass.ROCK)], np.int8),
                   position_m=np.array([[0.0, 0.0, 0.0], [1.5, 0.0, 0.0], [4.5, 0.0, 0.0], [5.5, 0.0, 0.0]]),
                   size_m=np.array([[6.0, 6.0, 0.0], [2.0, 2.0, 0.0], [2.0, 2.0, 0.0], [0.4, 0.3, 0.4]]))
    np.testing.assert_array_equal(overlapping(lm, np.array([2, 3, 4, 2, 9]), np.array([1, 1, 3, 4, 1])),
                                  [True, False, True, False, False])

    def fix(matched, true, accepted=True):
        return FixRecord(0.0, "mlla", matched, true, accepted, 1.0)

    fixes = [fix(2, 1), fix(4, 3), fix(3, 1), fix(1, 1), fix(2, -1), fix(2, 1, accepted=False)]
    counts = fix_counts(SimpleNamespace(fixes=fixes), lm)
    assert counts["n_fixes_accepted"] == 5 and counts["n_false_fixes_accepted"] == 4
    assert counts["n_false_fixes_overlapping"] == 2
    assert "n_false_fixes_overlapping" not in fix_counts(SimpleNamespace(fixes=fixes))


def test_unknown_estimator_is_refused():
    """(ekf-nocal against ekf: tests/test_ekf.py, test_paper_scenario_mlla_removes_the_drift.)"""
    with pytest.raises(ValueError, match="unknown estimator"):
        run_monte_carlo(Config(), [0], ["ekf-magic"])
