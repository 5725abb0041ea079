"""The EKF over a run: the sources' events in time order, IMU propagation between them,
updates at them.

Events at one time are handled in ``sources.Kind`` order: visual odometry (which closes the
interval ending at its t1), cloning for the next interval, IMU gap boundaries, external
fixes, state sources' samples (``state_sources``), then the frame's MLLA matches; the
estimate is recorded after the frame. Frames are
matched at the MLLA source's rate; a frame that is only recorded does not stop the
propagation: the next propagation records it from its own pass. Over an IMU gap the process
noise is the gap's (``sources.gap_densities``). External fixes are judged by their source
(``sources.FixJudge``): gated on the innovation, and when refused fixes in a row agree with
one another the filter re-acquires by inflating its core covariance until the newest one
fits (``updates.inflation_to_admit``); a state source's samples the same way, each
with its own judge.
"""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np

from mlla_graph.config import Config, ExternalSourceConfig
from mlla_graph.estimators.alignment import ensure_initial, require_initial
from mlla_graph.estimators.base import EstimatorResult, FixRecord
from mlla_graph.estimators.ekf.propagation import ProcessNoise, Snapshot, imu_segment_through, propagate
from mlla_graph.estimators.ekf.state import POS, TH, EkfState, clone_pose, initial_state, keep_landmarks
from mlla_graph.estimators.ekf.updates import (
    inflate_core,
    inflation_to_admit,
    kalman_update,
    position_fix_model,
    state_observation_model,
    update_landmark_measurements,
    update_pose_fix,
    update_position_fixes,
    update_vo,
)
from mlla_graph.estimators.sources import (
    Event,
    FixJudge,
    Kind,
    Verdict,
    event_stream,
    gap_densities,
    imu_gaps,
    payload_as,
    sources_health,
    stated_covariance,
    stated_measurements,
)
from mlla_graph.estimators.state_sources import StateSample, run_sources
from mlla_graph.geometry import matrix_to_quat
from mlla_graph.mlla.matcher import Matcher
from mlla_graph.mlla.measurement import position_fixes
from mlla_graph.types import Dataset, Frame, MatchRow, PositionFix, Trajectory, VoMeasurement


def process_noise(ds: Dataset, cfg: Config) -> ProcessNoise:
    c, k = ds.imu_calibration, cfg.sources.imu.noise_scale
    return ProcessNoise(
        gyro=k * c.gyro_noise_density, accel=k * c.accel_noise_density,
        gyro_bias_rw=k * c.gyro_bias_random_walk, accel_bias_rw=k * c.accel_bias_random_walk,
        landmark_rw=cfg.ekf.landmark_random_walk,
    )


def _record_times(events: list[Event], t_min: float, t_max: float, interval_s: float) -> list[float]:
    """Without frames the estimate is recorded at the measurement times and every
    ``interval_s`` from the start."""
    times = {e.t_s for e in events if e.kind in (Kind.VO_START, Kind.VO_END, Kind.FIX)}
    times.update(t_min + interval_s * np.arange(int(np.floor((t_max - t_min) / interval_s + 1e-9)) + 1))
    return sorted(times)


def run_ekf(ds: Dataset, cfg: Config, use_mlla: bool = True) -> EstimatorResult:
    """Run the filter over a dataset. ``use_mlla`` switches the MLLA matches off (the
    VINS baseline: IMU + visual odometry, plus any external fixes). A run without an
    initial state is aligned from its data first (``alignment.ensure_initial``)."""
    wall0 = time.perf_counter()
    ds, _ = ensure_initial(ds, cfg.sources.imu)
    initial = require_initial(ds)
    base_noise = noise = process_noise(ds, cfg)
    gravity = ds.gravity_G
    matcher = Matcher.for_run(ds, cfg) if use_mlla and ds.map_landmarks is not None and len(ds.map_landmarks) else None
    state = initial_state(initial, cfg.ekf.vo_scale_sigma, np.radians(cfg.ekf.vo_heading_sigma_deg))
    rec: list[Snapshot] = []  # the recorded estimates, in time order
    fix_log: list[FixRecord] = []
    match_rows: list[MatchRow] = []
    ecfg, src = cfg.ekf, cfg.sources
    external = FixJudge(src.external)
    state_sources = run_sources(ds, cfg)
    judges = {s.name: FixJudge(s.cfg, s.terms) for s in state_sources}
    # Frames that only record the estimate wait for the next propagation, which records
    # them from its own pass (propagate's record_at) instead of stopping at each.
    pending: list[float] = []

    def advance(state: EkfState, t_end: float) -> EkfState:
        ts, f, w, idx = imu_segment_through(ds.imu, np.array([state.t_s, *pending, t_end]))
        state, shots = propagate(state, ts, f, w, noise, gravity, idx[1 : 1 + len(pending)])
        rec.extend(shots)
        pending.clear()
        return state

    t_min, t_max = initial.state.t_s, float(ds.imu.t_s[-1])
    gaps = imu_gaps(ds.imu, src.imu)
    events = event_stream(ds, cfg, matcher is not None, ecfg.use_vo, t_min, t_max, gaps, state_sources)
    if not ds.frames:
        records = [Event(t, Kind.FRAME) for t in _record_times(events, t_min, t_max, ecfg.record_interval_s)]
        events = sorted(events + records, key=lambda e: (e.t_s, e.kind))
    for ev in events:
        t, kind, payload = ev.t_s, ev.kind, ev.payload
        if kind == Kind.FRAME and t > state.t_s and not ev.match:
            pending.append(t)
            continue
        if t > state.t_s:
            state = advance(state, t)
        if kind == Kind.VO_END:
            vo = payload_as(payload, VoMeasurement)
            if abs(vo.t0_s - state.t_clone_s) < 1e-6:
                state, _ = update_vo(state, vo, ecfg.vo_gate_probability, ecfg.vo_sigma_scale)
        elif kind == Kind.VO_START:
            state = clone_pose(state)
        elif kind == Kind.GAP_START:
            a, g = gap_densities(base_noise.accel, base_noise.gyro, payload_as(payload, float) - t, src.imu)
            noise = replace(base_noise, accel=a, gyro=g)
        elif kind == Kind.GAP_END:
            noise = base_noise
        elif kind == Kind.FIX:
            state = _external_update(state, payload_as(payload, PositionFix), src.external, external, fix_log)
        elif kind == Kind.STATE:
            sample = payload_as(payload, StateSample)
            obs = sample.observe(state.R_BtoG, state.p_BinG, state.v_BinG)
            state, _ = _judged_update(state, t, *state_observation_model(state, obs), judges[sample.source.name])
        elif kind == Kind.FRAME:
            if ev.match:
                state = _mlla_update(state, payload_as(payload, Frame), matcher, cfg, fix_log, match_rows)
            rec.append(Snapshot.of(state))
    if pending:
        state = advance(state, pending.pop())
        rec.append(Snapshot.of(state))
    runtime = time.perf_counter() - wall0
    traj = Trajectory(
        t_s=_column(rec, "t_s"), p_BinG_m=_column(rec, "p_BinG"), q_BtoG=matrix_to_quat(_column(rec, "R_BtoG")),
        v_BinG_mps=_column(rec, "v_BinG"),
    )
    return EstimatorResult(
        trajectory=traj, cov_pos=_column(rec, "cov_pos"), cov_att=_column(rec, "cov_att"),
        bias_gyro=_column(rec, "bias_gyro"), bias_accel=_column(rec, "bias_accel"), fixes=fix_log, runtime_s=runtime,
        match_rows=match_rows, health=sources_health(external, judges),
    )


