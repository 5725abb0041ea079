"""Numeric CSV tables with a header: strict reading with errors that name file, line and
field, and deterministic writing (same array -> same bytes)."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np

from mlla_graph import data_error

FLOAT_FORMAT = "%.12g"


def write_table(path: Path, columns: list[str], rows: np.ndarray, formats: list[str] | None = None) -> None:
    """Write a header line and one line per row; ``formats`` per column (default %.12g)."""
    rows = np.asarray(rows, dtype=float).reshape(-1, len(columns))
    fmt = ",".join(formats or [FLOAT_FORMAT] * len(columns))
    with open(path, "w", newline="\n") as fh:
        fh.write(",".join(columns) + "\n")
        if len(rows):
            np.savetxt(fh, rows, fmt=fmt, delimiter=",")


def read_table(
    path: Path,
    required: list[str],
    optional: tuple[str, ...] = (),
    integer: tuple[str, ...] = (),
    delimiter: str = ",",
) -> dict[str, np.ndarray]:
    """Read a CSV (fields separated by ``delimiter``) with a header naming at least
    ``required``; every value must be a finite number (``integer`` columns whole numbers).
    Returns one float64 array per column found. Raises DataError naming the file, the line
    and the field on the first problem."""
    path = Path(path)
    try:
        with open(path, newline="") as fh:
            reader = csv.reader(fh, delimiter=delimiter)
            header = next(reader, None)
            if header is None:
                raise data_error(path, "file is empty (expected a header line)", line=1)
            header = [h.strip() for h in header]
            missing = [c for c in required if c not in header]
            if missing:
                raise data_error(path, f"missing column(s) {', '.join(missing)} in header", line=1)
            unknown = [c for c in header if c not in required and c not in optional]
            if unknown:
                raise data_error(path, f"unexpected column(s) {', '.join(unknown)} in header", line=1)
            if len(set(header)) != len(header):
                raise data_error(path, "duplicate column name in header", line=1)
            lines = list(reader)
    except OSError as err:
        raise data_error(path, f"cannot read: {err.strerror}") from None
    except UnicodeDecodeError:
        raise data_error(path, "not a text file") from None
    values = np.empty((len(lines), len(header)))
    for i, row in enumerate(lines):
        lineno = i + 2
        if len(row) != len(header):
            raise data_error(path, f"expected {len(header)} fields, found {len(row)}", line=lineno)
        for j, text in enumerate(row):
            try:
                x = float(text)
            except ValueError:
                raise data_error(path, f"'{text.strip()}' is not a number", line=lineno, field=header[j]) from None
            if not math.isfinite(x):
                raise data_error(path, f"value {text.strip()} is not finite", line=lineno, field=header[j])
            if header[j] in integer and x != int(x):
                raise data_error(path, f"value {text.strip()} is not a whole number", line=lineno, field=header[j])
            values[i, j] = x
    return {name: values[:, j] for j, name in enumerate(header)}


def require_increasing(path: Path, t: np.ndarray, field: str = "t", strict: bool = True) -> None:
    """DataError at the first sample whose time does not increase."""
    dt = np.diff(t)
    bad = np.nonzero(dt <= 0 if strict else dt < 0)[0]
    if len(bad):
        i = int(bad[0]) + 1
        raise data_error(
            path, f"time goes backwards or repeats ({t[i]:.9g} after {t[i - 1]:.9g})", line=i + 2, field=field
        )
