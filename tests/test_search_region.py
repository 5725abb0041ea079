"""Search region (paper Alg. 1-3): Minkowski sum against brute-force references."""

from __future__ import annotations

import math

import numpy as np
import pytest
import shapely

from mlla_graph.mlla.search_region import (
    SearchRegion,
    circle_polygon,
    ellipse_axes,
    ellipse_polygon,
    in_confidence_ellipse,
    minkowski_sum_convex,
    search_region,
    sector_polygons,
)


def _random_cov(rng, scale=5.0):
    A = rng.normal(0.0, scale, (2, 2))
    return A @ A.T + 1e-3 * np.eye(2)


def test_ellipse_axes_are_the_eigen_decomposition():
    cov = np.array([[4.0, 1.5], [1.5, 1.0]])
    semi, axes = ellipse_axes(cov, 3.0)
    w, _ = np.linalg.eigh(cov)
    np.testing.assert_allclose(semi, 3.0 * np.sqrt(w))
    np.testing.assert_allclose(axes @ np.diag((semi / 3.0) ** 2) @ axes.T, cov, atol=1e-12)
    assert np.linalg.det(axes) > 0


def test_in_confidence_ellipse_is_mahalanobis_at_most_k():
    rng = np.random.default_rng(0)
    for _ in range(20):
        cov, c = _random_cov(rng), rng.normal(0, 10, 2)
        pts = c + rng.normal(0.0, 8.0, (500, 2))
        d = pts - c
        m2 = np.einsum("ij,ij->i", d, np.linalg.solve(cov, d.T).T)
        np.testing.assert_array_equal(in_confidence_ellipse(pts, c, cov, 3.0), m2 <= 9.0)


def test_ellipse_polygon_circumscribes_the_ellipse():
    rng = np.random.default_rng(1)
    cov = _random_cov(rng)
    poly = SearchRegion((ellipse_polygon(cov, 3.0, 32),))
    semi, axes = ellipse_axes(cov, 3.0)
    t = np.linspace(0, 2 * np.pi, 2000)
    boundary = (np.stack([np.cos(t), np.sin(t)], 1) * semi) @ axes.T
    assert poly.contains_xy(boundary).all()
    exact_area = math.pi * semi[0] * semi[1]
    assert exact_area < poly.area_m2 < exact_area * 1.01


@pytest.mark.parametrize("seed", range(5))
def test_minkowski_sum_equals_hull_of_vertex_sums(seed):
    """Edge merge vs the brute force: convex hull of all pairwise vertex sums."""
    rng = np.random.default_rng(seed)
    for _ in range(10):
        P = ellipse_polygon(_random_cov(rng), 3.0, int(rng.integers(8, 40)), rng.normal(0, 5, 2))
        Q = sector_polygons(rng.normal(0, 20, 2), rng.uniform(-np.pi, np.pi), rng.uniform(0.1, np.pi), rng.uniform(5, 150), 32)[0]
        S = minkowski_sum_convex(P, Q)
        ref = shapely.MultiPoint((P[:, None, :] + Q[None, :, :]).reshape(-1, 2)).convex_hull
        got = shapely.Polygon(S)
        assert got.is_valid
        assert abs(got.area - ref.area) <= 1e-9 * ref.area
        assert got.symmetric_difference(ref).area <= 1e-9 * ref.area
        lo, hi = np.min(S, 0) - 5, np.max(S, 0) + 5
        pts = rng.uniform(lo, hi, (3000, 2))
        ours = SearchRegion((S,)).contains_xy(pts)
        theirs = shapely.contains_xy(ref, pts[:, 0], pts[:, 1])
        near = shapely.distance(ref.exterior, shapely.points(pts)) < 1e-6
        np.testing.assert_array_equal(ours[~near], theirs[~near])


@pytest.mark.parametrize("seed", range(3))
def test_sum_region_equals_its_merged_polygon(seed):
    """A region given as a sum tests containment by the operands' half-planes and support
    values: the same as the merged polygon, and its bounding circle holds every vertex."""
    rng = np.random.default_rng(seed)
    for _ in range(10):
        P = ellipse_polygon(_random_cov(rng), 3.0, 32)
        Q = sector_polygons(rng.normal(0, 20, 2), rng.uniform(-np.pi, np.pi), rng.uniform(0.1, np.pi), rng.uniform(5, 150), 32)[0]
        summed, merged = SearchRegion(sums=((P, Q),)), SearchRegion((minkowski_sum_convex(P, Q),))
        np.testing.assert_array_equal(summed.pieces[0], merged.pieces[0])
        lo, hi = np.min(merged.pieces[0], 0) - 5, np.max(merged.pieces[0], 0) + 5
        pts = rng.uniform(lo, hi, (3000, 2))
        near = shapely.distance(merged.polygon.exterior, shapely.points(pts)) < 1e-6
        np.testing.assert_array_equal(summed.contains_xy(pts)[~near], merged.contains_xy(pts)[~near])
        np.testing.assert_allclose(summed.bounding_box, merged.bounding_box, rtol=0, atol=1e-9)


def test_minkowski_sum_with_a_point_is_a_translation():
    P = ellipse_polygon(np.diag([4.0, 1.0]), 3.0, 16)
    S = minkowski_sum_convex(P, np.array([[2.0, 3.0], [2.0, 3.0], [2.0, 3.0]]))
    assert shapely.Polygon(S).symmetric_difference(shapely.Polygon(P + [2.0, 3.0])).area < 1e-9


