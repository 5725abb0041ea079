"""Search region of the matcher: k-sigma position ellipse (+) detectable area (paper §3.2,
Alg. 1 lines 1-6, Alg. 2-3).

All shapes live in the horizontal plane of G (x east, y north). Curved boundaries are
polygonised *circumscribed* (every vertex pushed out by ``1 / cos(step / 2)``), so each
polygon contains the exact ellipse, sector or circle and the search region never drops a
landmark that the exact region holds.

The Minkowski sum of two convex polygons is computed exactly by the linear edge merge
(Alg. 2): both boundaries are walked counter-clockwise from their lowest vertex and the
edges are merged by polar angle. The matcher's containment test does without the merged
vertices: the sum's edges are its operands' edges, each at the sum of the operands'
support values (``SearchRegion``). A sector wider than 180 deg is not convex; it is split
into convex pieces and the region is the union of the sums (the Minkowski sum
distributes over a union).
"""

from __future__ import annotations

import math
from functools import cached_property, lru_cache

import numpy as np
import shapely

# Smallest semi-axis kept for an ellipse [m]: a singular covariance still gives a polygon.
_MIN_SEMI_AXIS_M = 1e-6
# Tolerance of the half-plane containment test [m].
_CONTAIN_TOL_M = 1e-9


def ellipse_axes(cov_xy: np.ndarray, k_sigma: float) -> tuple[np.ndarray, np.ndarray]:
    """Semi-axes (2,) and principal directions (2x2, columns, det +1) of the k-sigma
    ellipse of a 2x2 covariance (Alg. 1 lines 1-2: eigen-decomposition)."""
    cov_xy = np.asarray(cov_xy, dtype=float)
    if cov_xy.shape != (2, 2):
        raise ValueError(f"cov_xy must be 2x2, got shape {cov_xy.shape}")
    eigval, eigvec = np.linalg.eigh(0.5 * (cov_xy + cov_xy.T))
    if eigvec[0, 0] * eigvec[1, 1] < eigvec[0, 1] * eigvec[1, 0]:  # det < 0
        eigvec[:, 1] = -eigvec[:, 1]
    semi = np.maximum(k_sigma * np.sqrt(np.maximum(eigval, 0.0)), _MIN_SEMI_AXIS_M)
    return semi, eigvec


@lru_cache(maxsize=8)
def _unit_polygon(n_vertices: int) -> np.ndarray:
    """Counter-clockwise polygon (n, 2) circumscribing the unit circle, first vertex on +x
    (read-only, shared)."""
    t = 2.0 * np.pi * np.arange(n_vertices) / n_vertices
    unit = np.stack([np.cos(t), np.sin(t)], axis=1) / math.cos(np.pi / n_vertices)
    unit.setflags(write=False)
    return unit


def ellipse_polygon(cov_xy: np.ndarray, k_sigma: float, n_vertices: int, center_xy=(0.0, 0.0)) -> np.ndarray:
    """Counter-clockwise polygon (n, 2) circumscribing the k-sigma ellipse."""
    semi, axes = ellipse_axes(cov_xy, k_sigma)
    return (_unit_polygon(n_vertices) * semi) @ axes.T + np.asarray(center_xy, dtype=float)


def in_confidence_ellipse(points_xy: np.ndarray, center_xy: np.ndarray, cov_xy: np.ndarray, k_sigma: float) -> np.ndarray:
    """Alg. 3: True where a point lies in the k-sigma ellipse, i.e. its Mahalanobis
    distance from the centre is at most k. ``center_xy`` may be (2,) or one per point."""
    d = np.atleast_2d(points_xy) - center_xy
    semi, axes = ellipse_axes(cov_xy, 1.0)
    z = (d @ axes) / semi  # coordinates along the principal axes in sigma units
    return np.einsum("ij,ij->i", z, z) <= k_sigma * k_sigma


def circle_polygon(center_xy: np.ndarray, radius_m: float, n_vertices: int) -> np.ndarray:
    """Counter-clockwise polygon (n, 2) circumscribing a circle."""
    t = 2.0 * np.pi * np.arange(n_vertices) / n_vertices
    r = radius_m / math.cos(np.pi / n_vertices)
    return np.asarray(center_xy, dtype=float) + r * np.stack([np.cos(t), np.sin(t)], axis=1)


