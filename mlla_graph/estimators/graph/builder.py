"""The one place the graph's factors are made: the forward pass over a run.

Both modes run this pass; it adds exactly the same factors in the same order:

* keyframe 0: priors on ``X(0)``, ``V(0)``, ``B(0)`` from the run's initial state and
  sigmas (the attitude sigma, about G axes, turned into the Pose3 body tangent), and with
  the VO calibration (``GraphConfig.vo_calibrated``) on ``C(0) = 0``;
* each later keyframe: a ``CombinedImuFactor`` from the previous one (IMU fed second
  order, ``factors.second_order_inputs``; over an IMU gap with the gap's noise,
  ``sources.gap_densities``), visual odometry ending there (``BetweenFactorPose3``, or
  ``factors.calibrated_vo_factor`` on ``C(j)``, tied to ``C(k)`` by the calibration's
  random walk), the external fixes of its time, and the pending MLLA fixes once at least
  ``sources.mlla.batch_size`` of them have gathered (``FixBatcher``); initial values
  predicted from the previous keyframe's current estimate (never from ground truth);
* after the last keyframe, the fixes still pending.

Frames are matched as they come, between keyframes: the MLLA matcher (the EKF's, with the
same call) gets the newest keyframe's estimate predicted to the frame time by the running
preintegration, and its joint marginal covariance of pose and velocity carried to the
frame time (attitude in G, cross-covariance E[dtheta dp^T]); the matcher's own
reprojection check is the geometric consistency test before insertion (it returns only
fixes that passed); the MLLA source's own gate applies only with ``sources.mlla.gate_in_graph``
(off: the paper's graph judges them by its Huber kernel alone). Each fix is tied to that keyframe by the lever arm from the keyframe's
body to the landmark, in the keyframe's body frame,
``lever_B = R_k^T ((p_hat(t) - p_k) + R(t) p_LinB)``: the measured body -> landmark vector
plus the predicted motion from the keyframe to the frame (its error, ~ sigma_v dt over
< 1 s, is ~1 cm against decimetre fixes). External fixes (``ds.fixes``) enter when they
arrive, each as an absolute position factor on the keyframe of its own time (in every
mode, as the EKF's VINS baseline keeps them), judged by their source (``sources.FixJudge``):
gated on the innovation, the Huber threshold counted in innovation sigmas, and refused
fixes that agree with one another taken in together when they re-acquire. A solver (iSAM2
online) provides the estimates; ``batch`` re-solves the collected graph with
Levenberg-Marquardt.

Fix records: ``accepted`` is the source's verdict (gate, or re-acquisition); ``nis`` is the
innovation against the estimate it was judged with, ``(p_fix - p_hat)^T S^-1 (p_fix -
p_hat)``, S holding the fix covariance and the state's at the landmark.

Keyframe times: the visual-odometry keyframes when there is VO, the external fixes' times,
the IMU gaps' ends, and gaps between these longer than ``keyframe_interval_s`` filled at
that interval; optionally also when the predicted distance since the last keyframe reaches
``keyframe_distance_m``; and a last keyframe at the last IMU sample (none later).
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field, replace
from typing import Protocol

import gtsam
import numpy as np

from mlla_graph import MllaError
from mlla_graph.config import Config, GraphConfig
from mlla_graph.data.dataset import Dataset
from mlla_graph.estimators.alignment import ensure_initial
from mlla_graph.estimators.base import EstimatorResult, FixRecord
from mlla_graph.estimators.graph import factors as F
from mlla_graph.estimators.graph.keys import B, C, L, V, X
from mlla_graph.estimators.sources import (
    FixJudge,
    Kind,
    event_stream,
    gap_at,
    gap_densities,
    imu_gaps,
    stated_covariance,
    stated_mlla_covariance,
)
from mlla_graph.geometry import matrix_to_quat, quat_to_matrix, skew
from mlla_graph.types import Frame, MatchRow, PositionFix, Trajectory

log = logging.getLogger(__name__)

MODES = ("off", "relative", "absolute")
_TOL_S = 1e-6  # times closer than this are the same instant
_FIX, _KEYFRAME, _FRAME = range(3)  # event order at one time: a fix enters with its keyframe


def check_mode(mlla_mode: str) -> str:
    if mlla_mode not in MODES:
        raise MllaError(f"graph: unknown mlla mode '{mlla_mode}' (expected one of {', '.join(MODES)})")
    return mlla_mode


# ---------------------------------------------------------------- keyframes and IMU


def keyframe_schedule(ds: Dataset, cfg: Config, gaps: list[tuple[float, float]] = ()) -> np.ndarray:
    """Time-based keyframe times (the distance rule adds more during the pass): VO
    keyframes, external fix times, IMU gap boundaries, filled to ``keyframe_interval_s``."""
    g = cfg.graph
    t0, t_end = float(ds.initial.state.t_s), float(ds.imu.t_s[-1])
    times = [f.t_s for f in ds.fixes or []] + [t for gap in gaps for t in gap]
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


def check_observable(ds: Dataset, cfg: Config) -> None:
    """Refuse data that leave the graph without a unique solution (MllaError)."""
    t = ds.imu.t_s
    t0 = float(ds.initial.state.t_s)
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
    imu_gaps(ds.imu, cfg.sources.imu)  # refuses gaps too long to bridge
    c = ds.imu_calibration
    dens = (c.accel_noise_density, c.gyro_noise_density, c.accel_bias_random_walk, c.gyro_bias_random_walk)
    if min(dens) <= 0:
        raise MllaError(
            "graph: the IMU calibration's noise densities and bias random walks must be positive "
            "(they are the inertial factors' noise model)"
        )
    s = ds.initial
    sig = np.concatenate(
        [s.sigma_att_rad, s.sigma_pos_m, s.sigma_vel_mps, s.sigma_bias_gyro_radps, s.sigma_bias_accel_mps2]
    )
    if not np.all(np.isfinite(sig)) or np.any(sig <= 0):
        raise MllaError(
            "graph: the initial state's sigmas must be positive and finite: a zero sigma pins a variable exactly, "
            "an infinite one leaves the gauge (position, heading) unobservable"
        )


class ImuFeed:
    """Feeds the samples between two times into a preintegration (second order).

    The inputs of every step between consecutive samples are computed once; a segment
    whose ends fall on samples (keyframes and frames do at 200 Hz) is a slice of them, any
    other end gets an interpolated sample.
    """

    def __init__(self, ds: Dataset):
        self.t = np.asarray(ds.imu.t_s, dtype=float)
        self.a = np.asarray(ds.imu.accel_mps2, dtype=float)
        self.w = np.asarray(ds.imu.gyro_radps, dtype=float)
        self._steps = F.second_order_inputs(self.t, self.a, self.w)

    def _sample(self, t: float) -> int | None:
        i = int(np.searchsorted(self.t, t))
        for j in (i - 1, i):
            if 0 <= j < len(self.t) and abs(self.t[j] - t) < 1e-9:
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
        lo = np.searchsorted(self.t, t_a + 1e-9, side="left")
        hi = np.searchsorted(self.t, t_b - 1e-9, side="right")
        a0, w0 = self._at(t_a)
        a1, w1 = self._at(t_b)
        tt = np.concatenate([[t_a], self.t[lo:hi], [t_b]])
        aa = np.vstack([a0, self.a[lo:hi], a1])
        ww = np.vstack([w0, self.w[lo:hi], w1])
        a, w, dt = F.second_order_inputs(tt, aa, ww)
        return tt[1:], a, w, dt


# ---------------------------------------------------------------- fixes


@dataclass(frozen=True, eq=False)
class AttachedFix:
    """A fix tied to keyframe k: ``p_map = p_k + R_k lever_B``.

    ``cov`` is the fix's covariance (G), ``cov_meas`` the part of it that is measurement
    error (without the map's; all of it for an external fix), ``R_k`` the keyframe's
    attitude estimate when the fix was tied to it, ``huber_k`` the Huber threshold its
    source chose (``sources.FixJudge``; None: no kernel).
    """

    k: int
    t_s: float
    p_map: np.ndarray
    lever_B: np.ndarray
    cov: np.ndarray
    cov_meas: np.ndarray
    R_k: np.ndarray
    landmark_id: int
    true_id: int
    source: str
    nis: float
    huber_k: float | None


class FixBatcher:
    """Collects fixes and turns each batch into factors.

    A batch is cut at keyframe boundaries (the fixes of one keyframe all arrive before the
    next keyframe's update), so each keyframe's fixes enter together:

    * ``relative``: the keyframe's fixes fused into one residual; one relative-translation
      factor to the previous fixed keyframe (across batches too: the chain of eq. 14-15
      runs over all fixed keyframes);
    * ``absolute``: the fixes of one landmark at one keyframe fused (their map error is the
      same, counted once; the measurement errors average), then per (keyframe, landmark)
      with ``absolute_form = "fixes"`` a lever-arm position factor on the map point, or with
      ``"landmarks"`` a bearing-range factor to the landmark as a variable ``L(id)`` that has
      the map position as prior (covariance Sigma_map), so a landmark's map error is shared
      by all its sightings, as it is in the data. External fixes: one position factor each.

    Absolute factors take each fix's own Huber threshold (a fused group: their mean), the
    relative chain ``huber_k``.
    """

    def __init__(
        self, form: str, batch_size: int, huber_k: float | None, cov_map: np.ndarray | None,
        absolute_form: str = "landmarks",
    ):
        self.form = form
        self.absolute_form = absolute_form
        self.batch_size = batch_size
        self.huber_k = huber_k
        self.cov_map = cov_map
        self.pending: list[AttachedFix] = []
        self.inserted: list[AttachedFix] = []
        self._last: F.FusedFixes | None = None  # the last fixed keyframe so far (relative chain)
        self._landmarks: set[int] = set()
        self.n_factors = 0

    def add(self, fix: AttachedFix) -> None:
        self.pending.append(fix)

    @property
    def ready(self) -> bool:
        return len(self.pending) >= self.batch_size

    def take(self) -> tuple[gtsam.NonlinearFactorGraph, gtsam.Values, dict[int, gtsam.NonlinearFactor]]:
        """The pending fixes' factors and new values, and each fix factor's twin without a
        kernel by its position in the graph (for the batch smoother's GNC)."""
        graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
        twins: dict[int, gtsam.NonlinearFactor] = {}
        batch, self.pending = self.pending, []
        if self.form == "absolute":
            self._absolute(batch, graph, values, twins)
        else:
            self._relative(batch, graph, twins)
        self.inserted.extend(batch)
        self.n_factors += graph.size()
        return graph, values, twins

    @staticmethod
    def _add(graph: gtsam.NonlinearFactorGraph, twins: dict, make, huber_k: float | None) -> None:
        """Add ``make(huber_k)`` and remember ``make(None)`` as its twin."""
        twins[graph.size()] = make(None)
        graph.add(make(huber_k))

    def _relative(self, batch: list[AttachedFix], graph: gtsam.NonlinearFactorGraph, twins: dict) -> None:
        for k in sorted({f.k for f in batch}):
            group = [f for f in batch if f.k == k]
            # External fixes carry no map error: the map covariance correlates mlla fixes only.
            ids = np.array([f.landmark_id if f.source == "mlla" else -1 for f in group])
            side = F.fuse_fixes(
                k, np.array([f.p_map for f in group]), np.array([f.lever_B for f in group]),
                np.array([f.cov for f in group]), ids, self.cov_map,
            )
            if self._last is not None and self._last.k != k:
                last = self._last
                self._add(graph, twins, lambda h: F.relative_translation_factor(X(last.k), X(k), last, side, self.cov_map, h), self.huber_k)
            self._last = side

    def _absolute(self, batch: list[AttachedFix], graph: gtsam.NonlinearFactorGraph, values: gtsam.Values, twins: dict) -> None:
        groups: dict[tuple[int, int], list[AttachedFix]] = {}
        for f in batch:
            if f.source != "mlla" or self.cov_map is None:
                self._add(graph, twins, lambda h: F.absolute_position_factor(X(f.k), f.p_map, f.lever_B, f.cov, h), f.huber_k)
            else:
                groups.setdefault((f.k, f.landmark_id), []).append(f)
        for (k, lid), group in groups.items():
            R_k = group[0].R_k
            ks = [f.huber_k for f in group]
            huber_k = None if None in ks else float(np.mean(ks))
            lever, cov_B = F.fuse_levers(
                np.array([f.lever_B for f in group]), np.array([R_k.T @ f.cov_meas @ R_k for f in group])
            )
            if self.absolute_form == "fixes":
                cov = F.symmetric(R_k @ cov_B @ R_k.T + self.cov_map)
                p_map = group[0].p_map
                self._add(graph, twins, lambda h: F.absolute_position_factor(X(k), p_map, lever, cov, h), huber_k)
                continue
            if lid not in self._landmarks:
                self._landmarks.add(lid)
                graph.add(gtsam.PriorFactorPoint3(L(lid), group[0].p_map, F.gaussian(self.cov_map)))
                values.insert(L(lid), group[0].p_map)
            self._add(graph, twins, lambda h: F.landmark_factor(X(k), L(lid), lever, cov_B, h), huber_k)


def take_batches(
    batchers, graph: gtsam.NonlinearFactorGraph, values: gtsam.Values, only_ready: bool
) -> dict[int, gtsam.NonlinearFactor]:
    """Append the batchers' pending factors and values (those ready, or all pending) to
    ``graph`` and ``values``; returns the fix factors' kernel-free twins by graph position."""
    twins: dict[int, gtsam.NonlinearFactor] = {}
    for b in batchers:
        if b.ready if only_ready else b.pending:
            fgraph, fvalues, ftwins = b.take()
            twins.update({graph.size() + i: f for i, f in ftwins.items()})
            graph.push_back(fgraph)
            values.insert(fvalues)
    return twins


# ---------------------------------------------------------------- the matcher


class MatcherAdapter:
    """The MLLA matcher the EKF uses, with its result read the same way by the graph."""

    def __init__(self, ds: Dataset, cfg: Config):
        from mlla_graph.mlla.matcher import Matcher  # only the MLLA modes need it

        self.matcher = Matcher.for_run(ds, cfg)
        self.cov_map = self.matcher.cov_map
        lm = ds.map_landmarks
        self._pos = {int(i): np.asarray(p, dtype=float) for i, p in zip(lm.id, lm.position_m)}

    def match(self, frame, R_BtoG, p_BinG, P_pos, P_att, P_att_pos):
        """(fixes with their map points, true ids, every detection's MatchRow)."""
        res = self.matcher.match_frame(frame, R_BtoG, p_BinG, P_pos, P_att=P_att, P_att_pos=P_att_pos)
        matched = res.matched
        fixes = [o.fix for o in matched]
        p_maps = [self.map_point(f, R_BtoG) for f in fixes]
        return fixes, p_maps, [o.detection.true_id for o in matched], res.rows()

    def map_point(self, fix: PositionFix, R_BtoG: np.ndarray) -> np.ndarray:
        """The map landmark of a fix: ``p_fix + R p_LinB`` (or the map entry of its id)."""
        if fix.p_LinB_m is not None:
            return np.asarray(fix.p_BinG_m, dtype=float) + R_BtoG @ np.asarray(fix.p_LinB_m, dtype=float)
        return self._pos[int(fix.landmark_id)]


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
    fix_twins: dict[int, gtsam.NonlinearFactor] = field(default_factory=dict)  # graph index -> fix factor without kernel


def _prior_factors(ds: Dataset, g: GraphConfig) -> tuple[gtsam.NonlinearFactorGraph, gtsam.Values]:
    s = ds.initial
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


def _vo_factor(m, i: int, j: int, sigma_scale: float, calibrated: bool) -> gtsam.NonlinearFactor:
    """VO from keyframe i to j; calibrated: with the calibration of keyframe j, ``C(j)``."""
    R_rel, p_rel = quat_to_matrix(m.q_B1toB0), np.asarray(m.p_B1inB0_m, dtype=float)
    cov = sigma_scale**2 * np.asarray(m.cov, dtype=float)
    if calibrated:
        return F.calibrated_vo_factor(R_rel, p_rel, cov, X(i), X(j), C(j))
    return gtsam.BetweenFactorPose3(X(i), X(j), gtsam.Pose3(gtsam.Rot3(R_rel), p_rel), F.gaussian(cov))


def _events(ds: Dataset, cfg: Config, schedule: np.ndarray, use_mlla: bool) -> list[tuple[float, int, object]]:
    """Keyframes, external fixes and the frames to match, in time order (``_FIX`` first at
    one time, so that a fix enters with the keyframe of its time)."""
    ev: list[tuple[float, int, object]] = [(float(t), _KEYFRAME, None) for t in schedule[1:]]
    for e in event_stream(ds, cfg, use_mlla, False, schedule[0], schedule[-1]):
        if e.kind == Kind.FIX:
            ev.append((e.t_s, _FIX, e.payload))
        elif e.kind == Kind.FRAME and e.match:
            ev.append((e.t_s, _FRAME, e.payload))
    return sorted(ev, key=lambda e: (e[0], e[1]))


def forward_pass(ds: Dataset, cfg: Config, mlla_mode: str, solver: Solver) -> ForwardPass:
    """Run the keyframe cycle over the whole run with ``solver`` (see module doc); a run
    without an initial state is aligned from its data first (``alignment.ensure_initial``)."""
    check_mode(mlla_mode)
    ds, _ = ensure_initial(ds)
    check_observable(ds, cfg)
    wall0 = time.perf_counter()
    g, src = cfg.graph, cfg.sources
    c = ds.imu_calibration
    k_n = src.imu.noise_scale
    gravity = np.asarray(ds.gravity_G, dtype=float)

    def imu_params(accel: float, gyro: float) -> gtsam.PreintegrationCombinedParams:
        return F.imu_params(
            gravity, accel, gyro, k_n * c.accel_bias_random_walk, k_n * c.gyro_bias_random_walk, g.integration_sigma
        )

    params = imu_params(k_n * c.accel_noise_density, k_n * c.gyro_noise_density)
    gaps = imu_gaps(ds.imu, src.imu)
    gap_params = {
        gap: imu_params(*gap_densities(k_n * c.accel_noise_density, k_n * c.gyro_noise_density, gap[1] - gap[0], src.imu))
        for gap in gaps
    }

    def params_from(t: float) -> gtsam.PreintegrationCombinedParams:
        """The preintegration noise of the segment that starts at t (keyframes bound the gaps)."""
        gap = gap_at(gaps, t)
        return params if gap is None else gap_params[gap]

    use_mlla = mlla_mode != "off" and ds.frames is not None and ds.map_landmarks is not None and len(ds.map_landmarks) > 0
    matcher = MatcherAdapter(ds, cfg) if use_mlla else None
    cov_map = matcher.cov_map if matcher is not None else None
    batcher = FixBatcher(
        "relative" if mlla_mode == "relative" else "absolute", src.mlla.batch_size,
        src.mlla.huber_k if src.mlla.kernel == "huber" else None, cov_map, g.absolute_form,
    )
    ext_batcher = FixBatcher("absolute", 1, None, None)  # external fixes enter when they arrive
    mlla_judge, ext_judge = FixJudge(src.mlla), FixJudge(src.external)
    ext_judged: list[tuple[AttachedFix, int]] = []  # every external fix as judged, and its FixRecord's index

    schedule = keyframe_schedule(ds, cfg, gaps)
    calib_rw_cov = np.diag(np.square([g.vo_scale_random_walk, math.radians(g.vo_heading_random_walk_deg)]))
    vo_by_t1: dict[float, list] = {}
    if g.use_vo and ds.vo:
        for m in ds.vo:
            vo_by_t1.setdefault(round(m.t1_s, 6), []).append(m)
    feed = ImuFeed(ds)
    out = ForwardPass(graph=gtsam.NonlinearFactorGraph())

    def update(graph: gtsam.NonlinearFactorGraph, values: gtsam.Values, twins: dict | None = None) -> None:
        t_up = time.perf_counter()
        try:
            solver.update(graph, values)
        except RuntimeError as err:  # GTSAM's IndeterminantLinearSystemException and kin
            raise MllaError(f"graph: the solver failed at t = {out.keyframe_t[-1]:.3f} s: {err}") from None
        out.update_ms.append(1e3 * (time.perf_counter() - t_up))
        out.fix_twins.update({out.graph.size() + i: f for i, f in (twins or {}).items()})
        out.graph.push_back(graph)

    def record(k: int) -> KeyframeRecord:
        pose, v, bias = solver.state(k)
        return KeyframeRecord(out.keyframe_t[k], pose, v, bias, solver.cov_xv(k))

    # Keyframe 0.
    graph, values = _prior_factors(ds, g)
    out.keyframe_t.append(float(schedule[0]))
    update(graph, values)
    cur = record(0)
    out.records.append(cur)
    k = 0
    pim = gtsam.PreintegratedCombinedMeasurements(params_from(float(schedule[0])), cur.bias)
    t_cur = float(schedule[0])
    keyframe_ids = {round(float(schedule[0]), 6): 0}

    def integrate_to(t: float) -> float | None:
        """Integrate to t; with the distance rule, stop early at the sample where it fires."""
        nonlocal t_cur
        if t <= t_cur + 1e-9:
            return None
        t_ends, a, w, dt = feed.inputs(t_cur, t)
        if g.keyframe_distance_m is None:
            for j in range(len(dt)):
                pim.integrateMeasurement(a[j], w[j], dt[j])
            t_cur = t
            return None
        nav = gtsam.NavState(cur.pose, cur.v)
        for j in range(len(dt)):
            pim.integrateMeasurement(a[j], w[j], dt[j])
            if np.linalg.norm(pim.predict(nav, cur.bias).position() - cur.pose.translation()) >= g.keyframe_distance_m:
                t_cur = float(t_ends[j])
                return t_cur if t_cur < t - 1e-9 else None
        t_cur = t
        return None

    def new_keyframe(t: float) -> None:
        nonlocal k, cur, pim
        cycle0 = time.perf_counter()
        pred = pim.predict(gtsam.NavState(cur.pose, cur.v), cur.bias)
        graph = gtsam.NonlinearFactorGraph()
        values = gtsam.Values()
        j = k + 1
        graph.add(gtsam.CombinedImuFactor(X(k), V(k), X(j), V(j), B(k), B(j), pim))
        values.insert(X(j), pred.pose())
        values.insert(V(j), pred.velocity())
        values.insert(B(j), cur.bias)
        if g.vo_calibrated:  # the calibration's random walk from keyframe k to j
            values.insert(C(j), solver.vector(C(k)))
            graph.add(gtsam.BetweenFactorVector(C(k), C(j), np.zeros(2), F.gaussian(calib_rw_cov * (t - cur.t_s))))
        for m in vo_by_t1.get(round(t, 6), []):
            i = keyframe_ids.get(round(m.t0_s, 6))
            if i is not None:
                graph.add(_vo_factor(m, i, j, g.vo_sigma_scale, g.vo_calibrated))
        twins = take_batches((ext_batcher, batcher), graph, values, only_ready=True)
        out.keyframe_t.append(t)
        keyframe_ids[round(t, 6)] = j
        update(graph, values, twins)
        k = j
        cur = record(k)
        out.records.append(cur)
        pim = gtsam.PreintegratedCombinedMeasurements(params_from(t), cur.bias)
        out.latency_ms.append(1e3 * (time.perf_counter() - cycle0))

    def predicted() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(R, p) at the current time and G-frame P_pos, P_att, P_att_pos carried from X(k), V(k)."""
        nav = pim.predict(gtsam.NavState(cur.pose, cur.v), cur.bias)
        R_k = cur.pose.rotation().matrix()
        dt = pim.deltaTij()
        d = nav.position() - cur.pose.translation() - cur.v * dt - 0.5 * gravity * dt * dt  # R_k dP
        Tg = np.zeros((9, 9))
        Tg[:3, :3], Tg[3:6, 3:6], Tg[6:, 6:] = R_k, R_k, np.eye(3)
        P = Tg @ cur.cov_xv @ Tg.T  # (dtheta_G, dp_G, dv_G)
        J = np.zeros((6, 9))
        J[:3, :3] = np.eye(3)
        J[3:, :3] = -skew(d)
        J[3:, 3:6] = np.eye(3)
        J[3:, 6:] = dt * np.eye(3)
        Pf = J @ P @ J.T
        if dt > 0:
            Q = np.asarray(pim.preintMeasCov())[:6, :6]
            Rb = np.zeros((6, 6))
            Rb[:3, :3], Rb[3:, 3:] = R_k, R_k
            Pf += Rb @ Q @ Rb.T
        Pf = F.symmetric(Pf)
        return nav.pose().rotation().matrix(), nav.position(), Pf[3:, 3:], Pf[:3, :3], Pf[:3, 3:]

    def attach(
        t: float, p_map: np.ndarray, w_G: np.ndarray, p_pred: np.ndarray, cov: np.ndarray, cov_meas: np.ndarray,
        lids: np.ndarray, true_ids: list[int], nis: np.ndarray, huber_k: list[float | None],
    ) -> None:
        """Tie m MLLA fixes (rows) to keyframe k: the measured body -> landmark vectors ``w_G``
        (G) plus the predicted motion from keyframe k to time t."""
        R_k = cur.pose.rotation().matrix()
        levers = (p_pred - cur.pose.translation() + w_G) @ R_k  # rows R_k^T (...)
        for i in range(len(levers)):
            lid, tid, ni = int(lids[i]), int(true_ids[i]), float(nis[i])
            batcher.add(AttachedFix(k, t, p_map[i], levers[i], cov[i], cov_meas[i], R_k, lid, tid, "mlla", ni, huber_k[i]))

    def external_fix(t: float, fix: PositionFix) -> None:
        """Judge an external fix against the prediction at its time; accepted, it waits in
        ``ext_batcher`` for the keyframe of its time (the next update); on re-acquisition
        the agreeing refused fixes before it enter too, at their own keyframes."""
        _, p, P_pos, _, _ = predicted()
        p_fix = np.asarray(fix.p_BinG_m, dtype=float)
        cov = stated_covariance(fix.cov_m2, src.external)
        verdict = ext_judge.judge(t, p_fix - p, cov, cov + P_pos, src.external.gate_in_graph)
        # The fix's keyframe: the next one when the schedule has one at t (always, but for a
        # fix at the very first keyframe), its predicted motion from keyframe k otherwise.
        at_next = round(t, 6) in scheduled and t > cur.t_s + _TOL_S
        kf, lever = (k + 1, np.zeros(3)) if at_next else (k, (p - cur.pose.translation()) @ cur.pose.rotation().matrix())
        af = AttachedFix(kf, t, p_fix, lever, cov, cov, cur.pose.rotation().matrix(), -1, -1, "external", verdict.nis,
                         verdict.huber_k)
        ext_judged.append((af, len(out.fixes)))
        out.fixes.append(FixRecord(t, "external", -1, -1, verdict.accepted, verdict.nis))
        if verdict.accepted:
            ext_batcher.add(af)
        for index in verdict.reacquired:  # quadratic at insertion, as the newest (FixJudge)
            old, rec_index = ext_judged[index]
            d_meas = math.sqrt(float((old.p_map - p) @ np.linalg.solve(old.cov, old.p_map - p)))
            kernel = None if verdict.huber_k is None else max(src.external.huber_k, d_meas)
            ext_batcher.add(replace(old, huber_k=kernel))
            out.fixes[rec_index] = replace(out.fixes[rec_index], accepted=True)

    scheduled = {round(float(t), 6) for t in schedule}
    for t, kind, payload in _events(ds, cfg, schedule, use_mlla):
        while (t_kf := integrate_to(t)) is not None:  # distance keyframes on the way
            new_keyframe(t_kf)
        if kind == _KEYFRAME:
            new_keyframe(t)
        elif kind == _FIX:
            external_fix(t, payload)
        elif kind == _FRAME:
            frame: Frame = payload
            R, p, P_pos, P_att, P_att_pos = predicted()
            t_m = time.perf_counter()
            fixes, p_maps, true_ids, rows = matcher.match(frame, R, p, P_pos, P_att, P_att_pos)
            out.match_ms.append(1e3 * (time.perf_counter() - t_m))
            out.match_rows.extend(rows)
            if not fixes:
                continue
            p_fix = np.array([f.p_BinG_m for f in fixes], dtype=float)
            p_map = np.array(p_maps, dtype=float)
            cov = np.array([stated_mlla_covariance(f.cov_m2, cov_map, src.mlla) for f in fixes], dtype=float)
            w_G = p_map - p_fix  # R p_LinB: the measurement itself
            S = F.fix_innovation_covs(cov, w_G, P_pos, P_att, P_att_pos)
            verdicts = [mlla_judge.judge(t, p_fix[i] - p, cov[i], S[i], src.mlla.gate_in_graph) for i in range(len(fixes))]
            lids = np.array([f.landmark_id for f in fixes], dtype=np.int64)
            out.fixes.extend(
                FixRecord(t, "mlla", int(lid), int(tid), v.accepted, v.nis) for lid, tid, v in zip(lids, true_ids, verdicts)
            )
            ok = np.array([v.accepted for v in verdicts])
            if ok.any():
                attach(t, p_map[ok], w_G[ok], p, cov[ok], cov[ok] - cov_map, lids[ok], [true_ids[i] for i in np.flatnonzero(ok)],
                       np.array([v.nis for v in verdicts])[ok], [v.huber_k for v in verdicts if v.accepted])

    if batcher.pending or ext_batcher.pending:  # the last, incomplete batch
        cycle0 = time.perf_counter()
        graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
        update(graph, values, take_batches((ext_batcher, batcher), graph, values, only_ready=False))
        out.records[-1] = record(k)
        out.latency_ms[-1] += 1e3 * (time.perf_counter() - cycle0)
    out.n_fix_factors = batcher.n_factors + ext_batcher.n_factors
    out.health = ext_judge.health()
    out.runtime_s = time.perf_counter() - wall0
    return out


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