def _exact_member(pts, cov, k, apex, heading, fov, radius, circle):
    """Brute force of the exact (not polygonised) region: q is in E (+) A iff the
    Mahalanobis distance from q to the detectable area A is at most k, i.e. the Euclidean
    distance after whitening (x -> x L, L L^T = cov^-1). A is a fine inscribed polygon
    (4000 arc points, so it lies inside the exact area and its error is < 1 mm here)."""
    half = np.pi if circle else 0.5 * fov
    t = heading + np.linspace(-half, half, 4000)
    arc = apex + radius * np.stack([np.cos(t), np.sin(t)], 1)
    area = arc if circle else np.vstack([apex, arc])
    L = np.linalg.cholesky(np.linalg.inv(cov))
    white = shapely.Polygon(area @ L)
    return shapely.distance(white, shapely.points(pts @ L)) <= k


@pytest.mark.parametrize(
    "fov_deg, circle",
    [(60.0, False), (150.0, False), (180.0, False), (240.0, False), (359.0, False), (360.0, False), (60.0, True)],
)
def test_search_region_holds_the_exact_sum_and_is_tight(fov_deg, circle):
    rng = np.random.default_rng(int(fov_deg) + circle)
    for _ in range(3):
        cov = _random_cov(rng, 2.0)
        apex, heading, radius = rng.normal(0, 50, 2), rng.uniform(-np.pi, np.pi), rng.uniform(20, 60)
        fov = math.radians(fov_deg)
        reg = search_region(apex, heading, cov, 3.0, "circle" if circle else "sector", fov, radius, 32)
        lo, hi = np.min(np.vstack(reg.pieces), 0) - 2, np.max(np.vstack(reg.pieces), 0) + 2
        pts = rng.uniform(lo, hi, (2000, 2))
        exact = _exact_member(pts, cov, 3.0, apex, heading, fov, radius, circle)
        ours = reg.contains_xy(pts)
        assert np.all(ours[exact]), "the polygon region must hold the exact region"
        box_area = np.prod(hi - lo)
        excess = (ours & ~exact).mean() * box_area
        print(f"fov {fov_deg} circle {circle}: area excess {excess / (exact.mean() * box_area):.4f}")
        assert excess <= 0.02 * exact.mean() * box_area
        # Its stated area is the area of the points it holds (20 000 uniform points: 1-2 % sampling error).
        many = rng.uniform(lo, hi, (20000, 2))
        assert reg.area_m2 == pytest.approx(reg.contains_xy(many).mean() * box_area, rel=0.05)


def test_wide_sector_is_split_into_convex_pieces():
    pieces = sector_polygons(np.zeros(2), 0.0, math.radians(300.0), 10.0, 32)
    assert len(pieces) == 2
    for p in pieces:
        assert shapely.Polygon(p).convex_hull.area == pytest.approx(shapely.Polygon(p).area)


def test_circle_polygon_and_bounding_box():
    c = circle_polygon(np.array([3.0, -2.0]), 10.0, 32)
    reg = SearchRegion((c,))
    lo, hi = reg.bounding_box
    np.testing.assert_array_equal(lo, c.min(axis=0))
    np.testing.assert_array_equal(hi, c.max(axis=0))
    two = SearchRegion((c, c + 30.0))
    np.testing.assert_array_equal(two.bounding_box, [c.min(axis=0), c.max(axis=0) + 30.0])
    assert reg.contains_xy(np.array([[3.0, -2.0], [12.9, -2.0]])).all()
    assert not reg.contains_xy(np.array([[14.0, -2.0]]))[0]


def test_degenerate_covariance_gives_the_sector_itself():
    reg = search_region(np.zeros(2), 0.0, np.zeros((2, 2)), 3.0, "sector", math.radians(60), 100.0, 32)
    sector = shapely.Polygon(sector_polygons(np.zeros(2), 0.0, math.radians(60), 100.0, 32)[0])
    assert reg.area_m2 == pytest.approx(sector.area, rel=1e-6)


def test_bad_inputs():
    with pytest.raises(ValueError, match="2x2"):
        ellipse_axes(np.eye(3), 3.0)
    with pytest.raises(ValueError, match="detectable_area"):
        search_region(np.zeros(2), 0.0, np.eye(2), 3.0, "square", 1.0, 10.0, 32)


def test_inward_normals_of_several_polygons_are_each_polygons_in_turn():
    """One pass over two polygons' edges (a sum's half-planes) gives each polygon's unit
    inward normals and start vertices, polygon after polygon; zero-length edges are left out."""
    from mlla_graph.mlla.search_region import _inward_normals

    P = ellipse_polygon(np.array([[2.0, 0.5], [0.5, 1.0]]), 3.0, 16)
    Q = np.array([[0.0, 0.0], [4.0, 0.0], [4.0, 0.0], [4.0, 3.0], [0.0, 3.0]])  # a repeated vertex
    normal, start = _inward_normals(P, Q)
    parts = [_inward_normals(v) for v in (P, Q)]
    assert np.array_equal(normal, np.concatenate([n for n, _ in parts]))
    assert np.array_equal(start, np.concatenate([s for _, s in parts]))
    assert len(normal) == len(P) + len(Q) - 1
    assert np.allclose(np.hypot(normal[:, 0], normal[:, 1]), 1.0)
    centre = Q.mean(axis=0)  # inside Q: on the inner side of each of its edges
    assert np.all(np.einsum("ij,ij->i", parts[1][0], centre - parts[1][1]) > 0)
    assert np.all(np.einsum("ij,ij->i", parts[0][0], -parts[0][1]) > 0)  # P is centred on the origin
