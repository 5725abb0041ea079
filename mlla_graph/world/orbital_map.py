"""The prior orbital landmark map: the true landmarks an orbital image resolves, with map error.

Map error (paper eq. 9): each entry's position is off by a correlated Gaussian error
N(0, Sigma_map), horizontal components correlated by rho_xy, vertical (from the DEM)
uncorrelated, plus one registration bias common to the whole map. Catalogued sizes carry
a relative error.
"""

from __future__ import annotations

import numpy as np

from mlla_graph.config import Config, MapModelConfig, OrbitalMapConfig
from mlla_graph.types import LandmarkClass, Landmarks

# Smallest factor a catalogued size may be scaled by, so a large size_sigma_rel can never
# give a zero or negative size.
_MIN_SIZE_FACTOR = 0.05


def stated_map_model(cfg: Config) -> MapModelConfig:
    """The model a simulated map states of itself (its error, limits and the scene's
    size-frequency laws below them): what the simulator writes into the run."""
    om, cc, rc = cfg.orbital_map, cfg.craters, cfg.rocks
    return MapModelConfig(
        sigma_m=om.sigma_m, rho_xy=om.rho_xy, size_sigma_rel=om.size_sigma_rel,
        min_crater_diameter_m=om.min_crater_diameter_m, min_rock_size_m=om.min_rock_size_m,
        crater_density_coeff_per_m2=cc.equilibrium_coeff_per_m2 * cc.density_fraction, crater_slope_index=cc.slope_index,
        crater_min_diameter_m=cc.min_diameter_m, rimmed_fraction=cc.rimmed_fraction,
        rock_density_per_m2=rc.density_per_m2, rock_slope_index=rc.slope_index, rock_min_size_m=rc.min_size_m,
    )


def map_covariance(cfg: OrbitalMapConfig | MapModelConfig) -> np.ndarray:
    """Sigma_map (3, 3) [m^2] of paper eq. 9, in G."""
    sx, sy, sz = cfg.sigma_m
    cxy = cfg.rho_xy * sx * sy
    return np.array([[sx * sx, cxy, 0.0], [cxy, sy * sy, 0.0], [0.0, 0.0, sz * sz]])


def _map_error_factor(cfg: OrbitalMapConfig) -> np.ndarray:
    """Lower-triangular L with L L^T = map_covariance(cfg), also for zero sigmas."""
    sx, sy, sz = cfg.sigma_m
    rho = cfg.rho_xy
    return np.array([[sx, 0.0, 0.0], [rho * sy, np.sqrt(1.0 - rho * rho) * sy, 0.0], [0.0, 0.0, sz]])


def resolvable_mask(true: Landmarks, cfg: OrbitalMapConfig) -> np.ndarray:
    """(N,) True for landmarks large enough to be catalogued from orbit.

    Craters need diameter >= min_crater_diameter_m, rocks a largest horizontal extent >=
    min_rock_size_m.
    """
    is_rock = true.cls == LandmarkClass.ROCK
    size = true.horizontal_size_m
    return np.where(is_rock, size >= cfg.min_rock_size_m, size >= cfg.min_crater_diameter_m)


def build_orbital_map(true: Landmarks, cfg: OrbitalMapConfig, rng: np.random.Generator) -> Landmarks:
    """The orbital map: resolvable landmarks with position and size errors, true ids kept.

    position = truth + e + registration_bias_m with e ~ N(0, map_covariance(cfg));
    size = truth * max(1 + size_sigma_rel * n, 0.05), n ~ N(0, 1), one factor per landmark
    (a crater stays circular, a rock keeps its shape). The errors are drawn for every true
    landmark before the size filter, so an entry's error does not depend on the filter
    thresholds.
    """
    if not isinstance(true, Landmarks):
        raise ValueError(f"build_orbital_map needs Landmarks, got {type(true).__name__}")
    if len(true) == 0:
        raise ValueError("build_orbital_map: the true landmark set is empty")
    n = len(true)
    position_error = rng.standard_normal((n, 3)) @ _map_error_factor(cfg).T
    size_factor = np.maximum(1.0 + cfg.size_sigma_rel * rng.standard_normal(n), _MIN_SIZE_FACTOR)
    keep = resolvable_mask(true, cfg)
    return Landmarks(
        id=true.id[keep].copy(),
        cls=true.cls[keep].copy(),
        position_m=true.position_m[keep] + position_error[keep] + np.asarray(cfg.registration_bias_m, dtype=float),
        size_m=true.size_m[keep] * size_factor[keep, None],
    )
