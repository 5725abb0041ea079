"""TUM trajectory files (``t x y z qx qy qz qw``, space separated, '#' comments), the
format evo reads. Poses are of B in G."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from mlla_graph import data_error
from mlla_graph.types import Trajectory

TUM_FIELDS = ("t", "x", "y", "z", "qx", "qy", "qz", "qw")


def read_tum(path: str | Path) -> Trajectory:
    """Read and validate a TUM file: 8 finite numbers a line, time strictly increasing,
    unit quaternions (within 1e-3; they are renormalised)."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as err:
        raise data_error(path, f"cannot read: {err.strerror}") from None
    rows, linenos = [], []
    for lineno, line in enumerate(text.splitlines(), start=1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        parts = line.split()
        if len(parts) != len(TUM_FIELDS):
            raise data_error(path, f"expected 8 values (t x y z qx qy qz qw), found {len(parts)}", line=lineno)
        row = []
        for name, s in zip(TUM_FIELDS, parts):
            try:
                x = float(s)
            except ValueError:
                raise data_error(path, f"'{s}' is not a number", line=lineno, field=name) from None
            if not math.isfinite(x):
                raise data_error(path, f"value {s} is not finite", line=lineno, field=name)
            row.append(x)
        rows.append(row)
        linenos.append(lineno)
    if not rows:
        raise data_error(path, "no poses in file")
    a = np.array(rows)
    dt = np.diff(a[:, 0])
    bad = np.nonzero(dt <= 0)[0]
    if len(bad):
        raise data_error(path, "time goes backwards or repeats", line=linenos[int(bad[0]) + 1], field="t")
    norms = np.linalg.norm(a[:, 4:8], axis=1)
    bad = np.nonzero(np.abs(norms - 1.0) > 1e-3)[0]
    if len(bad):
        raise data_error(path, f"quaternion norm {norms[bad[0]]:.6g} is not 1", line=linenos[int(bad[0])], field="qw")
    return Trajectory(t_s=a[:, 0], p_BinG_m=a[:, 1:4], q_BtoG=a[:, 4:8] / norms[:, None])


def write_tum(path: str | Path, traj: Trajectory) -> None:
    """Fixed formatting, so the same trajectory gives the same bytes."""
    rows = np.column_stack([traj.t_s, traj.p_BinG_m, traj.q_BtoG])
    np.savetxt(Path(path), rows, fmt=["%.6f"] + ["%.9f"] * 3 + ["%.12f"] * 4, delimiter=" ")
