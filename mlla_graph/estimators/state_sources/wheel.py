"""A wheel odometer: the rover's velocity in its body frame, ``streams/wheel.csv``.

Columns ``t,vx,vy,vz,sx,sy,sz``: the velocity of B's origin (the IMU) in B [m/s], forward
from the wheels and the other two from the vehicle's constraint (no sideslip, no jump),
and their stated 1-sigma [m/s], which carry the slip the odometer cannot see. A logger
that gives the wheel speed elsewhere on the body adds the lever arm's w x r before writing.

``h(x) = R^T v``; with ``R = Exp(dtheta) R_hat``, ``R^T v = R_hat^T v + R_hat^T [v]x dtheta``,
so the Jacobian is ``R_hat^T [v_hat]x`` on the attitude and ``R_hat^T`` on the velocity.
A run-away leaves an offset and a drift in the residuals (``terms = 2``).
"""

from __future__ import annotations

import numpy as np

from mlla_graph import data_error
from mlla_graph.estimators.state_sources.base import Observation, StateSource
from mlla_graph.geometry import skew
from mlla_graph.types import WHEEL_COLUMNS


class WheelOdometer(StateSource):
    name = "wheel"
    columns = WHEEL_COLUMNS[1:]
    terms = 2

    def check(self) -> None:
        sig = self.stream.values[:, 4:7]
        if np.any(sig <= 0):
            row, col = map(int, np.argwhere(sig <= 0)[0])
            raise data_error(self.where, "a sigma must be positive", line=row + 2, field=self.columns[3 + col])

    def observe(self, i: int, R_BtoG: np.ndarray, p_BinG: np.ndarray, v_BinG: np.ndarray) -> Observation:
        row = self.stream.values[i]
        v = np.asarray(v_BinG, dtype=float)
        J = np.zeros((3, 9))
        J[:, :3] = R_BtoG.T @ skew(v)
        J[:, 6:] = R_BtoG.T
        return Observation(row[1:4] - R_BtoG.T @ v, J, np.diag((self.cfg.sigma_scale * row[4:7]) ** 2))