def sector_polygons(
    apex_xy: np.ndarray, heading_rad: float, fov_rad: float, radius_m: float, n_vertices: int
) -> list[np.ndarray]:
    """Convex counter-clockwise pieces (each at most 180 deg) whose union circumscribes the
    sector of opening ``fov_rad`` about ``heading_rad`` (counter-clockwise from east).
    ``n_vertices`` is the vertex count a full circle would get."""
    apex = np.asarray(apex_xy, dtype=float)
    n_pieces = max(1, math.ceil(fov_rad / np.pi - 1e-12))
    piece = fov_rad / n_pieces
    n_seg = max(2, math.ceil(n_vertices * piece / (2.0 * np.pi)))
    step = piece / n_seg
    r = radius_m / math.cos(0.5 * step)
    out = []
    for k in range(n_pieces):
        t = heading_rad - 0.5 * fov_rad + k * piece + step * np.arange(n_seg + 1)
        poly = np.empty((n_seg + 2, 2))
        poly[0] = apex
        poly[1:, 0] = apex[0] + r * np.cos(t)
        poly[1:, 1] = apex[1] + r * np.sin(t)
        out.append(poly)
    return out


def _ccw_from_lowest(poly: np.ndarray) -> list[list[float]]:
    """Vertices as [x, y] float lists, counter-clockwise, starting at the lowest (then
    leftmost, then first) vertex."""
    x, y = poly[:, 0], poly[:, 1]
    signed_area2 = np.dot(x, _next(y)) - np.dot(y, _next(x))
    if signed_area2 < 0:
        poly = poly[::-1]
    lowest = (poly[:, 1] == poly[:, 1].min()).nonzero()[0]
    start = int(lowest[np.argmin(poly[lowest, 0])])
    return np.concatenate((poly[start:], poly[:start])).tolist()


def _next(a: np.ndarray) -> np.ndarray:
    """The array shifted by one along axis 0, cyclically: element i is a[i + 1]."""
    return np.concatenate((a[1:], a[:1]))


