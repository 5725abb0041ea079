"""The graph's forward pass over a run, as a class that reads like the EKF: the keyframe
state is its fields, one method per event.

Both modes run this pass; it adds exactly the same factors in the same order:

* keyframe 0: priors on ``X(0)``, ``V(0)``, ``B(0)`` from the run's initial state and
  sigmas (the attitude sigma, about G axes, turned into the Pose3 body tangent), and with
  the VO calibration (``GraphConfig.vo_calibrated``) on ``C(0) = 0``;
* each later keyframe: a ``CombinedImuFactor`` from the previous one (IMU fed second
  order, ``factors.second_order_inputs``; over an IMU gap with the gap's noise,
  ``sources.gap_densities``), visual odometry ending there (``BetweenFactorPose3``, or
  ``factors.calibrated_vo_factor`` on ``C(j)``, tied to ``C(k)`` by the calibration's
  random walk), the external fixes of its time, and the pending MLLA fixes once at least
  ``sources.mlla.batch_size`` of them have gathered (``fixes.FixBatcher``); initial values
  predicted from the previous keyframe's current estimate (never from ground truth);
* after the last keyframe, the fixes still pending.

Frames are matched as they come, between keyframes: the MLLA matcher (the EKF's, with the
same call) gets the newest keyframe's estimate predicted to the frame time by the running
preintegration, and its joint marginal covariance of pose and velocity carried to the
frame time (attitude in G, cross-covariance E[dtheta dp^T]); the matcher's own
reprojection check is the geometric consistency test before insertion (it returns only
fixes that passed); the MLLA source's own gate applies only with
``sources.mlla.gate_in_graph`` (off: the paper's graph judges them by its Huber kernel
alone). Each fix is tied to that keyframe by the lever arm from the keyframe's body to the
landmark, in the keyframe's body frame, ``lever_B = R_k^T ((p_hat(t) - p_k) + R(t) p_LinB)``:
the measured body -> landmark vector plus the predicted motion from the keyframe to the
frame (its error, ~ sigma_v dt over < 1 s, is ~1 cm against decimetre fixes). External
fixes (``ds.fixes``) enter when they arrive, each as an absolute position factor on the
keyframe of its own time (in every mode, as the EKF's VINS baseline keeps them), judged by
their source (``sources.FixJudge``): gated on the innovation, the Huber threshold counted
in innovation sigmas, and refused fixes that agree with one another taken in together when
they re-acquire. A solver (iSAM2 online) provides the estimates; ``batch`` re-solves the
collected graph with Levenberg-Marquardt.

Fix records: ``accepted`` is the source's verdict (gate, or re-acquisition); ``nis`` is the
innovation against the estimate it was judged with, ``(p_fix - p_hat)^T S^-1 (p_fix -
p_hat)``, S holding the fix covariance and the state's at the landmark.

Keyframe times (``builder.keyframe_schedule``): the visual-odometry keyframes when there
is VO, the external fixes' times, the IMU gaps' ends, and gaps between these longer than
``keyframe_interval_s`` filled at that interval; optionally also when the predicted
distance since the last keyframe reaches ``keyframe_distance_m``; and a last keyframe at
the last IMU sample (none later).
"""

from __future__ import annotations

import math
import time
from dataclasses import replace
from functools import partial

import gtsam
import numpy as np

from mlla_graph import MllaError
from mlla_graph.config import Config
from mlla_graph.estimators.alignment import ensure_initial
from mlla_graph.estimators.base import FixRecord
from mlla_graph.estimators.graph import factors as F
from mlla_graph.estimators.graph.builder import (
    EVENT_FIX,
    EVENT_FRAME,
    EVENT_KEYFRAME,
    ForwardPass,
    ImuFeed,
    KeyframeRecord,
    MatcherAdapter,
    Solver,
    check_mode,
    check_observable,
    keyframe_schedule,
    pass_events,
    prior_factors,
    vo_factor,
)
from mlla_graph.estimators.graph.fixes import AttachedFix, FixBatcher, take_batches
from mlla_graph.estimators.graph.keys import B, C, V, X
from mlla_graph.estimators.sources import (
    FixJudge,
    gap_at,
    gap_densities,
    payload_as,
    sources_health,
    stated_covariance,
    stated_covariances,
)
from mlla_graph.estimators.state_sources import run_sources
from mlla_graph.geometry import skew
from mlla_graph.types import Dataset, Frame, PositionFix

