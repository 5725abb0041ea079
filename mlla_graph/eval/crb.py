"""The posterior Cramer-Rao bound of the rover positions of a simulated run.

The whole smoothing problem, linearised at the TRUE states with the TRUE data
association: its information matrix is the Fisher information of the Gaussian model, and
the marginal covariances of its inverse (``gtsam.Marginals``) bound the mean squared error
of any unbiased estimator that uses the same data (for a linear-Gaussian model they are
the Kalman / RTS smoother's covariances). The graph, built here from the run and its truth:

* keyframes at the graph's schedule (``builder.keyframe_schedule``: the VO keyframes)
  and at the matched frames (``sources.mlla.rate_hz``), with the true pose ``X(k)``,
  velocity ``V(k)`` and IMU bias ``B(k)`` (the truth's biases, ``groundtruth_nav``);
* priors on keyframe 0 from the run's initial sigmas;
* a ``CombinedImuFactor`` between consecutive keyframes, preintegrated from the measured
  IMU with the run's stated noise densities (and ``graph.integration_sigma``);
* each VO measurement as the graph's calibrated VO factor on one constant calibration
  ``C(0)`` = the simulated VO's true (scale error, heading bias), its prior the graph's
  calibration sigmas (the defaults when the graph config has none);
* every full-view detection of a mapped landmark (true id in the map) in a matched frame,
  with a valid stereo range within ``mlla.sector_range_m``: a ``BearingRangeFactor3D``
  from its keyframe to the landmark ``L(id)`` at the true body -> landmark vector, with the
  matcher's stated measurement covariance; and per landmark the map prior (Sigma_map of the
  run's map model). With a detector's calibration, the part of a sighting's covariance its
  landmark's sightings share (``BoxNoise.share``) sits in that prior, from the landmark's
  first sighting, as the estimators' landmark variables hold it. No kernels: every true
  match is an inlier.

The bound is a smoother's: a causal filter's RMSE lies above it even when efficient.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import gtsam
import numpy as np
from scipy.linalg import lapack

from mlla_graph import MllaError
from mlla_graph.config import Config, GraphConfig
from mlla_graph.detect.calibration import run_calibration
from mlla_graph.estimators.graph import factors as F
from mlla_graph.estimators.graph.builder import ImuFeed, keyframe_schedule
from mlla_graph.estimators.graph.keys import B, C, L, V, X
from mlla_graph.estimators.sources import matched_frames
from mlla_graph.geometry import quat_to_matrix
from mlla_graph.mlla.measurement import detection_observations, ray_covariance
from mlla_graph.world.orbital_map import map_covariance


@dataclass(frozen=True, eq=False)
class PositionBound:
    """The bound at the keyframe times (K,): position covariances (K, 3, 3) [m^2, G]."""

    t_s: np.ndarray
    cov_pos_m2: np.ndarray
    n_landmarks: int
    n_sightings: int

    def metrics(self) -> dict:
        """Time mean of the bound's trace [m^2] and its root [m], and the graph's size."""
        tr = float(np.mean(np.trace(self.cov_pos_m2, axis1=1, axis2=2)))
        return {"crb_pos_trace_mean_m2": tr, "crb_pos_rms_m": math.sqrt(tr),
                "n_landmarks": self.n_landmarks, "n_sightings": self.n_sightings}

    def series(self) -> dict[str, np.ndarray]:
        return {"t_s": self.t_s, "cov_pos_m2": self.cov_pos_m2}


def marginal_covariances(graph: gtsam.NonlinearFactorGraph, truth: gtsam.Values, keys) -> list[np.ndarray]:
    """Marginal covariances of ``keys`` of the graph linearised at ``truth`` (the inverse
    Fisher information's blocks). Every other variable is eliminated (GTSAM's partial
    multifrontal elimination, COLAMD order), which leaves the joint information of the
    keys (dense: the sightings tie the poses together); its inverse from its Cholesky
    factor (LAPACK potrf, potri) gives the blocks, equal to ``gtsam.Marginals``'
    ``marginalCovariance`` of each key to rounding (~1e-13 m^2 on the paper scenario) at a
    quarter of its cost."""
    keys = list(keys)
    gfg = graph.linearize(truth)
    wanted = set(keys)
    others = [k for k in gfg.keyVector() if k not in wanted]
    joint = gfg.eliminatePartialMultifrontal(others)[1] if others else gfg
    info, _ = joint.hessian(gtsam.Ordering(keys))
    chol, err = lapack.dpotrf(info, lower=True)
    if err == 0:
        cov, err = lapack.dpotri(chol, lower=True)  # the lower triangle of info^-1
    if err != 0:
        raise MllaError(f"CRB: the Fisher information of the {len(keys)} keys is not positive definite (LAPACK info {err})")
    zero = truth.zeroVectors()
    out, i = [], 0
    for k in keys:
        d = len(zero.at(k))
        block = np.tril(cov[i : i + d, i : i + d])
        out.append(block + np.tril(block, -1).T)
        i += d
    return out


def _keyframe_times(ds, cfg: Config) -> tuple[np.ndarray, list]:
    """The graph's schedule joined with the matched frames; the matched frames."""
    frames = ds.frames or []
    match = matched_frames(np.array([f.t_s for f in frames]), cfg.sources.mlla.rate_hz)
    matched = [f for f, m in zip(frames, match) if m]
    times = np.concatenate([keyframe_schedule(ds, cfg), [f.t_s for f in matched]])
    return np.unique(np.round(times, 6)), matched


