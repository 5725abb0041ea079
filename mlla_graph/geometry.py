"""Rotations and frames (stateless), built on scipy's Rotation.

Quaternions are (x, y, z, w) as in scipy and TUM files. ``R_AtoB`` maps a vector's
coordinates in frame A to frame B: ``v_B = R_AtoB @ v_A``.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial.transform import Rotation

# Camera axes (x right, y down, z forward) in the body frame (x forward, y left, z up),
# for a camera looking along body x with no tilt.
R_CtoB_FORWARD = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
_I3 = np.eye(3)


def skew(v: np.ndarray) -> np.ndarray:
    """Cross-product matrix: skew(a) @ b == cross(a, b)."""
    x, y, z = v
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def skew_batch(v: np.ndarray) -> np.ndarray:
    """Cross-product matrices of the rows of v (n, 3) -> (n, 3, 3)."""
    v = np.asarray(v, dtype=float)
    S = np.zeros((len(v), 3, 3))
    S[:, 0, 1], S[:, 0, 2] = -v[:, 2], v[:, 1]
    S[:, 1, 0], S[:, 1, 2] = v[:, 2], -v[:, 0]
    S[:, 2, 0], S[:, 2, 1] = -v[:, 1], v[:, 0]
    return S


def exp_so3(phi: np.ndarray) -> np.ndarray:
    """Rotation matrix of a rotation vector (rad), or matrices (n, 3, 3) of vectors (n, 3).

    One vector goes through Rodrigues' formula, faster than scipy's ``Rotation.from_rotvec``
    for a single rotation (15 against 10 us here, up to 50 against 6 us under load); the
    EKF injects two rotations per update."""
    phi = np.asarray(phi, dtype=float)
    if phi.shape != (3,):
        return Rotation.from_rotvec(phi).as_matrix()
    theta = math.sqrt(phi @ phi)
    if theta < 1e-8:
        return _I3 + skew(phi)  # first order; the next term is below 1e-16
    K = skew(phi / theta)
    return _I3 + math.sin(theta) * K + (1.0 - math.cos(theta)) * (K @ K)


def log_so3(R: np.ndarray) -> np.ndarray:
    """Rotation vector (rad) of a rotation matrix."""
    return Rotation.from_matrix(R).as_rotvec()


def quat_to_matrix(q_xyzw: np.ndarray) -> np.ndarray:
    return Rotation.from_quat(q_xyzw).as_matrix()


def matrix_to_quat(R: np.ndarray) -> np.ndarray:
    """Quaternion (x, y, z, w) with w >= 0, so that the output is unique."""
    q = Rotation.from_matrix(R).as_quat()
    return np.where(q[..., 3:4] < 0, -q, q)
