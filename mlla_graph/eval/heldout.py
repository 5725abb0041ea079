"""Held-out scoring for runs without ground truth (a recorded traverse with GNSS): keep some
fixes for the estimator, score its trajectory at the times of the others."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from mlla_graph import MllaError
from mlla_graph.types import Dataset, PositionFix, Trajectory


def split_fixes(ds: Dataset, keep_every: int = 2) -> tuple[Dataset, list[PositionFix]]:
    """``ds`` keeping the fixes of index 0, keep_every, 2 keep_every, ...; and the others."""
    if keep_every < 2:
        raise MllaError(f"split_fixes: keep_every must be at least 2 (got {keep_every})")
    if not ds.fixes:
        raise MllaError("split_fixes: the run has no fixes")
    kept = [f for i, f in enumerate(ds.fixes) if i % keep_every == 0]
    held = [f for i, f in enumerate(ds.fixes) if i % keep_every != 0]
    return replace(ds, fixes=kept), held


def _positions_at(traj: Trajectory, t: np.ndarray) -> np.ndarray:
    return np.column_stack([np.interp(t, traj.t_s, traj.p_BinG_m[:, k]) for k in range(3)])


def score_heldout(trajectory: Trajectory, heldout: list[PositionFix], truth: Trajectory | None = None) -> dict:
    """Horizontal position error of ``trajectory`` (linear in time between its samples) at
    each held-out fix time within its span: against the held-out fix, or with ``truth``
    against the truth there (simulated data; times outside the truth's span are left out
    too). Returns ``n`` (scored), ``n_left_out`` (outside the span), ``rmse_m``, ``p50_m``,
    ``max_m`` (NaN when none is scored), ``t_s`` and ``err_m`` (per scored fix)."""
    t_fix = np.array([f.t_s for f in heldout], dtype=float)
    spans = [trajectory] if truth is None else [trajectory, truth]
    inside = np.ones(len(t_fix), dtype=bool)
    for tr in spans:
        inside &= (t_fix >= tr.t_s[0] - 1e-9) & (t_fix <= tr.t_s[-1] + 1e-9)
    t = t_fix[inside]
    if truth is None:
        ref = np.array([f.p_BinG_m for f, ok in zip(heldout, inside) if ok], dtype=float).reshape(-1, 3)
    else:
        ref = _positions_at(truth, t)
    err = np.linalg.norm(_positions_at(trajectory, t)[:, :2] - ref[:, :2], axis=1)
    nan = float("nan")
    return {
        "n": int(len(err)),
        "n_left_out": int(len(t_fix) - len(err)),
        "rmse_m": float(np.sqrt(np.mean(err**2))) if len(err) else nan,
        "p50_m": float(np.median(err)) if len(err) else nan,
        "max_m": float(err.max()) if len(err) else nan,
        "t_s": t.tolist(),
        "err_m": err.tolist(),
    }