def _states(sim, times: np.ndarray) -> tuple[gtsam.Values, list[gtsam.Pose3], list[gtsam.imuBias.ConstantBias]]:
    motion, nav = sim.motion, sim.dataset.groundtruth_nav
    R = motion.rotation(times).as_matrix()
    p, v = motion.position(times), motion.velocity(times)
    bias = np.column_stack([np.interp(times, nav[:, 0], nav[:, c]) for c in range(4, 10)])  # gyro, accel
    values = gtsam.Values()
    poses = [gtsam.Pose3(gtsam.Rot3(R[k]), p[k]) for k in range(len(times))]
    biases = [gtsam.imuBias.ConstantBias(bias[k, 3:], bias[k, :3]) for k in range(len(times))]
    for k in range(len(times)):
        values.insert(X(k), poses[k])
        values.insert(V(k), v[k])
        values.insert(B(k), biases[k])
    return values, poses, biases


def _priors(ds, pose0: gtsam.Pose3, v0: np.ndarray, bias0, calib: np.ndarray, g: GraphConfig) -> gtsam.NonlinearFactorGraph:
    s = ds.initial
    graph = gtsam.NonlinearFactorGraph()
    cov_pose = F.pose_cov_body(pose0.rotation().matrix(), np.diag(np.square(s.sigma_att_rad)), np.diag(np.square(s.sigma_pos_m)))
    graph.add(gtsam.PriorFactorPose3(X(0), pose0, F.gaussian(cov_pose)))
    graph.add(gtsam.PriorFactorVector(V(0), v0, F.gaussian(np.diag(np.square(s.sigma_vel_mps)))))
    bias_sig = np.concatenate([s.sigma_bias_accel_mps2, s.sigma_bias_gyro_radps])
    graph.add(gtsam.PriorFactorConstantBias(B(0), bias0, F.gaussian(np.diag(np.square(bias_sig)))))
    if not g.vo_calibrated:
        g = GraphConfig()
    sig = np.array([g.vo_scale_sigma, math.radians(g.vo_heading_sigma_deg)])
    graph.add(gtsam.PriorFactorVector(C(0), calib, F.gaussian(np.diag(sig**2))))
    return graph


def _imu_factors(ds, cfg: Config, times: np.ndarray, biases) -> gtsam.NonlinearFactorGraph:
    c = ds.imu_calibration
    params = F.imu_params(ds.gravity_G, c.accel_noise_density, c.gyro_noise_density, c.accel_bias_random_walk,
                          c.gyro_bias_random_walk, cfg.graph.integration_sigma)
    feed, graph = ImuFeed(ds), gtsam.NonlinearFactorGraph()
    for k in range(len(times) - 1):
        pim = gtsam.PreintegratedCombinedMeasurements(params, biases[k])
        _, a, w, dt = feed.inputs(float(times[k]), float(times[k + 1]))
        integrate = pim.integrateMeasurement
        for a_j, w_j, dt_j in zip(a, w, dt.tolist()):
            integrate(a_j, w_j, dt_j)
        graph.add(gtsam.CombinedImuFactor(X(k), V(k), X(k + 1), V(k + 1), B(k), B(k + 1), pim))
    return graph


def _vo_factors(ds, index: dict[float, int]) -> gtsam.NonlinearFactorGraph:
    graph = gtsam.NonlinearFactorGraph()
    for m in ds.vo or []:
        i, j = index.get(round(m.t0_s, 6)), index.get(round(m.t1_s, 6))
        if i is not None and j is not None:
            graph.add(F.calibrated_vo_factor(quat_to_matrix(m.q_B1toB0), m.p_B1inB0_m, m.cov, X(i), X(j), C(0)))
    return graph