def minkowski_sum_convex(P: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """Minkowski sum of two convex polygons (Alg. 2), exact, O(n + m): merge the edges of
    both counter-clockwise boundaries by polar angle (compared by cross products).
    Returns the counter-clockwise vertices (k, 2); collinear vertices may remain."""
    p = _ccw_from_lowest(np.asarray(P, dtype=float))
    q = _ccw_from_lowest(np.asarray(Q, dtype=float))
    n, m = len(p), len(q)
    p += p[:2]
    q += q[:2]
    out = []
    i = j = 0
    while i < n or j < m:
        out.append((p[i][0] + q[j][0], p[i][1] + q[j][1]))
        if i == n:
            j += 1
        elif j == m:
            i += 1
        else:
            ex, ey = p[i + 1][0] - p[i][0], p[i + 1][1] - p[i][1]
            fx, fy = q[j + 1][0] - q[j][0], q[j + 1][1] - q[j][1]
            cross = ex * fy - ey * fx
            if cross >= 0.0:
                i += 1
            if cross <= 0.0:
                j += 1
    return np.array(out)


class SearchRegion:
    """Union of convex counter-clockwise polygons in G (x, y) (most often one), each given
    by its vertices (``pieces``) or as the Minkowski sum ``P (+) Q`` of two (``sums``).

    Containment is a vectorised half-plane test (numpy, no shapely call per point). The
    edges of a sum are those of its operands, so its half-planes are theirs, offset by the
    sum of the operands' support values. The vertices of a sum (Alg. 2) are merged only
    when ``pieces`` is read; ``polygon`` gives the shapely geometry for plots and
    diagnostics.
    """

    def __init__(self, pieces: tuple[np.ndarray, ...] = (), sums: tuple[tuple[np.ndarray, np.ndarray], ...] = ()):
        self._polygons = tuple(pieces)
        self._sums = tuple(sums)

    @cached_property
    def pieces(self) -> tuple[np.ndarray, ...]:
        """Vertices (k, 2) of each convex piece, counter-clockwise."""
        return self._polygons + tuple(minkowski_sum_convex(P, Q) for P, Q in self._sums)

    @cached_property
    def _half_planes(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """Per piece, inward unit normals (k, 2) of its edges and the least n . x (k,) of a
        point inside (tolerance included)."""
        planes = []
        for v in self._polygons:
            normal, start = _inward_normals(v)
            planes.append((normal, np.einsum("ij,ij->i", normal, start) - _CONTAIN_TOL_M))
        for P, Q in self._sums:
            normal = _inward_normals(P, Q)[0]
            support = (P @ normal.T).min(axis=0) + (Q @ normal.T).min(axis=0)
            planes.append((normal, support - _CONTAIN_TOL_M))
        return planes

    def contains_xy(self, points_xy: np.ndarray) -> np.ndarray:
        """True where a point (N, 2) lies in the region (boundary included)."""
        pts_T = np.atleast_2d(np.asarray(points_xy, dtype=float)).T
        inside = np.zeros(pts_T.shape[1], dtype=bool)
        for normal, limit in self._half_planes:
            inside |= (normal @ pts_T >= limit[:, None]).all(axis=0)
        return inside

    @cached_property
    def bounding_box(self) -> tuple[np.ndarray, np.ndarray]:
        """Lower and upper corners (2,) of the region's bounding box (a sum's is the sum of
        its operands' boxes)."""
        boxes = [(v.min(axis=0), v.max(axis=0)) for v in self._polygons]
        boxes += [(P.min(axis=0) + Q.min(axis=0), P.max(axis=0) + Q.max(axis=0)) for P, Q in self._sums]
        if len(boxes) == 1:
            return boxes[0]
        return np.min([lo for lo, _ in boxes], axis=0), np.max([hi for _, hi in boxes], axis=0)

    @cached_property
    def polygon(self) -> shapely.Geometry:
        return shapely.union_all([shapely.Polygon(v) for v in self.pieces])

    @property
    def area_m2(self) -> float:
        return float(self.polygon.area)


def _inward_normals(*polygons: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Inward unit normals (k, 2) of the edges of nonzero length of counter-clockwise
    polygons (n_i, 2), polygon after polygon, and the start vertex of each (k, 2)."""
    # One pass over all the polygons' edges: for a sum's two, 31 -> 22 us per region.
    v = np.concatenate(polygons)
    e = np.concatenate([_next(p) for p in polygons]) - v
    length = np.hypot(e[:, 0], e[:, 1])
    keep = length > 0
    if not keep.all():
        e, v, length = e.compress(keep, axis=0), v.compress(keep, axis=0), length[keep]
    normal = e[:, ::-1] * _TO_INWARD
    normal /= length[:, None]
    return normal, v


# Edge (x, y) -> (-y, x): the left normal, inward for a counter-clockwise polygon.
_TO_INWARD = np.array([-1.0, 1.0])


def search_region(
    p_CinG_xy: np.ndarray,
    heading_rad: float,
    cov_xy: np.ndarray,
    k_sigma: float,
    detectable_area: str,
    fov_rad: float,
    range_m: float,
    n_vertices: int,
) -> SearchRegion:
    """The search region (Alg. 1 line 6): k-sigma ellipse of ``cov_xy`` (centred at zero)
    (+) the detectable area with its apex at the camera: a sector of opening ``fov_rad``
    turned to ``heading_rad``, or a full circle when ``detectable_area == "circle"`` or
    the sector is 360 deg."""
    ellipse = ellipse_polygon(cov_xy, k_sigma, n_vertices)
    if detectable_area == "circle" or fov_rad >= 2.0 * np.pi:
        areas = [circle_polygon(p_CinG_xy, range_m, n_vertices)]
    elif detectable_area == "sector":
        areas = sector_polygons(p_CinG_xy, heading_rad, fov_rad, range_m, n_vertices)
    else:
        raise ValueError(f"detectable_area must be 'sector' or 'circle', got {detectable_area!r}")
    return SearchRegion(sums=tuple((ellipse, a) for a in areas))
