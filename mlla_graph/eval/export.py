"""Estimator output files: trajectory.tum (evo-compatible), covariance.csv, metrics.json and,
when the estimator matched frames, matches.csv (one line per detection of a matched frame)."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np

from mlla_graph.data.atomic import atomic_directory
from mlla_graph.data.csvio import write_table
from mlla_graph.data.tum import write_tum
from mlla_graph.estimators.base import EstimatorResult
from mlla_graph.types import MatchRow

_UPPER3 = [(0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2)]
COV_COLUMNS = ["t"] + [f"p{'xyz'[i]}{'xyz'[j]}" for i, j in _UPPER3] + [f"r{'xyz'[i]}{'xyz'[j]}" for i, j in _UPPER3]
MATCH_COLUMNS = ["index" if f == "detection_index" else f for f in MatchRow._fields]  # matches.csv (README)


def write_matches(path: Path, rows: list[MatchRow]) -> None:
    """``MatchRow`` fields as columns (``MATCH_COLUMNS``); scores with 6 significant digits,
    NaN where none."""
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(MATCH_COLUMNS)
        for r in rows:
            w.writerow([f"{r.t_s:.6f}", r.detection_index, r.cls, f"{r.confidence:.4f}", f"{r.range_m:.4f}", r.outcome, r.landmark_id,
                        r.n_candidates, f"{r.mahalanobis:.6g}", f"{r.likelihood_ratio:.6g}", f"{r.reprojection_px:.6g}",
                        r.true_id])


def write_result(out: str | Path, result: EstimatorResult, metrics: dict, force: bool = False) -> Path:
    """Write an estimator's outputs atomically. ``covariance.csv`` holds the upper
    triangles of the position [m^2] and attitude (rotation vector in G) [rad^2] covariances;
    ``matches.csv`` (only when frames were matched) every matched frame's detections."""
    with atomic_directory(out, force) as tmp:
        write_tum(tmp / "trajectory.tum", result.trajectory)
        rows = np.column_stack(
            [result.trajectory.t_s]
            + [result.cov_pos[:, i, j] for i, j in _UPPER3]
            + [result.cov_att[:, i, j] for i, j in _UPPER3]
        )
        write_table(tmp / "covariance.csv", COV_COLUMNS, rows, ["%.6f"] + ["%.9e"] * 12)
        if result.match_rows:
            write_matches(tmp / "matches.csv", result.match_rows)
        (tmp / "metrics.json").write_text(json.dumps(metrics, indent=2, sort_keys=True) + "\n")
    return Path(out)