_TOL_S = 1e-6  # times closer than this are the same instant


class GraphEstimator:
    """One forward pass: ``run()`` handles the run's events in time order and returns the
    ``ForwardPass``. State: the newest keyframe ``k`` (its record ``cur``), the running
    preintegration ``pim`` from it to ``t_cur``, the fix batchers and the sources' judges."""

    def __init__(self, ds: Dataset, cfg: Config, mlla_mode: str, solver: Solver):
        check_mode(mlla_mode)
        ds, _ = ensure_initial(ds, cfg.sources.imu)
        self.gaps = check_observable(ds, cfg)
        self.wall0 = time.perf_counter()
        self.ds, self.cfg, self.solver = ds, cfg, solver
        self.g, self.src = cfg.graph, cfg.sources
        self.gravity = np.asarray(ds.gravity_G, dtype=float)
        self._params = self._imu_params()
        self.use_mlla = (
            mlla_mode != "off" and ds.frames is not None and ds.map_landmarks is not None and len(ds.map_landmarks) > 0
        )
        self.matcher = MatcherAdapter(ds, cfg) if self.use_mlla else None
        self.cov_map = self.matcher.cov_map if self.matcher is not None else None
        mlla = self.src.mlla
        self.batcher = FixBatcher(
            "relative" if mlla_mode == "relative" else "absolute", mlla.batch_size,
            mlla.huber_k if mlla.kernel == "huber" else None, self.cov_map, self.g.absolute_form,
        )
        self.ext_batcher = FixBatcher("absolute", 1, None, None)  # external fixes enter when they arrive
        self.mlla_judge, self.ext_judge = FixJudge(mlla), FixJudge(self.src.external)
        self.ext_judged: list[tuple[AttachedFix, int]] = []  # every external fix as judged, its FixRecord's index
        self.state_sources = run_sources(ds, cfg)
        self.state_judges = {src.name: FixJudge(src.cfg, src.terms) for src in self.state_sources}
        self.state_judged: dict[str, list[tuple[int, int]]] = {src.name: [] for src in self.state_sources}
        self.state_pending = gtsam.NonlinearFactorGraph()  # accepted samples, for the next update
        sparse = [t for src in self.state_sources if src.median_interval_s > self.g.keyframe_interval_s for t in src.t_s]
        self.schedule = keyframe_schedule(ds, cfg, self.gaps, sparse)
        self.scheduled = {round(float(t), 6) for t in self.schedule}
        self.calib_rw_cov = np.diag(np.square([self.g.vo_scale_random_walk, math.radians(self.g.vo_heading_random_walk_deg)]))
        self.vo_by_t1: dict[float, list] = {}
        if self.g.use_vo and ds.vo:
            for m in ds.vo:
                self.vo_by_t1.setdefault(round(m.t1_s, 6), []).append(m)
        self.feed = ImuFeed(ds)
        self.out = ForwardPass(graph=gtsam.NonlinearFactorGraph())

    # ------------------------------------------------------------ the IMU model

    def _imu_params(self) -> dict[tuple[float, float] | None, gtsam.PreintegrationCombinedParams]:
        """Preintegration parameters: the run's IMU noise (``None`` key) and each gap's."""
        c, k_n = self.ds.imu_calibration, self.src.imu.noise_scale
        accel, gyro = k_n * c.accel_noise_density, k_n * c.gyro_noise_density

        def params(a: float, w: float) -> gtsam.PreintegrationCombinedParams:
            return F.imu_params(
                self.gravity, a, w, k_n * c.accel_bias_random_walk, k_n * c.gyro_bias_random_walk, self.g.integration_sigma
            )

        out: dict[tuple[float, float] | None, gtsam.PreintegrationCombinedParams] = {None: params(accel, gyro)}
        out.update({gap: params(*gap_densities(accel, gyro, gap[1] - gap[0], self.src.imu)) for gap in self.gaps})
        return out

    def _params_from(self, t: float) -> gtsam.PreintegrationCombinedParams:
        """The preintegration noise of the segment that starts at t (keyframes bound the gaps)."""
        return self._params[gap_at(self.gaps, t)]

    # ------------------------------------------------------------ the pass

    def run(self) -> ForwardPass:
        self._first_keyframe()
        for t, kind, payload in pass_events(self.ds, self.cfg, self.schedule, self.use_mlla, self.gaps):
            while (t_kf := self._integrate_to(t)) is not None:  # distance keyframes on the way
                self._new_keyframe(t_kf)
            if kind == EVENT_KEYFRAME:
                self._new_keyframe(t)
            elif kind == EVENT_FIX:
                self._external_fix(t, payload_as(payload, PositionFix))
            elif kind == EVENT_FRAME:
                self._frame(t, payload_as(payload, Frame))
        self._finish()
        return self.out

    def _update(self, graph: gtsam.NonlinearFactorGraph, values: gtsam.Values, twins: dict | None = None) -> None:
        out = self.out
        t_up = time.perf_counter()
        try:
            self.solver.update(graph, values)
        except RuntimeError as err:  # GTSAM's IndeterminantLinearSystemException and kin
            raise MllaError(f"graph: the solver failed at t = {out.keyframe_t[-1]:.3f} s: {err}") from None
        out.update_ms.append(1e3 * (time.perf_counter() - t_up))
        out.fix_twins.update({out.graph.size() + i: f for i, f in (twins or {}).items()})
        out.graph.push_back(graph)

    def _record(self, k: int) -> KeyframeRecord:
        pose, v, bias = self.solver.state(k)
        return KeyframeRecord(self.out.keyframe_t[k], pose, v, bias, self.solver.cov_xv(k))

    def _first_keyframe(self) -> None:
        t0 = float(self.schedule[0])
        graph, values = prior_factors(self.ds, self.g)
        self.out.keyframe_t.append(t0)
        self._update(graph, values)
        self.k, self.cur = 0, self._record(0)
        self.out.records.append(self.cur)
        self.pim = gtsam.PreintegratedCombinedMeasurements(self._params_from(t0), self.cur.bias)
        self.t_cur = t0
        self.keyframe_ids = {round(t0, 6): 0}
        self._state_samples(t0)

    def _integrate_to(self, t: float) -> float | None:
        """Integrate to t; with the distance rule, stop early at the sample where it fires."""
        tol = self.feed.tol
        if t <= self.t_cur + tol:
            return None
        t_ends, a, w, dt = self.feed.inputs(self.t_cur, t)
        pim, cur, limit = self.pim, self.cur, self.g.keyframe_distance_m
        if limit is None:
            integrate = pim.integrateMeasurement
            for a_j, w_j, dt_j in zip(a, w, dt.tolist()):
                integrate(a_j, w_j, dt_j)
            self.t_cur = t
            return None
        nav = gtsam.NavState(cur.pose, cur.v)
        for j in range(len(dt)):
            pim.integrateMeasurement(a[j], w[j], dt[j])
            if np.linalg.norm(pim.predict(nav, cur.bias).position() - cur.pose.translation()) >= limit:
                self.t_cur = float(t_ends[j])
                return self.t_cur if self.t_cur < t - tol else None
        self.t_cur = t
        return None

    def _new_keyframe(self, t: float) -> None:
        cycle0 = time.perf_counter()
        k, cur, g = self.k, self.cur, self.g
        pred = self.pim.predict(gtsam.NavState(cur.pose, cur.v), cur.bias)
        graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
        j = k + 1
        graph.add(gtsam.CombinedImuFactor(X(k), V(k), X(j), V(j), B(k), B(j), self.pim))
        values.insert(X(j), pred.pose())
        values.insert(V(j), pred.velocity())
        values.insert(B(j), cur.bias)
        if g.vo_calibrated:  # the calibration's random walk from keyframe k to j
            values.insert(C(j), self.solver.vector(C(k)))
            graph.add(gtsam.BetweenFactorVector(C(k), C(j), np.zeros(2), F.gaussian(self.calib_rw_cov * (t - cur.t_s))))
        for m in self.vo_by_t1.get(round(t, 6), []):
            i = self.keyframe_ids.get(round(m.t0_s, 6))
            if i is not None:
                graph.add(vo_factor(m, i, j, g.vo_sigma_scale, g.vo_calibrated))
        twins = take_batches((self.ext_batcher, self.batcher), graph, values, only_ready=True)
        graph.push_back(self.state_pending)
        self.state_pending = gtsam.NonlinearFactorGraph()
        self.out.keyframe_t.append(t)
        self.keyframe_ids[round(t, 6)] = j
        self._update(graph, values, twins)
        self.k, self.cur = j, self._record(j)
        self.out.records.append(self.cur)
        self.pim = gtsam.PreintegratedCombinedMeasurements(self._params_from(t), self.cur.bias)
        self._state_samples(t)
        self.out.latency_ms.append(1e3 * (time.perf_counter() - cycle0))

    def _predicted(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(R, p) at the current time and G-frame P_pos, P_att, P_att_pos carried from X(k), V(k)."""
        cur, pim = self.cur, self.pim
        nav = pim.predict(gtsam.NavState(cur.pose, cur.v), cur.bias)
        R_k = cur.pose.rotation().matrix()
        dt = pim.deltaTij()
        d = nav.position() - cur.pose.translation() - cur.v * dt - 0.5 * self.gravity * dt * dt  # R_k dP
        P = F.nav_cov_to_G(R_k, cur.cov_xv)  # (dtheta_G, dp_G, dv_G)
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

    # ------------------------------------------------------------ fixes

    def _external_fix(self, t: float, fix: PositionFix) -> None:
        """Judge an external fix against the prediction at its time; accepted, it waits in
        ``ext_batcher`` for the keyframe of its time (the next update); on re-acquisition
        the agreeing refused fixes before it enter too, at their own keyframes."""
        cfg, cur, out = self.src.external, self.cur, self.out
        _, p, P_pos, _, _ = self._predicted()
        p_fix = np.asarray(fix.p_BinG_m, dtype=float)
        cov = stated_covariance(fix.cov_m2, cfg)
        verdict = self.ext_judge.judge(t, p_fix - p, cov, cov + P_pos, cfg.gate_in_graph)
        # The fix's keyframe: the next one when the schedule has one at t (always, but for a
        # fix at the very first keyframe), its predicted motion from keyframe k otherwise.
        R_k = cur.pose.rotation().matrix()
        at_next = round(t, 6) in self.scheduled and t > cur.t_s + _TOL_S
        kf, lever = (self.k + 1, np.zeros(3)) if at_next else (self.k, (p - cur.pose.translation()) @ R_k)
        af = AttachedFix(kf, t, p_fix, lever, cov, cov, R_k, -1, -1, "external", verdict.nis, verdict.huber_k)
        self.ext_judged.append((af, len(out.fixes)))
        out.fixes.append(FixRecord(t, "external", -1, -1, verdict.accepted, verdict.nis))
        if verdict.accepted:
            self.ext_batcher.add(af)
        for index in verdict.reacquired:  # quadratic at insertion, as the newest (FixJudge)
            old, rec_index = self.ext_judged[index]
            d_meas = math.sqrt(float((old.p_map - p) @ np.linalg.solve(old.cov, old.p_map - p)))
            kernel = None if verdict.huber_k is None else max(cfg.huber_k, d_meas)
            self.ext_batcher.add(replace(old, huber_k=kernel))
            out.fixes[rec_index] = replace(out.fixes[rec_index], accepted=True)

    def _state_samples(self, t: float) -> None:
        """Each state source's sample at keyframe k (time t; a dense stream's nearest within
        half its interval, a sparse one's own keyframe), judged against the keyframe's
        estimate and covariance; accepted (or re-acquired with it), its factor waits in
        ``state_pending`` for the next update."""
        cur = self.cur
        R, p, v = cur.pose.rotation().matrix(), cur.pose.translation(), np.asarray(cur.v, dtype=float)
        P = F.nav_cov_to_G(R, cur.cov_xv)
        for src in self.state_sources:
            dense = src.median_interval_s <= self.g.keyframe_interval_s
            i = src.nearest(t, 0.5 * src.median_interval_s if dense else _TOL_S)
            judged = self.state_judged[src.name]
            if i is None or (judged and judged[-1][1] == i):
                continue
            obs = src.observe(i, R, p, v)
            verdict = self.state_judges[src.name].judge(t, obs.r, obs.cov, obs.J @ P @ obs.J.T + obs.cov, src.cfg.gate_in_graph)
            judged.append((self.k, i))
            for k, j in [judged[n] for n in verdict.reacquired] + ([judged[-1]] if verdict.accepted else []):
                observe = partial(src.observe, j)
                self.state_pending.add(F.state_factor(observe, src.observe(j, R, p, v).cov, verdict.huber_k, X(k), V(k)))

    def _frame(self, t: float, frame: Frame) -> None:
        """Match a frame from the prediction at its time; its MLLA source judges each fix,
        and the accepted ones are tied to keyframe k for the next batch."""
        out, mlla = self.out, self.src.mlla
        if self.matcher is None:  # frames are matched only in the MLLA modes, which build the matcher
            raise RuntimeError(f"graph: a frame to match at t = {t:.3f} s without a matcher (mlla mode off)")
        R, p, P_pos, P_att, P_att_pos = self._predicted()
        t_m = time.perf_counter()
        ms, true_ids, rows = self.matcher.match(frame, R, p, P_pos, P_att, P_att_pos)
        out.match_ms.append(1e3 * (time.perf_counter() - t_m))
        out.match_rows.extend(rows)
        if not len(ms.landmark_ids):
            return
        # The measurements as the source states them (sources.stated_measurements).
        p_map = ms.p_map_G_m
        w_G = ms.p_LinB_m @ R.T  # R p_LinB: the measurement itself, in G
        p_fix = p_map - w_G  # the fixes (eq. 6), as measurement.position_fixes makes them
        cov_meas = stated_covariances(ms.cov_meas_G_m2, mlla)
        shared = None if ms.cov_shared_G_m2 is None else mlla.sigma_scale**2 * ms.cov_shared_G_m2
        cov = cov_meas + ms.cov_map_m2
        S = F.fix_innovation_covs(cov, w_G, P_pos, P_att, P_att_pos)
        verdicts = self.mlla_judge.judge_all(t, p_fix - p, cov, S, mlla.gate_in_graph)
        lids = ms.landmark_ids.tolist()
        tids = [int(i) for i in true_ids]
        out.fixes.extend(
            FixRecord(t, "mlla", lid, tid, v.accepted, v.nis) for lid, tid, v in zip(lids, tids, verdicts)
        )
        # Tie the accepted ones to keyframe k: the measured body -> landmark vectors plus the
        # predicted motion from keyframe k to t, in its body frame.
        R_k = self.cur.pose.rotation().matrix()
        levers = (p - self.cur.pose.translation() + w_G) @ R_k  # rows R_k^T (...)
        for i, v in enumerate(verdicts):
            if v.accepted:
                self.batcher.add(AttachedFix(
                    self.k, t, p_map[i], levers[i], cov[i], cov_meas[i], R_k, lids[i], tids[i],
                    "mlla", v.nis, v.huber_k, None if shared is None else shared[i],
                ))

    def _finish(self) -> None:
        """The last, incomplete batches, then the pass's counts and health."""
        out = self.out
        if self.batcher.pending or self.ext_batcher.pending or self.state_pending.size():
            cycle0 = time.perf_counter()
            graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
            twins = take_batches((self.ext_batcher, self.batcher), graph, values, only_ready=False)
            graph.push_back(self.state_pending)
            self._update(graph, values, twins)
            out.records[-1] = self._record(self.k)
            out.latency_ms[-1] += 1e3 * (time.perf_counter() - cycle0)
        out.n_fix_factors = self.batcher.n_factors + self.ext_batcher.n_factors
        out.health = sources_health(self.ext_judge, self.state_judges)
        out.runtime_s = time.perf_counter() - self.wall0


def forward_pass(ds: Dataset, cfg: Config, mlla_mode: str, solver: Solver) -> ForwardPass:
    """Run the keyframe cycle over the whole run with ``solver`` (module doc); a run without
    an initial state is aligned from its data first (``alignment.ensure_initial``)."""
    return GraphEstimator(ds, cfg, mlla_mode, solver).run()
