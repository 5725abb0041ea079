"""True landmarks of the scene: craters and rocks with power-law size-frequency laws.

Sizes follow a truncated cumulative power law N(>=D) proportional to D^-slope between a
smallest and a largest size, sampled by inverse CDF. Craters are spread uniformly (the
lunar equilibrium density, paper §3.1); rocks partly cluster in rock fields and are
axis-aligned ellipsoids with semi-axes size/2, partly buried in the regolith.
"""

from __future__ import annotations

import numpy as np

from mlla_graph.config import CraterConfig, RockConfig
from mlla_graph.types import LandmarkClass, Landmarks
from mlla_graph.world.terrain import Terrain


def sample_power_law(
    n: int, min_size: float, max_size: float, slope: float, rng: np.random.Generator
) -> np.ndarray:
    """n sizes (n,) with cumulative N(>=D) proportional to D^-slope on [min_size, max_size]."""
    if n < 0:
        raise ValueError(f"sample count must be >= 0, got {n}")
    if not (0 < min_size < max_size) or not slope > 0:
        raise ValueError(f"need 0 < min_size < max_size and slope > 0, got {min_size}, {max_size}, {slope}")
    u = rng.uniform(size=n)
    lo, hi = min_size**-slope, max_size**-slope
    return (lo - u * (lo - hi)) ** (-1.0 / slope)


def expected_crater_count(cfg: CraterConfig, area_m2: float) -> float:
    """Mean number of craters with min_diameter_m <= D <= max_diameter_m over an area [m^2]."""
    per_m2 = cfg.density_fraction * cfg.equilibrium_coeff_per_m2 * (
        cfg.min_diameter_m**-cfg.slope_index - cfg.max_diameter_m**-cfg.slope_index
    )
    return per_m2 * area_m2


def _area_and_bounds(terrain: Terrain) -> tuple[float, tuple[float, float, float, float]]:
    x0, x1, y0, y1 = terrain.bounds
    return (x1 - x0) * (y1 - y0), (x0, x1, y0, y1)


def sample_craters(cfg: CraterConfig, relief: Terrain, rng: np.random.Generator, first_id: int = 0) -> Landmarks:
    """Craters over the terrain's extent, ids first_id, first_id + 1, ...

    Count ~ Poisson(expected_crater_count), positions uniform, diameters by the power law,
    rimmed with probability ``rimmed_fraction`` (class CRATER_RIMMED, else CRATER_FLAT);
    ``size_m`` = (D, D, 0); the centre's z is the relief height there (the scene later adds
    the other craters' profiles, see ``world.terrain.carve_craters``).
    """
    area, (x0, x1, y0, y1) = _area_and_bounds(relief)
    n = int(rng.poisson(expected_crater_count(cfg, area)))
    diameter = sample_power_law(n, cfg.min_diameter_m, cfg.max_diameter_m, cfg.slope_index, rng)
    x = rng.uniform(x0, x1, size=n)
    y = rng.uniform(y0, y1, size=n)
    rimmed = rng.uniform(size=n) < cfg.rimmed_fraction
    cls = np.where(rimmed, LandmarkClass.CRATER_RIMMED, LandmarkClass.CRATER_FLAT).astype(np.int8)
    return Landmarks(
        id=first_id + np.arange(n, dtype=np.int64),
        cls=cls,
        position_m=np.column_stack([x, y, relief.height(x, y)]),
        size_m=np.column_stack([diameter, diameter, np.zeros(n)]),
    )


def sample_rocks(cfg: RockConfig, terrain: Terrain, rng: np.random.Generator, first_id: int = 0) -> Landmarks:
    """Rocks on the (crater-carved) terrain, ids first_id, first_id + 1, ...

    Count ~ Poisson(density_per_m2 * area). The largest horizontal extent follows the
    power law; the other horizontal extent is that times U(aspect_y_range) and the height
    that times U(aspect_z_range), the long axis along world x or y with equal chance. A
    Binomial(n, fraction_in_fields) share of the rocks lies in ``n_fields`` Gaussian
    clusters (sigma ``field_radius_m``, centres uniform) and the rest uniformly; points
    falling off the scene are redrawn. The centre z is the terrain height plus
    (0.5 - burial_fraction) * size_z, so that fraction of the height is buried.
    """
    area, (x0, x1, y0, y1) = _area_and_bounds(terrain)
    n = int(rng.poisson(cfg.density_per_m2 * area))
    size_long = sample_power_law(n, cfg.min_size_m, cfg.max_size_m, cfg.slope_index, rng)
    size_short = size_long * rng.uniform(*cfg.aspect_y_range, size=n)
    size_z = size_long * rng.uniform(*cfg.aspect_z_range, size=n)
    long_along_x = rng.uniform(size=n) < 0.5
    size_x = np.where(long_along_x, size_long, size_short)
    size_y = np.where(long_along_x, size_short, size_long)

    x = rng.uniform(x0, x1, size=n)
    y = rng.uniform(y0, y1, size=n)
    if cfg.n_fields > 0 and n > 0:
        in_field = np.flatnonzero(rng.uniform(size=n) < cfg.fraction_in_fields)
        margin_x = min(cfg.field_radius_m, 0.5 * (x1 - x0))
        margin_y = min(cfg.field_radius_m, 0.5 * (y1 - y0))
        field_x = rng.uniform(x0 + margin_x, x1 - margin_x, size=cfg.n_fields)
        field_y = rng.uniform(y0 + margin_y, y1 - margin_y, size=cfg.n_fields)
        which = rng.integers(0, cfg.n_fields, size=len(in_field))
        todo = np.arange(len(in_field))
        while len(todo):
            px = field_x[which[todo]] + cfg.field_radius_m * rng.standard_normal(len(todo))
            py = field_y[which[todo]] + cfg.field_radius_m * rng.standard_normal(len(todo))
            ok = (px >= x0) & (px <= x1) & (py >= y0) & (py <= y1)
            x[in_field[todo[ok]]] = px[ok]
            y[in_field[todo[ok]]] = py[ok]
            todo = todo[~ok]
    z = terrain.height(x, y) + (0.5 - cfg.burial_fraction) * size_z
    return Landmarks(
        id=first_id + np.arange(n, dtype=np.int64),
        cls=np.full(n, LandmarkClass.ROCK, dtype=np.int8),
        position_m=np.column_stack([x, y, z]),
        size_m=np.column_stack([size_x, size_y, size_z]),
    )
