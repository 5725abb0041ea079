"""The map's spatial index for the matcher's preselection (paper Alg. 1-3, step 2 of
``matcher``): the map's x, y bucketed in square cells built once per map (``MapGrid``),
and per frame the map rows inside the search region grouped by class, paired with the
detections' predicted landmarks by a dense distance matrix or, for large regions, a
k-d tree (``RegionCandidates``).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from mlla_graph.mlla.search_region import SearchRegion
from mlla_graph.types import LandmarkClass

# The map grid: cell side [m], at most this many cells (coarser for a huge sparse map), and
# the margin a box is grown by before its cells are read [m].
_GRID_CELL_M = 10.0
_GRID_MAX_CELLS = 1 << 22
_GRID_PAD_M = 1e-3
# Region candidates x detections up to this many are paired by a dense distance matrix
# (a few MB), beyond by a k-d tree over the region's rows of the class.
_DENSE_PAIRS = 1 << 17


class MapGrid:
    """The map's x, y bucketed in square cells, for the rows near a box: per cell
    (row-major) its map rows, in map order."""

    def __init__(self, xy: np.ndarray):
        self.lo = xy.min(axis=0)
        extent = xy.max(axis=0) - self.lo
        self.cell = _GRID_CELL_M
        while np.prod(extent // self.cell + 1) > _GRID_MAX_CELLS:  # a huge sparse map
            self.cell *= 2.0
        self.nx, self.ny = ((extent // self.cell).astype(int) + 1).tolist()
        cell = ((xy[:, 1] - self.lo[1]) // self.cell).astype(np.intp) * self.nx
        cell += ((xy[:, 0] - self.lo[0]) // self.cell).astype(np.intp)
        self.rows = cell.argsort(kind="stable")
        self.start = np.zeros(self.nx * self.ny + 1, dtype=np.intp)
        np.cumsum(np.bincount(cell, minlength=self.nx * self.ny), out=self.start[1:])

    def rows_in(self, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        """Map rows in the cells that meet the box [lo, hi] (grown by _GRID_PAD_M): all the
        rows inside it, and more."""
        (i0, j0), (i1, j1) = ((np.array([lo, hi]) - self.lo + [[-_GRID_PAD_M], [_GRID_PAD_M]]) // self.cell).tolist()
        i0, j0, i1, j1 = max(int(i0), 0), max(int(j0), 0), min(int(i1), self.nx - 1), min(int(j1), self.ny - 1)
        if i0 > i1 or j0 > j1:
            return np.zeros(0, dtype=np.intp)
        start = self.start
        return np.concatenate(
            [self.rows[start[j * self.nx + i0]:start[j * self.nx + i1 + 1]] for j in range(j0, j1 + 1)]
        )

class RegionCandidates:
    """The frame's search region, the map rows inside it, and per class those rows with
    their x, y (shared by both passes)."""

    def __init__(self, region: SearchRegion, rows: np.ndarray, xy: np.ndarray, cls: np.ndarray):
        self.region = region
        self.rows = rows
        cls_rows = cls[rows]
        self.counts = np.bincount(cls_rows, minlength=len(LandmarkClass))  # rows per class value
        # Rows grouped by class (stable: in region order within a class), as slices.
        by_class = rows[cls_rows.argsort(kind="stable")]
        x, y = xy.take(by_class, axis=0).T
        ends = self.counts.cumsum().tolist()
        self.by_cls = {}
        self._xy = {}
        for k, (lo, hi) in enumerate(zip([0] + ends[:-1], ends)):
            if hi > lo:
                self.by_cls[k] = by_class[lo:hi]
                self._xy[k] = (x[lo:hi], y[lo:hi])
        self._trees: dict[int, cKDTree] = {}

    def near(self, k: int, x: np.ndarray, y: np.ndarray, radius2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pairs (i, j) of points (x_i, y_i) and the rows of class k (j: position in
        ``by_cls[k]``) with ``|p_i - xy_j|^2 <= radius2_i``, ordered by i, then j: by a
        dense distance matrix, or a k-d tree (built once) for more than ``_DENSE_PAIRS``
        combinations."""
        xk, yk = self._xy[k]
        if len(x) * len(xk) <= _DENSE_PAIRS:
            d2 = np.subtract.outer(x, xk)
            d2 *= d2
            dy = np.subtract.outer(y, yk)
            dy *= dy
            d2 += dy
            # Flat indices split by divmod replace np.nonzero of the 2-D mask (~10 us -> ~4 us).
            return np.divmod(np.flatnonzero(d2 <= radius2[:, None]), len(xk))
        if k not in self._trees:
            self._trees[k] = cKDTree(np.column_stack([xk, yk]))
        lists = self._trees[k].query_ball_point(np.column_stack([x, y]), np.sqrt(radius2))
        return np.arange(len(x)).repeat([len(v) for v in lists]), np.concatenate(lists).astype(np.intp)
