"""The GTSAM reference baseline: the plain IMU + fix loop a GTSAM user writes (the idea of
GTSAM's ``IMUKittiExampleGPS.py``), to measure the package's estimators against.

* keyframe 0 at the initial state's time (``alignment.ensure_initial``: meta.yaml's, or
  found from the data), with priors on pose, velocity and biases from it and its sigmas;
* a keyframe at the time of every later fix within the IMU's span (a fix at the start time
  itself is left out: an aligned initial position is that fix), and every
  ``keyframe_interval_s`` between them (IMU only: the pose a user asks the loop for at any
  time, as the package's graph has its keyframes);
* between keyframes one ``CombinedImuFactor`` (``PreintegrationCombinedParams`` with the
  run's gravity and the IMU noise densities and bias random walks of its calibration;
  each IMU sample held until the next), and at each keyframe a ``GPSFactor`` with the fix's
  covariance; no gate, no robust kernel;
* one iSAM2 update per keyframe (QR factorisation: with a tactical IMU's tight bias random walk
  and loose bias priors Cholesky meets indeterminate systems), the new keyframe's initial
  values predicted from the previous keyframe's estimate.

The result is causal, as ``mlla online``'s: each keyframe's estimate and marginal
covariance right after its own update. Fix records are all accepted; their ``nis`` is
not computed (NaN).
"""

from __future__ import annotations

import time

import gtsam
import numpy as np

from mlla_graph import MllaError
from mlla_graph.estimators.alignment import ensure_initial, require_initial
from mlla_graph.estimators.base import EstimatorResult, FixRecord
from mlla_graph.estimators.graph import factors as F
from mlla_graph.estimators.graph.builder import result_from_states
from mlla_graph.estimators.graph.keys import B, V, X
from mlla_graph.geometry import quat_to_matrix
from mlla_graph.types import Dataset

_TOL_S = 1e-6


def _integrate(pim: gtsam.PreintegratedCombinedMeasurements, ds: Dataset, t_a: float, t_b: float) -> None:
    """Feed the samples over [t_a, t_b] into ``pim``, each held until the next sample."""
    t, a, w = ds.imu.t_s, ds.imu.accel_mps2, ds.imu.gyro_radps
    lo = max(int(np.searchsorted(t, t_a, side="right")) - 1, 0)
    hi = int(np.searchsorted(t, t_b, side="left"))
    for i in range(lo, hi):
        dt = min(t[i + 1], t_b) - max(t[i], t_a)
        if dt > 0:
            pim.integrateMeasurement(a[i], w[i], dt)


def _priors(ds: Dataset) -> tuple[gtsam.NonlinearFactorGraph, gtsam.Values]:
    s = require_initial(ds)
    x0 = s.state
    R0 = quat_to_matrix(x0.q_BtoG)
    pose0 = gtsam.Pose3(gtsam.Rot3(R0), np.asarray(x0.p_BinG_m, dtype=float))
    v0 = np.asarray(x0.v_BinG_mps, dtype=float)
    bias0 = gtsam.imuBias.ConstantBias(np.asarray(x0.bias_accel_mps2, float), np.asarray(x0.bias_gyro_radps, float))
    graph = gtsam.NonlinearFactorGraph()
    cov_pose = F.pose_cov_body(R0, np.diag(np.square(s.sigma_att_rad)), np.diag(np.square(s.sigma_pos_m)))
    graph.add(gtsam.PriorFactorPose3(X(0), pose0, F.gaussian(cov_pose)))
    graph.add(gtsam.PriorFactorVector(V(0), v0, F.gaussian(np.diag(np.square(s.sigma_vel_mps)))))
    bias_sig = np.concatenate([s.sigma_bias_accel_mps2, s.sigma_bias_gyro_radps])
    graph.add(gtsam.PriorFactorConstantBias(B(0), bias0, F.gaussian(np.diag(np.square(bias_sig)))))
    values = gtsam.Values()
    values.insert(X(0), pose0)
    values.insert(V(0), v0)
    values.insert(B(0), bias0)
    return graph, values


def run_reference(ds: Dataset, integration_sigma: float = 1e-3, keyframe_interval_s: float = 1.0) -> EstimatorResult:
    """Run the reference loop (module doc) over ``ds``; ``integration_sigma`` is the
    preintegration's position integration noise (as ``graph.integration_sigma``)."""
    wall0 = time.perf_counter()
    ds, _ = ensure_initial(ds)
    t0, t_end = float(require_initial(ds).state.t_s), float(ds.imu.t_s[-1])
    if not ds.imu.t_s[0] - _TOL_S <= t0 < t_end:
        raise MllaError(f"reference: the initial state at t = {t0:.6f} s lies outside the IMU samples")
    fixes = [f for f in ds.fixes or [] if t0 + _TOL_S < f.t_s <= t_end + _TOL_S]
    c = ds.imu_calibration
    params = F.imu_params(
        ds.gravity_G, c.accel_noise_density, c.gyro_noise_density, c.accel_bias_random_walk, c.gyro_bias_random_walk,
        integration_sigma,
    )
    isam_params = gtsam.ISAM2Params()
    isam_params.setFactorization("QR")
    isam = gtsam.ISAM2(isam_params)
    times, poses, vels, biases, covs = [], [], [], [], []

    def update(k: int, t: float, graph: gtsam.NonlinearFactorGraph, values: gtsam.Values) -> None:
        try:
            isam.update(graph, values)
        except RuntimeError as err:  # GTSAM's IndeterminantLinearSystemException and kin
            raise MllaError(f"reference: iSAM2 failed at t = {t:.3f} s: {err}") from None
        times.append(t)
        poses.append(isam.calculateEstimatePose3(X(k)))
        vels.append(np.asarray(isam.calculateEstimateVector(V(k)), dtype=float))
        biases.append(isam.calculateEstimateConstantBias(B(k)))
        covs.append(isam.marginalCovariance(X(k)))

    update(0, t0, *_priors(ds))
    by_time = {round(f.t_s, 6): f for f in fixes}
    grid = t0 + keyframe_interval_s * np.arange(1, int((t_end - t0) / keyframe_interval_s) + 1)
    keyframes = sorted({round(float(t), 6) for t in grid if t <= t_end} | set(by_time))
    for k, t_k in enumerate(keyframes, start=1):
        pim = gtsam.PreintegratedCombinedMeasurements(params, biases[-1])
        _integrate(pim, ds, times[-1], t_k)
        graph = gtsam.NonlinearFactorGraph()
        graph.add(gtsam.CombinedImuFactor(X(k - 1), V(k - 1), X(k), V(k), B(k - 1), B(k), pim))
        fix = by_time.get(t_k)
        if fix is not None:
            graph.add(gtsam.GPSFactor(X(k), np.asarray(fix.p_BinG_m, dtype=float), F.gaussian(fix.cov_m2)))
        pred = pim.predict(gtsam.NavState(poses[-1], vels[-1]), biases[-1])
        values = gtsam.Values()
        values.insert(X(k), pred.pose())
        values.insert(V(k), pred.velocity())
        values.insert(B(k), biases[-1])
        update(k, fix.t_s if fix is not None else t_k, graph, values)

    return result_from_states(
        times, poses, vels, biases, covs, time.perf_counter() - wall0,
        fixes=[FixRecord(f.t_s, f.source, -1, -1, True, float("nan")) for f in fixes],
    )
