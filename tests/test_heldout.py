"""Held-out scoring (eval/heldout.py): the split and the horizontal errors at held-out times."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from mlla_graph import MllaError
from mlla_graph.eval.heldout import score_heldout, split_fixes
from mlla_graph.types import PositionFix, Trajectory
from tests.test_dataset import small_dataset


def _fix(t: float, p) -> PositionFix:
    return PositionFix(t, np.asarray(p, dtype=float), 0.01 * np.eye(3))


def _line(t: np.ndarray) -> Trajectory:
    """Straight line along x at 2 m/s."""
    return Trajectory(t, np.column_stack([2.0 * t, 0 * t, 0 * t]), np.tile([0.0, 0, 0, 1], (len(t), 1)))


def test_split_keeps_every_other_fix():
    ds = small_dataset()
    ds5 = replace(ds, fixes=[_fix(float(t), [t, 0, 0]) for t in range(5)])
    given, held = split_fixes(ds5)
    assert [f.t_s for f in given.fixes] == [0.0, 2.0, 4.0] and [f.t_s for f in held] == [1.0, 3.0]
    assert given.imu is ds5.imu
    given3, held3 = split_fixes(ds5, keep_every=3)
    assert [f.t_s for f in given3.fixes] == [0.0, 3.0] and [f.t_s for f in held3] == [1.0, 2.0, 4.0]


def test_split_errors():
    ds = small_dataset()
    with pytest.raises(MllaError, match="keep_every"):
        split_fixes(ds, keep_every=1)
    with pytest.raises(MllaError, match="no fixes"):
        split_fixes(replace(ds, fixes=None))


def test_score_against_the_heldout_fixes():
    traj = _line(np.array([0.0, 2.0, 4.0]))
    # 0.5 m off horizontally (0.3, 0.4) and 7 m vertically, which is not scored; t = 6 is outside
    held = [_fix(1.0, [2.3, 0.4, 7.0]), _fix(3.0, [6.0, 0.0, -7.0]), _fix(6.0, [12.0, 0.0, 0.0])]
    s = score_heldout(traj, held)
    assert s["n"] == 2 and s["n_left_out"] == 1 and s["t_s"] == [1.0, 3.0]
    np.testing.assert_allclose(s["err_m"], [0.5, 0.0], atol=1e-12)
    assert s["rmse_m"] == pytest.approx(np.sqrt(0.125)) and s["max_m"] == pytest.approx(0.5)
    assert s["p50_m"] == pytest.approx(0.25)


def test_score_against_the_truth():
    traj = _line(np.array([0.0, 2.0, 4.0]))
    truth = Trajectory(np.array([0.5, 4.0]), np.array([[1.0, 1.0, 0.0], [8.0, 1.0, 0.0]]), np.tile([0.0, 0, 0, 1], (2, 1)))
    held = [_fix(0.2, [0.0, 0.0, 0.0]), _fix(1.0, [50.0, 0, 0]), _fix(3.0, [50.0, 0, 0])]
    s = score_heldout(traj, held, truth=truth)
    assert s["n"] == 2 and s["n_left_out"] == 1  # t = 0.2 is before the truth
    np.testing.assert_allclose(s["err_m"], [1.0, 1.0])


def test_nothing_to_score():
    s = score_heldout(_line(np.array([0.0, 1.0])), [_fix(5.0, [0, 0, 0])])
    assert s["n"] == 0 and s["n_left_out"] == 1 and np.isnan(s["rmse_m"])
