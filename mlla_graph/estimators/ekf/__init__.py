"""Error-state EKF in the OpenVINS style (paper §3.6.2, eq. 16-17)."""

from mlla_graph.estimators.ekf.filter import run_ekf

__all__ = ["run_ekf"]
