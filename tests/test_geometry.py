"""Rotation helpers against scipy's Rotation."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from mlla_graph.geometry import exp_so3, log_so3


def test_exp_so3_matches_scipy_for_one_and_many_vectors():
    rng = np.random.default_rng(3)
    phis = np.vstack([rng.normal(size=(50, 3)), rng.normal(size=(5, 3)) * 1e-9, [[0.0, 0.0, 0.0], [np.pi, 0.0, 0.0]]])
    for phi in phis:
        np.testing.assert_allclose(exp_so3(phi), Rotation.from_rotvec(phi).as_matrix(), atol=1e-14)
    np.testing.assert_allclose(exp_so3(phis), Rotation.from_rotvec(phis).as_matrix(), atol=1e-14)
    phi = np.array([0.3, -0.2, 1.1])
    np.testing.assert_allclose(log_so3(exp_so3(phi)), phi, atol=1e-12)
    R = exp_so3(phi)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-14)
