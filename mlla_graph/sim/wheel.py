"""A simulated wheel odometer (``wheel`` config section, the run's ``streams/wheel.csv``,
read by the wheel state source ``estimators/state_sources/wheel.py``).

Samples at ``t_start + k / rate_hz``: the true velocity of B in B, plus white Gaussian
errors with the stated sigmas (forward, lateral, vertical), so the stated sigmas are
honest, except for the slips: a share of samples over-reads forward by a slip of uniform
size in ``[slip_min_mps, slip_max_mps]`` (a wheel that spins in loose regolith), its stated
sigma unchanged.
"""

from __future__ import annotations

import numpy as np

from mlla_graph.config import WheelConfig
from mlla_graph.sim.imu import imu_times
from mlla_graph.sim.trajectory import TruthMotion
from mlla_graph.types import WHEEL_COLUMNS, Stream


def simulate_wheel(motion: TruthMotion, cfg: WheelConfig, rng: np.random.Generator) -> Stream:
    """The odometer's samples over the motion from ``rng`` (the "wheel" stream). Draws,
    in this order: white errors (N, 3) standard normal, slip uniforms (N), slip sizes (N)."""
    t = imu_times(motion.t_start, motion.t_end, cfg.rate_hz)
    n = len(t)
    sigma = np.array([cfg.sigma_forward_mps, cfg.sigma_lateral_mps, cfg.sigma_vertical_mps])
    v_B = motion.rotation(t).inv().apply(motion.velocity(t))
    error = sigma * rng.standard_normal((n, 3))
    slipping = rng.random(n) < cfg.slip_fraction
    size = rng.uniform(cfg.slip_min_mps, cfg.slip_max_mps, n)
    error[:, 0] += np.where(slipping, size, 0.0)
    return Stream(WHEEL_COLUMNS, np.column_stack([t, v_B + error, np.broadcast_to(sigma, (n, 3))]))
