"""The EKF over a run: events in time order, IMU propagation between them, updates at them.

Events at one time are handled in a fixed order: visual odometry (which closes the
interval ending at its t1), cloning for the next interval, external fixes, then the
frame's MLLA matches; the estimate is recorded after the frame. Frames are matched at most
``ekf.mlla_rate_hz`` times a second; a frame that is only recorded does not stop the
propagation: the next propagation records it from its own pass.
"""

from __future__ import annotations

import time

import numpy as np

from mlla_graph.config import Config
from mlla_graph.data.dataset import Dataset
from mlla_graph.estimators.base import EstimatorResult, FixRecord
from mlla_graph.estimators.ekf.propagation import ProcessNoise, Snapshot, imu_segment_through, propagate
from mlla_graph.estimators.ekf.state import P as IP
from mlla_graph.estimators.ekf.state import TH, EkfState, clone_pose, initial_state, keep_landmarks
from mlla_graph.estimators.ekf.updates import update_landmark_fixes, update_pose_fix, update_position_fixes, update_vo
from mlla_graph.geometry import matrix_to_quat
from mlla_graph.mlla.matcher import Matcher
from mlla_graph.types import MatchRow, Trajectory

_VO, _CLONE, _FIX, _FRAME = range(4)


def process_noise(ds: Dataset, cfg: Config) -> ProcessNoise:
    c, k = ds.imu_calibration, cfg.ekf.imu_noise_scale
    return ProcessNoise(
        gyro=k * c.gyro_noise_density, accel=k * c.accel_noise_density,
        gyro_bias_rw=k * c.gyro_bias_random_walk, accel_bias_rw=k * c.accel_bias_random_walk,
        landmark_rw=cfg.ekf.landmark_random_walk,
    )


def _events(ds: Dataset, cfg: Config, use_mlla: bool) -> list[tuple[float, int, object]]:
    t_min, t_max = ds.initial.state.t_s, float(ds.imu.t_s[-1])
    ev: list[tuple[float, int, object]] = []
    if cfg.ekf.use_vo and ds.vo:
        for m in ds.vo:
            ev.append((m.t0_s, _CLONE, None))
            ev.append((m.t1_s, _VO, m))
    for fix in ds.fixes or []:
        ev.append((fix.t_s, _FIX, fix))
    for frame in ds.frames or []:
        ev.append((frame.t_s, _FRAME, frame if use_mlla else None))
    if not ds.frames:
        # Without frames, record at the measurement times (or at 5 Hz for IMU only runs).
        times = sorted({e[0] for e in ev}) or list(np.arange(t_min, t_max, 0.2))
        ev.extend((t, _FRAME, None) for t in times)
    return sorted((e for e in ev if t_min - 1e-9 <= e[0] <= t_max + 1e-9), key=lambda e: (e[0], e[1]))


def run_ekf(ds: Dataset, cfg: Config, use_mlla: bool = True) -> EstimatorResult:
    """Run the filter over a dataset. ``use_mlla`` switches the MLLA matches off (the
    VINS baseline: IMU + visual odometry, plus any external fixes)."""
    wall0 = time.perf_counter()
    noise = process_noise(ds, cfg)
    gravity = ds.gravity_G
    matcher = Matcher(ds.map_landmarks, cfg, camera=ds.camera, stereo=ds.stereo) if use_mlla and ds.map_landmarks is not None and len(ds.map_landmarks) else None
    state = initial_state(ds.initial, cfg.ekf.vo_scale_sigma, np.radians(cfg.ekf.vo_heading_sigma_deg))
    rec: list[Snapshot] = []  # the recorded estimates, in time order
    fix_log: list[FixRecord] = []
    match_rows: list[MatchRow] = []
    ecfg = cfg.ekf
    # A frame is matched when at least 1 / mlla_rate_hz has passed since the last one
    # (a microsecond of slack for frame times on a float grid).
    min_gap_s = 0.0 if ecfg.mlla_rate_hz is None else 1.0 / ecfg.mlla_rate_hz - 1e-6
    t_matched = -np.inf
    # Frames that only record the estimate wait for the next propagation, which records
    # them from its own pass (propagate's record_at) instead of stopping at each.
    pending: list[float] = []

    def advance(state: EkfState, t_end: float) -> EkfState:
        ts, f, w, idx = imu_segment_through(ds.imu, np.array([state.t_s, *pending, t_end]))
        state, shots = propagate(state, ts, f, w, noise, gravity, idx[1 : 1 + len(pending)])
        rec.extend(shots)
        pending.clear()
        return state

    for t, kind, payload in _events(ds, cfg, use_mlla):
        match = kind == _FRAME and payload is not None and matcher is not None and t - t_matched >= min_gap_s
        if kind == _FRAME and t > state.t_s and not match:
            pending.append(t)
            continue
        if t > state.t_s:
            state = advance(state, t)
        if kind == _VO:
            if abs(payload.t0_s - state.t_clone_s) < 1e-6:
                state, _ = update_vo(state, payload, ecfg.vo_gate_probability, ecfg.vo_sigma_scale)
        elif kind == _CLONE:
            state = clone_pose(state)
        elif kind == _FIX:
            state, (out,) = update_position_fixes(state, [payload], ecfg.fix_gate_probability)
            fix_log.append(FixRecord(t, "external", -1, -1, out.accepted, out.nis))
        elif kind == _FRAME:
            if match:
                state = _mlla_update(state, payload, matcher, ecfg, fix_log, match_rows)
                t_matched = t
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
        match_rows=match_rows,
    )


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


def _mlla_update(state, frame, matcher, ecfg, fix_log, match_rows) -> EkfState:
    """Match the frame with the filter's own estimate and covariance, then update."""
    res = matcher.match_frame(
        frame, state.R_BtoG, state.p_BinG, state.P[IP, IP], P_att=state.P[TH, TH], P_att_pos=state.P[TH, IP]
    )
    match_rows.extend(res.rows())
    matched = res.matched
    if ecfg.map_error_states:
        state, outs = update_landmark_fixes(
            state, [o.fix for o in matched], matcher.cov_map, ecfg.fix_gate_probability, ecfg.fix_sigma_scale
        )
        state = _prune_landmarks(state, ecfg)
    elif ecfg.use_pose_fixes and res.pose_fix is not None:
        pf = res.pose_fix
        state, out = update_pose_fix(state, pf.R_BtoG, pf.p_BinG_m, pf.cov, ecfg.pose_gate_probability)
        outs = [out] * len(matched)  # one pose update carries all of the frame's matches
    else:
        state, outs = update_position_fixes(state, [o.fix for o in matched], ecfg.fix_gate_probability)
    fix_log.extend(
        FixRecord(frame.t_s, "mlla", o.landmark_id, o.detection.true_id, out.accepted, out.nis)
        for o, out in zip(matched, outs)
    )
    return state
