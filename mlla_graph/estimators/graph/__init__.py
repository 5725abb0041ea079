"""GTSAM factor-graph estimator (paper §3.6.1): preintegrated IMU factors between keyframe
poses, visual odometry as between factors, MLLA fixes in batches as relative-translation
(eq. 14-15) or absolute lever-arm position factors under a Huber kernel.

``run_online`` (iSAM2, one update per keyframe) and ``run_batch`` (Levenberg-Marquardt over
the whole traverse) add the same factors, made by ``estimator.GraphEstimator`` (the
forward pass) from ``builder`` (its building blocks) and ``fixes`` (fix batches).
``reference.run_reference`` is the plain GTSAM IMU + GPS loop built from the same parts,
a baseline.
"""

from mlla_graph.estimators.graph.batch import BatchOutput, run_batch, smooth
from mlla_graph.estimators.graph.builder import MODES
from mlla_graph.estimators.graph.online import run_online

__all__ = ["MODES", "BatchOutput", "run_batch", "run_online", "smooth"]
