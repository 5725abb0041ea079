"""Simulated GNSS position fixes of B in G (``gnss`` config section, ``fixes.csv``).

Fixes come at ``t_start + k / rate_hz`` with no latency, none inside an outage. Each
carries white Gaussian errors with the stated sigmas, so its ``cov_m2`` (the stated
covariance ``diag(sh^2, sh^2, sv^2)``) is honest, except for the outliers: a share of
fixes gets a multipath jump on top, of uniform horizontal size in
``[outlier_min_m, outlier_max_m]`` in a uniform direction, and a vertical part of sigma
``outlier_vertical_ratio`` times that size; their stated covariance stays the same.
"""

from __future__ import annotations

import math

import numpy as np

from mlla_graph.config import GnssConfig
from mlla_graph.sim.imu import imu_times
from mlla_graph.sim.trajectory import TruthMotion
from mlla_graph.types import PositionFix


def simulate_gnss(motion: TruthMotion, cfg: GnssConfig, rng: np.random.Generator) -> list[PositionFix]:
    """Fixes over the motion from ``rng`` (the "gnss" stream).

    Draws for every nominal fix time, outages included (so an outage leaves the other
    fixes' errors unchanged), in this order: white errors (N, 3) standard normal, outlier
    uniforms (N), jump sizes (N), jump directions (N), vertical jump normals (N).
    """
    t = imu_times(motion.t_start, motion.t_end, cfg.rate_hz)
    n = len(t)
    sigma = np.array([cfg.sigma_horizontal_m, cfg.sigma_horizontal_m, cfg.sigma_vertical_m])
    error = sigma * rng.standard_normal((n, 3))
    outlier = rng.random(n) < cfg.outlier_fraction
    size = rng.uniform(cfg.outlier_min_m, cfg.outlier_max_m, n)
    direction = rng.uniform(0.0, 2.0 * math.pi, n)
    vertical = cfg.outlier_vertical_ratio * size * rng.standard_normal(n)
    jump = np.column_stack([size * np.cos(direction), size * np.sin(direction), vertical])
    error[outlier] += jump[outlier]

    since_start = t - motion.t_start
    keep = np.ones(n, dtype=bool)
    for start, duration in cfg.outages:
        keep &= ~((since_start >= start) & (since_start < start + duration))
    cov = np.diag(sigma**2)
    p = motion.position(t[keep]) + error[keep]
    return [PositionFix(t_s=float(tk), p_BinG_m=pk, cov_m2=cov.copy(), source="external") for tk, pk in zip(t[keep], p)]
