"""Building blocks of the graph's forward pass (``estimator.GraphEstimator``): the mode
check, the keyframe schedule, the observability checks, the IMU feed, the matcher adapter,
the prior and VO factors, the pass's events and records, and the result from keyframe
states (shared with the batch smoother and the reference loop).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Protocol

import gtsam
import numpy as np

from mlla_graph import MllaError
from mlla_graph.config import Config, GraphConfig
from mlla_graph.estimators.alignment import require_initial
from mlla_graph.estimators.base import EstimatorResult, FixRecord
from mlla_graph.estimators.graph import factors as F
from mlla_graph.estimators.graph.keys import B, C, V, X
from mlla_graph.estimators.sources import Kind, event_stream, imu_gaps
from mlla_graph.geometry import matrix_to_quat, quat_to_matrix
from mlla_graph.mlla.measurement import MeasurementArrays
from mlla_graph.types import Dataset, MatchRow, Trajectory

MODES = ("off", "relative", "absolute")
_TOL_S = 1e-6  # times closer than this are the same instant
EVENT_FIX, EVENT_KEYFRAME, EVENT_FRAME = range(3)  # event order at one time: a fix enters with its keyframe


def check_mode(mlla_mode: str) -> str:
    if mlla_mode not in MODES:
        raise MllaError(f"graph: unknown mlla mode '{mlla_mode}' (expected one of {', '.join(MODES)})")
    return mlla_mode


# ---------------------------------------------------------------- keyframes and IMU


def keyframe_schedule(
    ds: Dataset, cfg: Config, gaps: Sequence[tuple[float, float]] = (), extra_times: Sequence[float] = ()
) -> np.ndarray:
    """Time-based keyframe times (the distance rule adds more during the pass): VO
    keyframes, external fix times, IMU gap boundaries, ``extra_times`` (a sparse state
    source's samples), filled to ``keyframe_interval_s``."""
    g = cfg.graph
    t0, t_end = float(require_initial(ds).state.t_s), float(ds.imu.t_s[-1])
    times = [f.t_s for f in ds.fixes or []] + [t for gap in gaps for t in gap] + [float(t) for t in extra_times]
    if g.use_vo and ds.vo:
        times += [m.t0_s for m in ds.vo] + [m.t1_s for m in ds.vo]
    base = [t0] + [float(t) for t in np.unique(times) if t0 + _TOL_S < t <= t_end + _TOL_S]
    base.append(t_end)
    out = [t0]
    for t in sorted(base)[1:]:
        t = min(t, t_end)
        gap = t - out[-1]
        if gap <= _TOL_S:
            continue
        n_fill = math.ceil(gap / g.keyframe_interval_s - 1e-9) - 1
        out.extend(out[-1] + g.keyframe_interval_s * np.arange(1, n_fill + 1))
        out.append(t)
    return np.asarray(out, dtype=float)


def check_observable(ds: Dataset, cfg: Config) -> list[tuple[float, float]]:
    """Refuse data that leave the graph without a unique solution (MllaError); returns the
    run's IMU gaps, which it checked can be bridged."""
    t = ds.imu.t_s
    s = require_initial(ds)
    t0 = float(s.state.t_s)
    if len(t) < 2:
        raise MllaError("graph: the run needs at least two IMU samples")
    if t0 < t[0] - _TOL_S or t0 >= t[-1]:
        raise MllaError(
            f"graph: the initial state at t = {t0:.6f} s lies outside the IMU samples "
            f"[{t[0]:.6f}, {t[-1]:.6f}] s; the keyframes after it would have no inertial factor"
        )
    steps = np.diff(t)
    if np.any(steps <= 0):
        i = int(np.flatnonzero(steps <= 0)[0])
        raise MllaError(f"graph: IMU times must increase strictly (sample {i + 1} at t = {t[i + 1]:.6f} s)")
    gaps = imu_gaps(ds.imu, cfg.sources.imu)  # refuses gaps too long to bridge
    c = ds.imu_calibration
    dens = (c.accel_noise_density, c.gyro_noise_density, c.accel_bias_random_walk, c.gyro_bias_random_walk)
    if min(dens) <= 0:
        raise MllaError(
            "graph: the IMU calibration's noise densities and bias random walks must be positive "
            "(they are the inertial factors' noise model)"
        )
    sig = np.concatenate(
        [s.sigma_att_rad, s.sigma_pos_m, s.sigma_vel_mps, s.sigma_bias_gyro_radps, s.sigma_bias_accel_mps2]
    )
    if not np.all(np.isfinite(sig)) or np.any(sig <= 0):
        raise MllaError(
            "graph: the initial state's sigmas must be positive and finite: a zero sigma pins a variable exactly, "
            "an infinite one leaves the gauge (position, heading) unobservable"
        )
    return gaps


class ImuFeed:
    """Feeds the samples between two times into a preintegration (second order).

    The inputs of every step between consecutive samples are computed once; a segment
    whose ends fall on samples (keyframes and frames do at 200 Hz) is a slice of them, any
    other end gets an interpolated sample. Two times closer than ``tol`` are one instant:
    1 ns, or a few float64 steps at the run's time stamps (UNIX times of ~1.7e9 s are
    resolved to 0.24 us only).
    """

    def __init__(self, ds: Dataset):
        self.t = np.asarray(ds.imu.t_s, dtype=float)
        self.a = np.asarray(ds.imu.accel_mps2, dtype=float)
        self.w = np.asarray(ds.imu.gyro_radps, dtype=float)
        self.tol = max(1e-9, 16.0 * float(np.spacing(np.abs(self.t).max())))
        self._steps = F.second_order_inputs(self.t, self.a, self.w)

    def _sample(self, t: float) -> int | None:
        i = int(np.searchsorted(self.t, t))
        for j in (i - 1, i):
            if 0 <= j < len(self.t) and abs(self.t[j] - t) < self.tol:
                return j
        return None

    def _at(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        i = int(np.clip(np.searchsorted(self.t, t), 1, len(self.t) - 1))
        u = (t - self.t[i - 1]) / (self.t[i] - self.t[i - 1])
        return (1 - u) * self.a[i - 1] + u * self.a[i], (1 - u) * self.w[i - 1] + u * self.w[i]

    def inputs(self, t_a: float, t_b: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(t of each step's end, a, w, dt) for the steps from t_a to t_b."""
        i_a, i_b = self._sample(t_a), self._sample(t_b)
        if i_a is not None and i_b is not None:
            a, w, dt = self._steps
            return self.t[i_a + 1 : i_b + 1], a[i_a:i_b], w[i_a:i_b], dt[i_a:i_b]
        lo = np.searchsorted(self.t, t_a + self.tol, side="left")
        hi = np.searchsorted(self.t, t_b - self.tol, side="right")
        a0, w0 = self._at(t_a)
        a1, w1 = self._at(t_b)
        tt = np.concatenate([[t_a], self.t[lo:hi], [t_b]])
        aa = np.vstack([a0, self.a[lo:hi], a1])
        ww = np.vstack([w0, self.w[lo:hi], w1])
        a, w, dt = F.second_order_inputs(tt, aa, ww)
        return tt[1:], a, w, dt


# ---------------------------------------------------------------- the matcher


class MatcherAdapter:
    """The MLLA matcher the EKF uses, with its result read the same way by the graph."""

    def __init__(self, ds: Dataset, cfg: Config):
        from mlla_graph.mlla.matcher import Matcher  # only the MLLA modes need it

        self.matcher = Matcher.for_run(ds, cfg)
        self.cov_map = self.matcher.cov_map

    def match(self, frame, R_BtoG, p_BinG, P_pos, P_att, P_att_pos) -> tuple[MeasurementArrays, list[int], list[MatchRow]]:
        """(the matches' landmark measurements as arrays, their true ids, every detection's MatchRow)."""
        res = self.matcher.match_frame(frame, R_BtoG, p_BinG, P_pos, P_att=P_att, P_att_pos=P_att_pos)
        return res.measurement_arrays, res.matched_true_ids(), res.rows()


# ---------------------------------------------------------------- solver protocol and the pass


class Solver(Protocol):
    def update(self, graph: gtsam.NonlinearFactorGraph, values: gtsam.Values) -> None: ...

    def state(self, k: int) -> tuple[gtsam.Pose3, np.ndarray, gtsam.imuBias.ConstantBias]: ...

    def cov_xv(self, k: int) -> np.ndarray:
        """9x9 joint marginal of X(k) (body tangent) and V(k) (G)."""
        ...

    def vector(self, key: int) -> np.ndarray:
        """Current estimate of a vector variable (the VO calibration ``C(k)``)."""
        ...


@dataclass
class KeyframeRecord:
    t_s: float
    pose: gtsam.Pose3
    v: np.ndarray
    bias: gtsam.imuBias.ConstantBias
    cov_xv: np.ndarray  # 9x9


@dataclass
class ForwardPass:
    """Everything the pass produced: the whole graph, the causal estimates, the logs."""

    graph: gtsam.NonlinearFactorGraph
    keyframe_t: list[float] = field(default_factory=list)
    records: list[KeyframeRecord] = field(default_factory=list)
    fixes: list[FixRecord] = field(default_factory=list)
    match_rows: list[MatchRow] = field(default_factory=list)
    latency_ms: list[float] = field(default_factory=list)  # per keyframe: its factors, update, marginals
    update_ms: list[float] = field(default_factory=list)  # per keyframe: the solver update alone
    match_ms: list[float] = field(default_factory=list)  # per matched frame: the MLLA matcher call
    runtime_s: float = 0.0
    n_fix_factors: int = 0
    health: dict = field(default_factory=dict)  # the external source's re-acquisitions and refusal streaks
    # graph index -> the maker of its fix factor without kernel (fixes.Twin)
    fix_twins: dict[int, Callable[[], gtsam.NonlinearFactor]] = field(default_factory=dict)


def prior_factors(ds: Dataset, g: GraphConfig) -> tuple[gtsam.NonlinearFactorGraph, gtsam.Values]:
    s = require_initial(ds)
    x0 = s.state
    R0 = quat_to_matrix(x0.q_BtoG)
    pose0 = gtsam.Pose3(gtsam.Rot3(R0), np.asarray(x0.p_BinG_m, dtype=float))
    bias0 = gtsam.imuBias.ConstantBias(np.asarray(x0.bias_accel_mps2, float), np.asarray(x0.bias_gyro_radps, float))
    graph = gtsam.NonlinearFactorGraph()
    cov_pose = F.pose_cov_body(R0, np.diag(np.square(s.sigma_att_rad)), np.diag(np.square(s.sigma_pos_m)))
    graph.add(gtsam.PriorFactorPose3(X(0), pose0, F.gaussian(cov_pose)))
    graph.add(gtsam.PriorFactorVector(V(0), np.asarray(x0.v_BinG_mps, float), F.gaussian(np.diag(np.square(s.sigma_vel_mps)))))
    bias_sig = np.concatenate([s.sigma_bias_accel_mps2, s.sigma_bias_gyro_radps])
    graph.add(gtsam.PriorFactorConstantBias(B(0), bias0, F.gaussian(np.diag(np.square(bias_sig)))))
    values = gtsam.Values()
    values.insert(X(0), pose0)
    values.insert(V(0), np.asarray(x0.v_BinG_mps, float))
    values.insert(B(0), bias0)
    if g.vo_calibrated:
        sig = np.array([g.vo_scale_sigma, math.radians(g.vo_heading_sigma_deg)])
        graph.add(gtsam.PriorFactorVector(C(0), np.zeros(2), F.gaussian(np.diag(sig**2))))
        values.insert(C(0), np.zeros(2))
    return graph, values


def vo_factor(m, i: int, j: int, sigma_scale: float, calibrated: bool) -> gtsam.NonlinearFactor:
    """VO from keyframe i to j; calibrated: with the calibration of keyframe j, ``C(j)``."""
    R_rel, p_rel = quat_to_matrix(m.q_B1toB0), np.asarray(m.p_B1inB0_m, dtype=float)
    cov = sigma_scale**2 * np.asarray(m.cov, dtype=float)
    if calibrated:
        return F.calibrated_vo_factor(R_rel, p_rel, cov, X(i), X(j), C(j))
    return gtsam.BetweenFactorPose3(X(i), X(j), gtsam.Pose3(gtsam.Rot3(R_rel), p_rel), F.gaussian(cov))


def pass_events(
    ds: Dataset, cfg: Config, schedule: np.ndarray, use_mlla: bool, gaps: list[tuple[float, float]]
) -> list[tuple[float, int, object]]:
    """Keyframes (payload None), external fixes (a PositionFix) and the frames to match (a
    Frame), in time order (``EVENT_FIX`` first at one time, so that a fix enters with the
    keyframe of its time)."""
    ev: list[tuple[float, int, object]] = [(float(t), EVENT_KEYFRAME, None) for t in schedule[1:]]
    for e in event_stream(ds, cfg, use_mlla, False, schedule[0], schedule[-1], gaps):
        if e.kind == Kind.FIX:
            ev.append((e.t_s, EVENT_FIX, e.payload))
        elif e.kind == Kind.FRAME and e.match:
            ev.append((e.t_s, EVENT_FRAME, e.payload))
    return sorted(ev, key=lambda e: (e[0], e[1]))


# ---------------------------------------------------------------- results


def result_from_states(
    t_s: list[float],
    poses: list[gtsam.Pose3],
    vels: list[np.ndarray],
    biases: list[gtsam.imuBias.ConstantBias],
    covs6: list[np.ndarray],
    runtime_s: float,
    latency_ms: np.ndarray | None = None,
    fp: ForwardPass | None = None,
    fixes: list[FixRecord] | None = None,
) -> EstimatorResult:
    """EstimatorResult at the keyframes, covariances turned into G; the fix records, match
    rows and health from the forward pass ``fp`` (or ``fixes`` alone)."""
    n = len(t_s)
    p = np.array([x.translation() for x in poses]).reshape(n, 3)
    Rs = [x.rotation().matrix() for x in poses]
    q = np.array([matrix_to_quat(R) for R in Rs]).reshape(n, 4)
    cov_att = np.zeros((n, 3, 3))
    cov_pos = np.zeros((n, 3, 3))
    for i, (R, c6) in enumerate(zip(Rs, covs6)):
        cov_att[i], cov_pos[i], _ = F.pose_cov_to_G(R, c6)
    traj = Trajectory(t_s=np.asarray(t_s, float), p_BinG_m=p, q_BtoG=q, v_BinG_mps=np.array(vels).reshape(n, 3))
    return EstimatorResult(
        trajectory=traj,
        cov_pos=cov_pos,
        cov_att=cov_att,
        bias_gyro=np.array([b.gyroscope() for b in biases]).reshape(n, 3),
        bias_accel=np.array([b.accelerometer() for b in biases]).reshape(n, 3),
        fixes=list(fp.fixes if fp is not None else fixes or []),
        runtime_s=runtime_s,
        latency_ms=latency_ms,
        match_rows=[] if fp is None else list(fp.match_rows),
        health={} if fp is None else dict(fp.health),
    )
