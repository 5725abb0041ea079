"""Orbital map: size filter, correlated map error (paper eq. 9), size error."""

from __future__ import annotations

import numpy as np
import pytest

from mlla_graph.config import OrbitalMapConfig
from mlla_graph.types import LandmarkClass, Landmarks
from mlla_graph.world.orbital_map import build_orbital_map, map_covariance, resolvable_mask


def _synthetic(n: int, rng: np.random.Generator) -> Landmarks:
    """n landmarks, a third of each class, sizes from 0.5 to 6 m."""
    cls = np.arange(n) % 3
    size = rng.uniform(0.5, 6.0, n)
    size_m = np.where(
        (cls == LandmarkClass.ROCK)[:, None],
        np.column_stack([size, 0.7 * size, 0.5 * size]),
        np.column_stack([size, size, np.zeros(n)]),
    )
    return Landmarks(
        id=100 + np.arange(n, dtype=np.int64),
        cls=cls.astype(np.int8),
        position_m=rng.uniform(-100, 100, (n, 3)),
        size_m=size_m,
    )


def test_map_covariance_is_eq_9():
    cfg = OrbitalMapConfig(sigma_m=(0.5, 0.8, 0.3), rho_xy=0.7)
    expected = np.array([[0.25, 0.7 * 0.4, 0.0], [0.7 * 0.4, 0.64, 0.0], [0.0, 0.0, 0.09]])
    np.testing.assert_allclose(map_covariance(cfg), expected)


def test_filter_by_size_keeps_ids_and_classes():
    cfg = OrbitalMapConfig()
    true = _synthetic(3000, np.random.default_rng(0))
    m = build_orbital_map(true, cfg, np.random.default_rng(1))
    kept = np.isin(true.id, m.id)
    is_rock = true.cls == LandmarkClass.ROCK
    size = true.horizontal_size_m
    np.testing.assert_array_equal(kept[is_rock], size[is_rock] >= cfg.min_rock_size_m)
    np.testing.assert_array_equal(kept[~is_rock], size[~is_rock] >= cfg.min_crater_diameter_m)
    np.testing.assert_array_equal(kept, resolvable_mask(true, cfg))
    assert 0 < len(m) < len(true)
    np.testing.assert_array_equal(m.id, true.id[kept])
    np.testing.assert_array_equal(m.cls, true.cls[kept])


def test_map_error_covariance_and_bias():
    cfg = OrbitalMapConfig(sigma_m=(0.5, 0.8, 0.3), rho_xy=0.7, registration_bias_m=(1.0, -2.0, 0.5))
    true = _synthetic(9000, np.random.default_rng(2))
    m = build_orbital_map(true, cfg, np.random.default_rng(3))
    assert len(m) >= 2000
    truth = true.position_m[np.isin(true.id, m.id)]
    err = m.position_m - truth
    sigma = np.array(cfg.sigma_m)
    np.testing.assert_allclose(err.mean(axis=0), cfg.registration_bias_m, atol=4 * sigma.max() / np.sqrt(len(m)))
    sample_cov = np.cov(err.T)
    # Element-wise within 10 % of the sigma products.
    assert np.all(np.abs(sample_cov - map_covariance(cfg)) <= 0.1 * np.outer(sigma, sigma))
    assert sample_cov[0, 1] / np.sqrt(sample_cov[0, 0] * sample_cov[1, 1]) == pytest.approx(0.7, abs=0.03)


def test_size_error_is_relative_and_keeps_shape():
    cfg = OrbitalMapConfig(size_sigma_rel=0.1)
    true = _synthetic(6000, np.random.default_rng(4))
    m = build_orbital_map(true, cfg, np.random.default_rng(5))
    t = true.subset(np.isin(true.id, m.id))
    ratio = m.size_m[:, 0] / t.size_m[:, 0]
    assert ratio.std() == pytest.approx(0.1, rel=0.1)
    assert ratio.mean() == pytest.approx(1.0, abs=0.01)
    np.testing.assert_allclose(m.size_m[:, 1] / t.size_m[:, 1], ratio)  # one factor per landmark
    np.testing.assert_array_equal(m.size_m[t.cls != LandmarkClass.ROCK, 2], 0.0)


def test_errors_do_not_depend_on_filter_thresholds():
    true = _synthetic(2000, np.random.default_rng(6))
    loose = build_orbital_map(true, OrbitalMapConfig(min_crater_diameter_m=0.1, min_rock_size_m=0.1), np.random.default_rng(7))
    strict = build_orbital_map(true, OrbitalMapConfig(), np.random.default_rng(7))
    common = np.isin(loose.id, strict.id)
    np.testing.assert_array_equal(loose.position_m[common], strict.position_m)
    np.testing.assert_array_equal(loose.size_m[common], strict.size_m)


def test_zero_sigma_gives_exact_positions_and_empty_input_raises():
    cfg = OrbitalMapConfig(sigma_m=(0.0, 0.0, 0.0), size_sigma_rel=0.0)
    true = _synthetic(300, np.random.default_rng(8))
    m = build_orbital_map(true, cfg, np.random.default_rng(9))
    keep = resolvable_mask(true, cfg)
    np.testing.assert_array_equal(m.position_m, true.position_m[keep])
    np.testing.assert_array_equal(m.size_m, true.size_m[keep])
    with pytest.raises(ValueError, match="empty"):
        build_orbital_map(Landmarks.empty(), cfg, np.random.default_rng(0))
