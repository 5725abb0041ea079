"""Estimator output files: trajectory.tum (evo-compatible), covariance.csv, metrics.json."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from mlla_graph.data.atomic import atomic_directory
from mlla_graph.data.csvio import write_table
from mlla_graph.data.tum import write_tum
from mlla_graph.estimators.base import EstimatorResult

_UPPER3 = [(0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2)]
COV_COLUMNS = ["t"] + [f"p{'xyz'[i]}{'xyz'[j]}" for i, j in _UPPER3] + [f"r{'xyz'[i]}{'xyz'[j]}" for i, j in _UPPER3]


def write_result(out: str | Path, result: EstimatorResult, metrics: dict, force: bool = False) -> Path:
    """Write an estimator's outputs atomically. ``covariance.csv`` holds the upper
    triangles of the position [m^2] and attitude (rotation vector in G) [rad^2] covariances."""
    with atomic_directory(out, force) as tmp:
        write_tum(tmp / "trajectory.tum", result.trajectory)
        rows = np.column_stack(
            [result.trajectory.t_s]
            + [result.cov_pos[:, i, j] for i, j in _UPPER3]
            + [result.cov_att[:, i, j] for i, j in _UPPER3]
        )
        write_table(tmp / "covariance.csv", COV_COLUMNS, rows, ["%.6f"] + ["%.9e"] * 12)
        (tmp / "metrics.json").write_text(json.dumps(metrics, indent=2, sort_keys=True) + "\n")
    return Path(out)
