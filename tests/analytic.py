"""Small analytic stand-ins shared by the tests."""

from __future__ import annotations

import numpy as np


class SineTerrain:
    """Gentle analytic relief (about 1 m, 20-60 m wavelengths) with its exact gradient."""

    K = 2 * np.pi / np.array([45.0, 60.0, 23.0])

    def height(self, x, y):
        k1, k2, k3 = self.K
        return 0.8 * np.sin(k1 * x + 0.3) * np.cos(k2 * y) + 0.3 * np.sin(k3 * (x + y))

    def gradient(self, x, y):
        k1, k2, k3 = self.K
        gx = 0.8 * k1 * np.cos(k1 * x + 0.3) * np.cos(k2 * y) + 0.3 * k3 * np.cos(k3 * (x + y))
        gy = -0.8 * k2 * np.sin(k1 * x + 0.3) * np.sin(k2 * y) + 0.3 * k3 * np.cos(k3 * (x + y))
        return gx, gy
