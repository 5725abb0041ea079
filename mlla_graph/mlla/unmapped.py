"""The unmapped hypothesis (step 4 of ``matcher``, beyond the paper): a detection may show a
landmark too small for the orbital map. A candidate stays eligible only if its density in
(x, y, size) is ``ambiguity_ratio`` times that of unmapped look-alikes, from the crater and
rock size-frequency laws of the map model below the orbital map's limits. With a
detector's confidence calibration (``detect.calibration``: P = P(true landmark) per box),
the box may also show nothing at all: the alternative density becomes
``f_unmapped + (1 - P) / P f_false``, a false positive's apparent landmark spread evenly
over the detectable area and over sizes up to the largest mapped landmark of its class.
"""

from __future__ import annotations

import math

import numpy as np

from mlla_graph.config import MapModelConfig
from mlla_graph.types import LandmarkClass


class UnmappedPrior:
    """The landmarks too small for the orbital map, per class (``unmapped_prior``)."""

    def __init__(self, mm: MapModelConfig):
        self.D, self.w_n = unmapped_prior(mm)

    def likelier(
        self, d2_4: np.ndarray, z2: np.ndarray, z3: np.ndarray, L: np.ndarray, log_alternative: np.ndarray,
        log_ambiguity: float,
    ) -> np.ndarray:
        """True where the unmapped hypothesis wins for pairs whose detections' alternative
        density has the logs ``log_alternative`` (``log_alternative``): a candidate must be
        ``exp(log_ambiguity)`` (``ambiguity_ratio``) times likelier, by its Gaussian density
        in (x, y, size) [1/(m^2 m)] (the 4D covariance's marginal; the height is left to
        the gates).

        From the pairs' 4D factors L (m, 4, 4) over [x, y, z, size], their 4D distances
        ``d2_4 = |z|^2`` and the last two components z2, z3 of ``z = L^-1 r``: with
        ``c = L^-1 e_z``, the marginal's quadratic form is ``|z|^2 - (c . z)^2 / |c|^2``
        and its determinant ``det(L L^T) |c|^2``."""
        l22, l32, l33 = L[:, 2, 2], L[:, 3, 2], L[:, 3, 3]
        c2, c3 = 1.0 / l22, -l32 / (l22 * l33)
        cc, cz = c2 * c2 + c3 * c3, c2 * z2 + c3 * z3
        quad = d2_4 - cz * cz / cc
        log_det = 2.0 * np.log(L[:, 0, 0] * L[:, 1, 1] * l22 * l33) + np.log(cc)
        log_match = -0.5 * (3.0 * math.log(2.0 * math.pi) + log_det + quad)
        return log_match < log_alternative + log_ambiguity

    def log_alternative(
        self, cls: np.ndarray, s_det: np.ndarray, var_rel: np.ndarray, false_odds: np.ndarray | None = None,
        false_density: np.ndarray | None = None,
    ) -> np.ndarray:
        """Log of the alternative's density [log 1/(m^2 m)] for detections of classes
        ``cls``, detected sizes ``s_det`` and their relative variances ``var_rel``: the
        density of unmapped landmarks of the class at the detected size
        (``size_density``), plus, given the detections' odds ``(1 - P) / P`` that the box
        is a false positive, those odds times the density ``false_density`` [1/(m^2 m)] per
        class value of a false positive (module doc); -inf where it is zero."""
        density = self.size_density(cls, s_det, var_rel)
        if false_odds is not None and false_density is not None:
            density = density + false_odds * false_density[cls]
        with np.errstate(divide="ignore"):
            return np.log(density)

    def size_density(self, cls: np.ndarray, s_det: np.ndarray, var_rel: np.ndarray) -> np.ndarray:
        """Density [1/(m^2 m)] of unmapped landmarks of each class seen with size s_det:
        the differential size-frequency law below the map's size limit, convolved with the
        detected size's relative sigma (trapezoid rule on the tabulated sizes)."""
        D, w_n = self.D[cls], self.w_n[cls]
        sd = np.sqrt(var_rel)[:, None] * D
        z = (s_det[:, None] - D) / sd
        return np.sum(w_n * np.exp(-0.5 * z * z) / (math.sqrt(2.0 * math.pi) * sd), axis=1)


def unmapped_prior(mm: MapModelConfig, n_grid: int = 33) -> tuple[np.ndarray, np.ndarray]:
    """Per class value (rows), sizes D (K,) and quadrature weight x differential density
    n(D) (K,) [1/m^2] of the landmarks too small for the orbital map, from the map model's
    size-frequency laws: craters N(>=D) = c D^-k on [min_diameter, map limit) split by the
    rimmed fraction, rocks N(>=s) = rho (s / s_min)^-k on [min_size, map limit). A class
    without such landmarks has zero weights (and D = 1 m)."""
    cd, f = mm.crater_density_coeff_per_m2, mm.rimmed_fraction
    laws = {
        int(LandmarkClass.CRATER_RIMMED): (mm.crater_min_diameter_m, mm.min_crater_diameter_m, cd * f, mm.crater_slope_index),
        int(LandmarkClass.CRATER_FLAT): (mm.crater_min_diameter_m, mm.min_crater_diameter_m, cd * (1.0 - f), mm.crater_slope_index),
        int(LandmarkClass.ROCK): (mm.rock_min_size_m, mm.min_rock_size_m,
                                  mm.rock_density_per_m2 * mm.rock_min_size_m**mm.rock_slope_index, mm.rock_slope_index),
    }
    D_all, w_all = np.ones((len(LandmarkClass), n_grid)), np.zeros((len(LandmarkClass), n_grid))
    for c, (lo, hi, coeff, k) in laws.items():
        if hi <= lo or coeff <= 0:
            continue
        # Trapezoid rule in ln D (exact to O(du^2) for a power law): dD = D du.
        D = np.geomspace(lo, hi, n_grid)
        w = np.full(n_grid, math.log(hi / lo) / (n_grid - 1))
        w[[0, -1]] *= 0.5
        D_all[c], w_all[c] = D, w * D * coeff * k * D ** (-k - 1.0)
    return D_all, w_all
