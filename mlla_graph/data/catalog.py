"""Landmark catalogs in the paper's appendix formats (CSV with a header).

craters: ``size, position_x, position_y, position_z, has_rim`` (size = diameter [m])
rocks:   ``size_x, size_y, size_z, position_x, position_y, position_z`` [m]

A leading ``id`` column is optional (written by this package, so that map entries keep the
id of the true landmark they were mapped from); without it the ids are the row numbers.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mlla_graph import data_error
from mlla_graph.data.csvio import read_table, write_table
from mlla_graph.types import LandmarkClass, Landmarks

CRATER_COLUMNS = ["size", "position_x", "position_y", "position_z", "has_rim"]
ROCK_COLUMNS = ["size_x", "size_y", "size_z", "position_x", "position_y", "position_z"]
_POSITION = ["position_x", "position_y", "position_z"]


def _ids(path: Path, table: dict[str, np.ndarray], id_offset: int) -> np.ndarray:
    if "id" not in table:
        return np.arange(len(table[_POSITION[0]]), dtype=np.int64) + id_offset
    ids = table["id"].astype(np.int64)
    _, first, counts = np.unique(ids, return_index=True, return_counts=True)
    if np.any(counts > 1):
        row = int(np.sort(first[counts > 1])[0])
        dup = np.nonzero(ids == ids[row])[0][1]
        raise data_error(path, f"duplicate id {ids[row]}", line=int(dup) + 2, field="id")
    return ids


def _require_positive(path: Path, table: dict[str, np.ndarray], fields: list[str]) -> None:
    for name in fields:
        bad = np.nonzero(table[name] <= 0)[0]
        if len(bad):
            raise data_error(path, f"size must be positive, got {table[name][bad[0]]:g}", line=int(bad[0]) + 2, field=name)


def read_craters(path: str | Path, id_offset: int = 0) -> Landmarks:
    path = Path(path)
    t = read_table(path, CRATER_COLUMNS, optional=("id",), integer=("id", "has_rim"))
    _require_positive(path, t, ["size"])
    bad = np.nonzero((t["has_rim"] != 0) & (t["has_rim"] != 1))[0]
    if len(bad):
        raise data_error(path, f"has_rim must be 0 or 1, got {t['has_rim'][bad[0]]:g}", line=int(bad[0]) + 2, field="has_rim")
    cls = np.where(t["has_rim"] == 1, LandmarkClass.CRATER_RIMMED, LandmarkClass.CRATER_FLAT).astype(np.int8)
    d = t["size"]
    return Landmarks(
        id=_ids(path, t, id_offset),
        cls=cls,
        position_m=np.stack([t[c] for c in _POSITION], axis=1).reshape(-1, 3),
        size_m=np.stack([d, d, np.zeros_like(d)], axis=1).reshape(-1, 3),
    )


def read_rocks(path: str | Path, id_offset: int = 0) -> Landmarks:
    path = Path(path)
    t = read_table(path, ROCK_COLUMNS, optional=("id",), integer=("id",))
    _require_positive(path, t, ["size_x", "size_y", "size_z"])
    n = len(t["size_x"])
    return Landmarks(
        id=_ids(path, t, id_offset),
        cls=np.full(n, LandmarkClass.ROCK, dtype=np.int8),
        position_m=np.stack([t[c] for c in _POSITION], axis=1).reshape(-1, 3),
        size_m=np.stack([t["size_x"], t["size_y"], t["size_z"]], axis=1).reshape(-1, 3),
    )


def write_craters(path: str | Path, lm: Landmarks) -> None:
    sel = lm.subset(lm.cls != LandmarkClass.ROCK)
    rows = np.column_stack([sel.id, sel.size_m[:, 0], sel.position_m, sel.cls == LandmarkClass.CRATER_RIMMED])
    write_table(Path(path), ["id", *CRATER_COLUMNS], rows, ["%d", "%.6f", "%.6f", "%.6f", "%.6f", "%d"])


def write_rocks(path: str | Path, lm: Landmarks) -> None:
    sel = lm.subset(lm.cls == LandmarkClass.ROCK)
    rows = np.column_stack([sel.id, sel.size_m, sel.position_m])
    write_table(Path(path), ["id", *ROCK_COLUMNS], rows, ["%d"] + ["%.6f"] * 6)


def read_catalog(craters_path: str | Path | None, rocks_path: str | Path | None) -> Landmarks:
    """Craters and rocks as one set. Without id columns, rock ids follow the crater ids."""
    parts = []
    if craters_path is not None:
        parts.append(read_craters(craters_path))
    if rocks_path is not None:
        offset = int(parts[0].id.max()) + 1 if parts and len(parts[0]) else 0
        parts.append(read_rocks(rocks_path, id_offset=offset))
    lm = Landmarks.concat(*parts) if parts else Landmarks.empty()
    if len(np.unique(lm.id)) != len(lm):
        raise data_error(rocks_path, "rock ids collide with crater ids", field="id")
    return lm
