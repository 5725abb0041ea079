"""TUM trajectory files (``t x y z qx qy qz qw``, space separated, '#' comments), the
format evo reads. Poses are of B in G."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from mlla_graph import data_error
from mlla_graph.types import Trajectory

_TUM_FIELDS = ("t", "x", "y", "z", "qx", "qy", "qz", "qw")
_TUM_QUAT_NORM_TOL = 1e-3


def read_tum(path: str | Path) -> Trajectory:
    """Read and validate a TUM trajectory (``t x y z qx qy qz qw``; '#' starts a comment).

    Raises ``DataError`` naming the file, line and field for a wrong column count, a
    non-numeric or non-finite value, a time that does not increase, or a quaternion whose
    norm is not 1 within 1e-3. Quaternions are normalised.
    """
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as err:
        raise data_error(path, f"cannot read TUM file: {err.strerror}") from None
    rows: list[list[float]] = []
    for number, raw in enumerate(text.splitlines(), start=1):
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        cols = line.split()
        if len(cols) != len(_TUM_FIELDS):
            raise data_error(path, f"expected 8 columns (t x y z qx qy qz qw), got {len(cols)}", line=number)
        values: list[float] = []
        for name, col in zip(_TUM_FIELDS, cols):
            try:
                value = float(col)
            except ValueError:
                raise data_error(path, f"expected a number, got '{col}'", line=number, field=name) from None
            if not math.isfinite(value):
                raise data_error(path, f"expected a finite number, got '{col}'", line=number, field=name)
            values.append(value)
        if rows and values[0] <= rows[-1][0]:
            raise data_error(
                path, f"time {values[0]!r} s does not increase (previous {rows[-1][0]!r} s)", line=number, field="t"
            )
        norm = math.sqrt(sum(v * v for v in values[4:]))
        if abs(norm - 1.0) > _TUM_QUAT_NORM_TOL:
            raise data_error(path, f"quaternion norm {norm:.6g}, expected 1", line=number, field="qx qy qz qw")
        rows.append(values)
    if not rows:
        raise data_error(path, "no poses in TUM file")
    data = np.array(rows)
    return Trajectory(t_s=data[:, 0], p_BinG_m=data[:, 1:4], q_BtoG=data[:, 4:8] / np.linalg.norm(data[:, 4:8], axis=1, keepdims=True))


def write_tum(path: str | Path, traj: Trajectory) -> None:
    """Write a TUM file with fixed formatting (same trajectory, same bytes).

    Time with 9 decimals (ns), positions with 6 (um), quaternions with 9, canonical sign.
    """
    q = Rotation.from_quat(traj.q_BtoG).as_quat(canonical=True)
    lines = ["# t x y z qx qy qz qw"]
    for t, p, qk in zip(traj.t_s, traj.p_BinG_m, q):
        lines.append(
            f"{t:.9f} {p[0]:.6f} {p[1]:.6f} {p[2]:.6f} {qk[0]:.9f} {qk[1]:.9f} {qk[2]:.9f} {qk[3]:.9f}"
        )
    Path(path).write_text("\n".join(lines) + "\n")