def _sightings(
    ds, cfg: Config, frames, index: dict[float, int], poses, values: gtsam.Values
) -> tuple[gtsam.NonlinearFactorGraph, int, int]:
    """Landmark factors of the true matches and the map priors (module doc); inserts the
    landmarks' true positions into ``values``; returns (graph, landmarks, sightings)."""
    cam, stereo = ds.camera, ds.stereo
    calibration = run_calibration(ds, cfg)  # a detector's boxes: the noise its calibration states
    boxes = None if calibration is None else calibration.boxes
    truth = {int(i): p for i, p in zip(ds.true_landmarks.id, ds.true_landmarks.position_m)}
    mapped = {int(i) for i in ds.map_landmarks.id}
    cov_map = map_covariance(ds.map_model)
    prior = F.gaussian(cov_map)
    graph, seen, n = gtsam.NonlinearFactorGraph(), set(), 0
    for frame in frames:
        k = index[round(frame.t_s, 6)]
        cols = frame.columns
        obs, _, shared = detection_observations(cols, cam, stereo, boxes)
        ok = obs.valid & ~cols.partial & ~cam.touches_border(cols.bbox_px) & (obs.range_m <= cfg.mlla.sector_range_m)
        ids = cols.true_id.tolist()
        sel = [d for d in np.flatnonzero(ok).tolist() if ids[d] in mapped]
        if not sel:
            continue
        lids = [ids[d] for d in sel]
        R, p = poses[k].rotation().matrix(), poses[k].translation()
        levers = (R.T @ (np.array([truth[i] for i in lids]) - p)[:, :, None])[:, :, 0]  # rows R^T (x_L - p)
        cov_B = cam.R_CtoB @ obs.cov_C_m2[sel] @ cam.R_CtoB.T
        shared_B = None  # the part of each sighting's error its landmark's sightings share: in the landmark's prior
        if shared is not None:
            sh_r, sh_lat, sh_v = shared
            shared_B = cam.R_CtoB @ ray_covariance(obs.bearing_C[sel], sh_r[sel], sh_lat[sel],
                                                   None if sh_v is None else sh_v[sel]) @ cam.R_CtoB.T
            cov_B = cov_B - shared_B
        factors = F.landmark_factors([X(k)] * len(sel), [L(i) for i in lids], levers, cov_B, [None] * len(sel))
        for j, (lid, factor) in enumerate(zip(lids, factors)):
            graph.add(factor)
            n += 1
            if lid not in seen:
                seen.add(lid)
                first = prior if shared_B is None else F.gaussian(F.symmetric(cov_map + R @ shared_B[j] @ R.T))
                graph.add(gtsam.PriorFactorPoint3(L(lid), truth[lid], first))
                values.insert(L(lid), truth[lid])
    return graph, len(seen), n


def crb_graph(sim, cfg: Config) -> tuple[gtsam.NonlinearFactorGraph, gtsam.Values, np.ndarray, dict]:
    """The smoothing problem of the run at the truth (module doc): graph, true values,
    keyframe times and counts (landmarks, sightings)."""
    ds = sim.dataset
    times, frames = _keyframe_times(ds, cfg)
    index = {float(t): k for k, t in enumerate(times)}
    values, poses, biases = _states(sim, times)
    calib = np.array([ds.config.vo.scale_error, math.radians(ds.config.vo.heading_error_deg)])
    values.insert(C(0), calib)
    graph = _priors(ds, poses[0], values.atVector(V(0)), biases[0], calib, cfg.graph)
    graph.push_back(_imu_factors(ds, cfg, times, biases))
    graph.push_back(_vo_factors(ds, index))
    counts = {"landmarks": 0, "sightings": 0}
    if ds.frames and ds.map_landmarks is not None and len(ds.map_landmarks):
        fixes, counts["landmarks"], counts["sightings"] = _sightings(ds, cfg, frames, index, poses, values)
        graph.push_back(fixes)
    return graph, values, times, counts


def position_crb(sim, cfg: Config) -> PositionBound:
    """The posterior CRB of the positions at the keyframes of a simulated run (in G)."""
    graph, values, times, counts = crb_graph(sim, cfg)
    covs = marginal_covariances(graph, values, [X(k) for k in range(len(times))])
    out = np.empty((len(times), 3, 3))
    for k, c6 in enumerate(covs):
        R = values.atPose3(X(k)).rotation().matrix()
        out[k] = F.symmetric(R @ c6[3:, 3:] @ R.T)
    return PositionBound(times, out, counts["landmarks"], counts["sightings"])
