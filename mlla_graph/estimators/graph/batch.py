"""Batch mode: the whole traverse's graph solved once with Levenberg-Marquardt, then marginals.

Data association needs an estimate, and a smoother has none until it has solved. The
choice here: the batch runs the same forward pass as the online mode (``builder``) — the
matcher sees the iSAM2 estimate of the newest keyframe and its marginal covariance, as
online — and so collects exactly the online factors; it then re-solves that whole graph
with Levenberg-Marquardt from the forward pass's estimate and takes the marginals of
every keyframe (``gtsam.Marginals``). The matching is thus that of the online mode, the
estimate a full smoother's. ``BatchOutput`` splits the time into the pass, the solve and
the marginals.

With ``graph.batch_robust = "gnc"`` the solve is graduated non-convexity instead
(``gtsam.GncLMOptimizer``, truncated least squares): the fix factors enter without their
Huber kernels (``ForwardPass.fix_twins``), every other factor (priors, IMU, VO, landmark
priors) is a known inlier, and the marginals leave out the fixes GNC weighted below 0.5.
GNC clones every factor, which GTSAM's Python ``CustomFactor`` cannot do: graphs with the
VO calibration, the relative mode or a state source's samples are refused with a clear error.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import gtsam
import numpy as np

from mlla_graph import MllaError
from mlla_graph.config import Config
from mlla_graph.estimators.base import EstimatorResult
from mlla_graph.estimators.graph.builder import ForwardPass, result_from_states
from mlla_graph.estimators.graph.keys import B, V, X
from mlla_graph.estimators.graph.online import online_pass
from mlla_graph.types import Dataset


@dataclass(frozen=True, eq=False)
class BatchOutput:
    result: EstimatorResult
    forward: ForwardPass
    forward_s: float
    solve_s: float
    marginals_s: float
    iterations: int | None  # Levenberg-Marquardt's; None with GNC
    error_initial: float
    error_final: float


def smooth(ds: Dataset, cfg: Config, mlla_mode: str = "relative") -> BatchOutput:
    t0 = time.perf_counter()
    fp, solver = online_pass(ds, cfg, mlla_mode)
    initial = solver.isam.calculateEstimate()
    t1 = time.perf_counter()
    g = cfg.graph
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(g.lm_max_iterations)
    params.setRelativeErrorTol(g.lm_relative_error_tol)
    params.setAbsoluteErrorTol(0.0)
    try:
        if g.batch_robust == "gnc":
            graph, values, iterations = _gnc(fp, initial, params, g.gnc_inlier_probability)
        else:
            graph = fp.graph
            opt = gtsam.LevenbergMarquardtOptimizer(graph, initial, params)
            values = opt.optimize()
            iterations = opt.iterations()
        err0 = graph.error(initial)
        t2 = time.perf_counter()
        marginals = gtsam.Marginals(graph, values)
        n = len(fp.keyframe_t)
        covs = [marginals.marginalCovariance(X(k)) for k in range(n)]
    except RuntimeError as err:
        raise MllaError(f"graph (batch): the solver failed: {err}") from None
    t3 = time.perf_counter()
    result = result_from_states(
        list(fp.keyframe_t),
        [values.atPose3(X(k)) for k in range(n)],
        [np.asarray(values.atVector(V(k)), dtype=float) for k in range(n)],
        [values.atConstantBias(B(k)) for k in range(n)],
        covs, t3 - t0, fp=fp,
    )
    return BatchOutput(result, fp, t1 - t0, t2 - t1, t3 - t2, iterations, err0, graph.error(values))


def _gnc(fp: ForwardPass, initial: gtsam.Values, lm: gtsam.LevenbergMarquardtParams, inlier_probability: float):
    """GNC over the pass's graph with the fix factors' kernel-free twins; returns the graph
    of the inliers (weight >= 0.5), the estimate and None for the iterations."""
    graph = gtsam.NonlinearFactorGraph()
    for i in range(fp.graph.size()):
        twin = fp.fix_twins.get(i)
        graph.add(fp.graph.at(i) if twin is None else twin())
        if isinstance(graph.at(i), gtsam.CustomFactor):  # GncOptimizer clones every factor
            raise MllaError(
                "graph.batch_robust = gnc: GTSAM's GncOptimizer cannot clone the graph's Python factors (the VO "
                "calibration's, the relative mode's and the state sources' CustomFactor); use huber, or the absolute "
                "mode without VO calibration (graph.vo_scale_sigma: 0, vo_heading_sigma_deg: 0) and without streams"
            )
    params = gtsam.GncLMParams(lm)
    params.setLossType(gtsam.GncLossType.TLS)
    params.setKnownInliers([i for i in range(graph.size()) if i not in fp.fix_twins])
    opt = gtsam.GncLMOptimizer(graph, initial, params)
    opt.setInlierCostThresholdsAtProbability(inlier_probability)
    values = opt.optimize()
    weights = np.asarray(opt.getWeights())
    inliers = gtsam.NonlinearFactorGraph()
    for i in range(graph.size()):
        if weights[i] >= 0.5:
            inliers.add(graph.at(i))
    return inliers, values, None  # GncLMOptimizer does not report its iterations



def run_batch(ds: Dataset, cfg: Config, mlla_mode: str = "relative") -> EstimatorResult:
    """Smoother over the whole run (see module doc); ``mlla_mode`` as ``run_online``."""
    return smooth(ds, cfg, mlla_mode).result
