"""Terrain: relief synthesis, spline height/slope, crater carving, line of sight."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.interpolate import RegularGridInterpolator

from mlla_graph.config import CraterConfig, SceneConfig
from mlla_graph.types import LandmarkClass, Landmarks
from mlla_graph.world.terrain import (
    RIM_EXTENT_RADII,
    Terrain,
    carve_craters,
    crater_profile,
    gaussian_random_field,
    generate_relief,
)


@pytest.fixture(scope="module")
def relief() -> Terrain:
    return generate_relief(SceneConfig(), np.random.default_rng(7))


def _flat(size_m: float = 100.0, spacing_m: float = 0.5) -> Terrain:
    x = np.arange(-0.5 * size_m, 0.5 * size_m + 1e-9, spacing_m)
    return Terrain.from_heights(x, x, np.zeros((len(x), len(x))))


def _craters(xy, diameters, rimmed) -> Landmarks:
    xy = np.asarray(xy, dtype=float).reshape(-1, 2)
    d = np.asarray(diameters, dtype=float)
    cls = np.where(rimmed, LandmarkClass.CRATER_RIMMED, LandmarkClass.CRATER_FLAT).astype(np.int8)
    return Landmarks(
        id=np.arange(len(d), dtype=np.int64),
        cls=cls,
        position_m=np.column_stack([xy, np.zeros(len(d))]),
        size_m=np.column_stack([d, d, np.zeros(len(d))]),
    )


def test_relief_grid_rms_and_determinism(relief):
    cfg = SceneConfig()
    assert relief.bounds == (-125.0, 125.0, -125.0, 125.0)
    assert relief.heights_m.shape == (501, 501)
    # Relief and roughness are each scaled to their RMS; the sum is close to the root sum square.
    expected = np.hypot(cfg.relief_rms_m, cfg.roughness_rms_m)
    assert relief.heights_m.std() == pytest.approx(expected, rel=0.03)
    again = generate_relief(cfg, np.random.default_rng(7))
    other = generate_relief(cfg, np.random.default_rng(8))
    np.testing.assert_array_equal(again.heights_m, relief.heights_m)
    assert np.abs(other.heights_m - relief.heights_m).max() > 0.5


def test_random_field_covariance():
    # Covariance rms^2 exp(-r^2/L^2): correlation 1/e at lag L, e^-4 at 2 L (on a grid
    # spanning many correlation lengths, so the sample estimate is sharp).
    field = gaussian_random_field((600, 600), (1.0, 1.0), 2.0, 10.0, np.random.default_rng(1))
    assert field.std() == pytest.approx(2.0)
    var = np.mean(field * field)
    for lag, expected in ((10, np.exp(-1.0)), (20, np.exp(-4.0))):
        corr_x = np.mean(field[:-lag] * field[lag:]) / var
        corr_y = np.mean(field[:, :-lag] * field[:, lag:]) / var
        assert corr_x == pytest.approx(expected, abs=0.04)
        assert corr_y == pytest.approx(expected, abs=0.04)


def test_height_interpolates_grid_and_gradient_matches_finite_difference(relief):
    i, j = 123, 321
    assert relief.height(relief.x_m[i], relief.y_m[j]) == pytest.approx(relief.heights_m[i, j], abs=1e-9)
    rng = np.random.default_rng(0)
    x = rng.uniform(-120, 120, 200)
    y = rng.uniform(-120, 120, 200)
    gx, gy = relief.gradient(x, y)
    eps = 1e-5
    fd_x = (relief.height(x + eps, y) - relief.height(x - eps, y)) / (2 * eps)
    fd_y = (relief.height(x, y + eps) - relief.height(x, y - eps)) / (2 * eps)
    np.testing.assert_allclose(gx, fd_x, atol=1e-6)
    np.testing.assert_allclose(gy, fd_y, atol=1e-6)
    assert np.abs(gx).max() > 0.01  # not a trivially flat field


def test_height_is_c2_smooth_across_grid_lines(relief):
    # The bicubic spline's second derivative is continuous across a knot line.
    x_knot = relief.x_m[200]
    y = np.linspace(-50, 50, 11)
    eps = 1e-6
    d2 = []
    for x0 in (x_knot - eps, x_knot + eps):
        h = 1e-3
        d2.append((relief.height(x0 + h, y) - 2 * relief.height(x0, y) + relief.height(x0 - h, y)) / h**2)
    np.testing.assert_allclose(d2[0], d2[1], atol=1e-2 * np.abs(d2[0]).max() + 1e-6)


def test_height_rejects_points_outside_and_bad_grids(relief):
    with pytest.raises(ValueError, match="outside the DEM"):
        relief.height(130.0, 0.0)
    with pytest.raises(ValueError, match="finite"):
        relief.gradient(np.nan, 0.0)
    x = np.arange(5.0)
    with pytest.raises(ValueError, match="shape"):
        Terrain.from_heights(x, x, np.zeros((5, 4)))
    with pytest.raises(ValueError, match="uniformly spaced"):
        Terrain.from_heights(np.array([0.0, 1.0, 3.0, 4.0, 5.0]), x, np.zeros((5, 5)))
    with pytest.raises(ValueError, match="at least 4"):
        Terrain.from_heights(x[:3], x, np.zeros((3, 5)))


def test_crater_profile_shapes():
    depth, rim = 0.4, 0.12
    assert crater_profile(0.0, depth, rim) == pytest.approx(-depth)
    assert crater_profile(1.0, depth, rim) == pytest.approx(rim)
    assert crater_profile(0.999999, depth, rim) == pytest.approx(rim, abs=1e-5)  # continuous at the crest
    assert crater_profile(RIM_EXTENT_RADII, depth, rim) == pytest.approx(0.0, abs=1e-12)
    assert crater_profile(2.0 * RIM_EXTENT_RADII, depth, rim) == 0.0
    assert crater_profile(1.5, depth, 0.0) == 0.0  # a flat crater has no rim


def test_carving_rimmed_and_flat_craters():
    cfg = CraterConfig()
    craters = _craters([(-20.0, 0.0), (20.0, 0.0)], [10.0, 10.0], [True, False])
    carved, dz = carve_craters(_flat(), craters, cfg)
    np.testing.assert_array_equal(dz, 0.0)  # far apart: neither sits in the other
    depth, rim = cfg.depth_to_diameter * 10.0, cfg.rim_height_to_diameter * 10.0
    assert carved.height(-20.0, 0.0) == pytest.approx(-depth, abs=1e-6)
    assert carved.height(-15.0, 0.0) == pytest.approx(rim, abs=1e-6)  # rim crest at r = R
    assert carved.height(-20.0 + 5.0 * RIM_EXTENT_RADII + 1.0, 0.0) == pytest.approx(0.0, abs=1e-9)
    assert carved.height(20.0, 0.0) == pytest.approx(-depth, abs=1e-6)
    flat_zone = carved.heights_m[np.abs(carved.x_m - 20.0) < 12.0][:, np.abs(carved.y_m) < 12.0]
    assert flat_zone.max() == pytest.approx(0.0, abs=1e-12)  # no raised rim


def test_small_crater_inside_a_large_one_sits_on_its_floor():
    cfg = CraterConfig()
    craters = _craters([(0.0, 0.0), (3.0, 0.0)], [20.0, 2.0], [True, True])
    carved, dz = carve_craters(_flat(), craters, cfg)
    big = crater_profile(3.0 / 10.0, cfg.depth_to_diameter * 20.0, cfg.rim_height_to_diameter * 20.0)
    assert dz[1] == pytest.approx(big)
    assert dz[0] == pytest.approx(0.0, abs=1e-12)  # the small one's rim does not reach the big centre
    # The small crater's floor is its own depth below that rim plane.
    assert carved.height(3.0, 0.0) == pytest.approx(big - cfg.depth_to_diameter * 2.0, abs=1e-6)


def _ridge_terrain(x_ridge: float, height: float) -> Terrain:
    x = np.arange(-50.0, 50.0 + 1e-9, 0.5)
    h = height * np.exp(-(((x - x_ridge) / 1.5) ** 2))
    return Terrain.from_heights(x, x, np.repeat(h[:, None], len(x), axis=1))


def test_line_of_sight_ridge_blocks_and_surface_target_is_not_self_occluded():
    p_from = np.array([0.0, 0.0, 1.0])
    targets = np.array([[30.0, 0.0, 0.0], [30.0, 10.0, 0.0], [8.0, 0.0, 0.0]])
    flat = _flat()
    np.testing.assert_array_equal(flat.line_of_sight_clear(p_from, targets), [True, True, True])
    ridge = _ridge_terrain(15.0, 2.0)
    np.testing.assert_array_equal(ridge.line_of_sight_clear(p_from, targets), [False, False, True])
    # A sight line high enough clears the ridge.
    np.testing.assert_array_equal(ridge.line_of_sight_clear(np.array([0.0, 0.0, 6.0]), targets[:1]), [True])
    # clearance_m demands a gap above the ground.
    assert not flat.line_of_sight_clear(p_from, targets[:1], clearance_m=0.5)[0]


def test_line_of_sight_matches_a_dense_reference(relief):
    """The two-pass float32 sampler agrees with a plain float64 evaluation of the same samples."""
    rng = np.random.default_rng(3)
    p_from = np.array([-40.0, 5.0, float(relief.height(-40.0, 5.0)) + 0.9])
    n = 400
    xy = np.column_stack([rng.uniform(-30, 120, n), rng.uniform(-70, 70, n)])
    targets = np.column_stack([xy, relief.height(xy[:, 0], xy[:, 1]) + rng.uniform(0.0, 0.5, n)])
    got = relief.line_of_sight_clear(p_from, targets, step_m=1.0, end_skip_m=0.3)
    interp = RegularGridInterpolator((relief.x_m, relief.y_m), relief.heights_m)
    expected = np.empty(n, dtype=bool)
    for j, p in enumerate(targets):
        d = p - p_from
        horiz = np.hypot(d[0], d[1])
        k = np.arange(1, int(np.floor((horiz - 0.3) / 1.0)) + 1)
        pts = p_from + (k / horiz)[:, None] * d
        expected[j] = not np.any(pts[:, 2] < interp(pts[:, :2]))
    assert 0.1 < expected.mean() < 0.9  # a mix of clear and blocked sight lines
    assert np.count_nonzero(got != expected) <= 1  # float32 rounding at a near tie at most


def test_grid_height_is_bilinear_on_the_grid(relief):
    i, j = 40, 77
    x0, x1 = relief.x_m[i], relief.x_m[i + 1]
    y0, y1 = relief.y_m[j], relief.y_m[j + 1]
    h = relief.heights_m
    assert relief.grid_height(x0, y0) == pytest.approx(h[i, j], abs=1e-5)
    expected = 0.25 * (h[i, j] + h[i + 1, j] + h[i, j + 1] + h[i + 1, j + 1])
    assert relief.grid_height(0.5 * (x0 + x1), 0.5 * (y0 + y1)) == pytest.approx(expected, abs=1e-5)
    # Outside the grid: the nearest edge height.
    assert relief.grid_height(500.0, y0) == pytest.approx(h[-1, j], abs=1e-5)


def test_line_of_sight_rejects_bad_shapes():
    flat = _flat()
    with pytest.raises(ValueError, match="p_from"):
        flat.line_of_sight_clear(np.zeros(2), np.zeros((1, 3)))
    with pytest.raises(ValueError, match="p_to"):
        flat.line_of_sight_clear(np.zeros(3), np.zeros(3))
    with pytest.raises(ValueError, match="step_m"):
        flat.line_of_sight_clear(np.zeros(3), np.zeros((1, 3)), step_m=0.0)