def _judged_update(
    state: EkfState, t_s: float, r: np.ndarray, H: np.ndarray, R: np.ndarray, judge: FixJudge
) -> tuple[EkfState, Verdict]:
    """One measurement at ``t_s`` through its source: gated on the innovation; on
    re-acquisition the core covariance is inflated until it sits at the median of its
    chi-square."""
    verdict = judge.judge(t_s, r, R, H @ state.P @ H.T + R)
    if verdict.reacquire:
        state = inflate_core(state, inflation_to_admit(state, r, H, R, dof=len(r)))
    if verdict.accepted:
        state = kalman_update(state, r, H, R)
    return state, verdict


def _external_update(
    state: EkfState, fix: PositionFix, cfg: ExternalSourceConfig, judge: FixJudge, fix_log: list[FixRecord]
) -> EkfState:
    """One external fix, its covariance as its source states it (``_judged_update``)."""
    fix = replace(fix, cov_m2=stated_covariance(fix.cov_m2, cfg))
    state, verdict = _judged_update(state, fix.t_s, *position_fix_model(state, fix), judge)
    fix_log.append(FixRecord(fix.t_s, "external", -1, -1, verdict.accepted, verdict.nis))
    return state


def _column(shots: list[Snapshot], name: str) -> np.ndarray:
    """One field of the recorded snapshots as an array, rows in time order."""
    return np.array([getattr(sh, name) for sh in shots])


def _prune_landmarks(state: EkfState, ecfg) -> EkfState:
    """Marginalise landmarks unseen for the window, then the longest unseen beyond the cap."""
    seen = state.landmark_seen_s
    keep = state.t_s - seen <= ecfg.landmark_window_s
    if keep.sum() > ecfg.max_landmarks:
        keep &= seen >= np.sort(seen[keep])[-ecfg.max_landmarks]
    return keep_landmarks(state, keep, retire=True)


def _mlla_update(state, frame, matcher, cfg: Config, fix_log, match_rows) -> EkfState:
    """Match the frame with the filter's own estimate and covariance, then update."""
    res = matcher.match_frame(
        frame, state.R_BtoG, state.p_BinG, state.P[POS, POS], P_att=state.P[TH, TH], P_att_pos=state.P[TH, POS]
    )
    match_rows.extend(res.rows())
    matched = res.matched
    ecfg, mlla, pnp = cfg.ekf, cfg.sources.mlla, cfg.sources.pnp
    measurements = stated_measurements(res.measurements, mlla)
    if ecfg.map_error_states:
        state, outs = update_landmark_measurements(state, measurements, mlla.gate_probability)
        state = _prune_landmarks(state, ecfg)
    elif ecfg.use_pose_fixes and res.pose_fix is not None:
        pf = res.pose_fix
        state, out = update_pose_fix(state, pf.R_BtoG, pf.p_BinG_m, pf.cov, pnp.gate_probability)
        outs = [out] * len(matched)  # one pose update carries all of the frame's matches
    else:
        state, outs = update_position_fixes(state, position_fixes(measurements), mlla.gate_probability)
    fix_log.extend(
        FixRecord(frame.t_s, "mlla", o.landmark_id, o.detection.true_id, out.accepted, out.nis)
        for o, out in zip(matched, outs)
    )
    return state
