"""Online mode: one iSAM2 update per keyframe (GTSAM's incremental smoother).

The result is causal: each keyframe's estimate and marginal covariance as they were right
after its own update (what a rover would have had then). ``latency_ms`` holds, per
keyframe, the wall time from the keyframe's arrival to its estimate: its inertial and VO
factors, the pending fix batch, the iSAM2 update, the estimate and the joint marginal of
X, V. Frames are matched as they arrive between keyframes; the matcher's own time per
frame is ``ForwardPass.match_ms`` and is in ``runtime_s`` (hence in the real-time factor).
"""

from __future__ import annotations

import logging

import gtsam
import numpy as np

from mlla_graph.config import Config, GraphConfig
from mlla_graph.estimators.base import EstimatorResult
from mlla_graph.estimators.graph.builder import ForwardPass, result_from_states
from mlla_graph.estimators.graph.estimator import forward_pass
from mlla_graph.estimators.graph.keys import B, V, X
from mlla_graph.types import Dataset

log = logging.getLogger(__name__)


def relinearize_thresholds(g: GraphConfig) -> gtsam.ISAM2ThresholdMap:
    """Per variable kind (the key's letter, keys.py): positions at
    ``isam2_relinearize_threshold_position_m``, everything else at ``isam2_relinearize_threshold``."""
    th, th_p = g.isam2_relinearize_threshold, g.isam2_relinearize_threshold_position_m
    out = gtsam.ISAM2ThresholdMap()
    for letter, dims in (("x", [th] * 3 + [th_p] * 3), ("v", [th] * 3), ("b", [th] * 6), ("c", [th] * 2), ("l", [th_p] * 3)):
        out.insert((letter, np.array(dims, dtype=float)))
    return out


class Isam2Solver:
    """The builder's solver protocol over ``gtsam.ISAM2``.

    Cholesky by default (fast); should an update meet a numerically indeterminate system,
    the solver rebuilds itself once from all factors so far with QR factorisation, starting
    from the last estimate, and goes on with QR (``fallbacks`` counts this). The factors
    are iSAM2's own (``getFactorsUnsafe``); the solver keeps no copy of the graph.
    """

    def __init__(self, g: GraphConfig):
        self.g = g
        self.factorization = g.isam2_factorization
        self.isam = self._make(self.factorization)
        self.fallbacks = 0
        self._n_factors = 0  # factors in iSAM2 after the last update that succeeded

    def _make(self, factorization: str) -> gtsam.ISAM2:
        params = gtsam.ISAM2Params()
        params.setRelinearizeThreshold(relinearize_thresholds(self.g))
        params.relinearizeSkip = self.g.isam2_relinearize_skip
        params.enablePartialRelinearizationCheck = True
        params.setFactorization(factorization)
        return gtsam.ISAM2(params)

    def update(self, graph: gtsam.NonlinearFactorGraph, values: gtsam.Values) -> None:
        try:
            self.isam.update(graph, values)
        except RuntimeError:
            if self.factorization == "QR":
                raise
            log.info("graph: iSAM2 (Cholesky) met an indeterminate system; rebuilding with QR")
            estimate = gtsam.Values(self.isam.calculateEstimate())  # usually holds the new values already
            missing = gtsam.Values(values)
            for key in values.keys():
                if estimate.exists(key):
                    missing.erase(key)
            estimate.insert(missing)
            factors = self._factors_with(graph)
            self.factorization = "QR"
            self.fallbacks += 1
            self.isam = self._make("QR")
            self.isam.update(factors, estimate)
        self._n_factors += graph.size()

    def _factors_with(self, graph: gtsam.NonlinearFactorGraph) -> gtsam.NonlinearFactorGraph:
        """Every factor so far, ``graph`` (the failed update's) last, as a graph of its own.
        iSAM2 adds an update's factors before it eliminates, so they are in its list already
        unless the update failed before adding them."""
        held = self.isam.getFactorsUnsafe()
        factors = gtsam.NonlinearFactorGraph()
        factors.push_back(held)
        if held.size() == self._n_factors:
            factors.push_back(graph)
        return factors

    def state(self, k: int):
        isam = self.isam
        return (
            isam.calculateEstimatePose3(X(k)),
            np.asarray(isam.calculateEstimateVector(V(k)), dtype=float),
            isam.calculateEstimateConstantBias(B(k)),
        )

    def vector(self, key: int) -> np.ndarray:
        return np.asarray(self.isam.calculateEstimateVector(key), dtype=float)

    def cov_xv(self, k: int) -> np.ndarray:
        keys = gtsam.KeyVector([X(k), V(k)])
        jm = self.isam.jointMarginalCovariance(keys)
        out = np.zeros((9, 9))
        out[:6, :6] = jm.at(X(k), X(k))
        out[:6, 6:] = jm.at(X(k), V(k))
        out[6:, :6] = out[:6, 6:].T
        out[6:, 6:] = jm.at(V(k), V(k))
        return out


def online_pass(ds: Dataset, cfg: Config, mlla_mode: str) -> tuple[ForwardPass, Isam2Solver]:
    solver = Isam2Solver(cfg.graph)
    return forward_pass(ds, cfg, mlla_mode, solver), solver


def online_result(fp: ForwardPass) -> EstimatorResult:
    """The causal estimates of a forward pass as an EstimatorResult."""
    r = fp.records
    return result_from_states(
        [x.t_s for x in r], [x.pose for x in r], [x.v for x in r], [x.bias for x in r],
        [x.cov_xv[:6, :6] for x in r], fp.runtime_s, np.asarray(fp.latency_ms, dtype=float), fp=fp,
    )


def run_online(ds: Dataset, cfg: Config, mlla_mode: str = "relative") -> EstimatorResult:
    """iSAM2 over the run; ``mlla_mode`` is "off" (graph alone: IMU + VO + external fixes),
    "relative" (paper eq. 14-15) or "absolute" (lever-arm position factors)."""
    fp, _ = online_pass(ds, cfg, mlla_mode)
    return online_result(fp)
