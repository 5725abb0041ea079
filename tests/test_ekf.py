"""Error-state EKF: Jacobians, noise-free tracking, gating, the paper scenario with and
without MLLA, robustness to false detections, and the CLI."""

from __future__ import annotations

import csv
import json
from collections import Counter
from dataclasses import replace

import numpy as np
import pytest

from mlla_graph.config import Config
from mlla_graph.data.dataset import write_dataset
from mlla_graph.estimators.ekf import run_ekf
from mlla_graph.estimators.ekf.state import DIM, EkfState, add_landmarks, keep_landmarks
from mlla_graph.estimators.ekf.updates import (
    landmark_measurement_model,
    position_fix_model,
    update_landmark_measurements,
    update_position_fixes,
    vo_model,
)
from mlla_graph.eval.metrics import position_errors, result_metrics
from mlla_graph.eval.montecarlo import ESTIMATORS
from mlla_graph.geometry import exp_so3, matrix_to_quat
from mlla_graph.mlla import RejectReason
from mlla_graph.mlla.measurement import LandmarkMeasurement
from mlla_graph.sim.scenario import simulate
from mlla_graph.types import PositionFix, VoMeasurement
from tests.test_cli import mlla

DURATION_S = 244.0


def _state(rng) -> EkfState:
    return EkfState(
        t_s=1.0, R_BtoG=exp_so3(rng.normal(size=3) * 0.5), p_BinG=rng.normal(size=3) * 10, v_BinG=rng.normal(size=3),
        bias_gyro=np.zeros(3), bias_accel=np.zeros(3), t_clone_s=0.0, R_clone_BtoG=exp_so3(rng.normal(size=3) * 0.5),
        p_clone_BinG=rng.normal(size=3) * 10, P=np.eye(DIM) * 1e-2, vo_scale=0.07, vo_heading_rad=0.075,
    )


def _perturbed(s: EkfState, dx: np.ndarray) -> EkfState:
    return replace(
        s, R_BtoG=exp_so3(dx[0:3]) @ s.R_BtoG, p_BinG=s.p_BinG + dx[3:6], R_clone_BtoG=exp_so3(dx[15:18]) @ s.R_clone_BtoG,
        p_clone_BinG=s.p_clone_BinG + dx[18:21], vo_scale=s.vo_scale + dx[21], vo_heading_rad=s.vo_heading_rad + dx[22],
        landmark_pos=s.landmark_pos + dx[DIM:].reshape(-1, 3),
    )


# Convention: r = z - h(x_hat) ~ H dx for the true state x_hat (+) dx. Moving the estimate
# by d changes the residual by -H d, so H = -dr/dd, checked by central differences.


def test_vo_jacobian_matches_numerical():
    rng = np.random.default_rng(0)
    s = _state(rng)
    R_rel = s.R_clone_BtoG.T @ s.R_BtoG  # a measurement near the prediction (small residual)
    R_meas = R_rel @ exp_so3(rng.normal(size=3) * 1e-6)
    p_meas = s.R_clone_BtoG.T @ (s.p_BinG - s.p_clone_BinG) + 0.01 * rng.normal(size=3)
    vo = VoMeasurement(0.0, 1.0, matrix_to_quat(R_meas), p_meas, np.eye(6) * 1e-4)
    _, H, _ = vo_model(s, vo)

    def residual(st):
        return vo_model(st, vo)[0]

    num = np.zeros_like(H)
    for k in range(DIM):
        d = np.zeros(DIM)
        d[k] = 1e-6
        num[:, k] = (residual(_perturbed(s, -d)) - residual(_perturbed(s, d))) / 2e-6
    np.testing.assert_allclose(H, num, atol=1e-6)
    assert np.abs(H[3:6, 21:23]).max() > 1.0  # the VO calibration enters through the ~10 m step


def test_landmark_fix_jacobian_matches_numerical():
    rng = np.random.default_rng(1)
    s = add_landmarks(_state(rng), [7], np.array([[30.0, -4.0, 1.0]]), np.eye(3) * 0.25)
    cov_map = np.eye(3) * 0.25
    fix = LandmarkMeasurement(1.0, 7, rng.normal(size=3), cov_map, np.array([25.0, 3.0, -0.5]), np.eye(3) * 0.3 - cov_map, s.R_BtoG)
    _, H, _ = landmark_measurement_model(s, fix, 0)
    n = len(s.P)
    num = np.zeros_like(H)
    for k in range(n):
        d = np.zeros(n)
        d[k] = 1e-6
        num[:, k] = (landmark_measurement_model(_perturbed(s, -d), fix, 0)[0]
                     - landmark_measurement_model(_perturbed(s, d), fix, 0)[0]) / 2e-6
    np.testing.assert_allclose(H, num, atol=1e-6)
    assert np.abs(H[:, 0:3]).max() > 1.0  # the attitude enters through the 25 m lever


def test_position_fix_model_with_lever_arm():
    """A fix made with the estimated attitude from a landmark seen by the true state:
    r = p_fix - p_hat ~ H dx, the attitude error entering through the lever arm."""
    rng = np.random.default_rng(4)
    s = _state(rng)
    dx = np.zeros(DIM)
    dx[0:6] = rng.normal(size=6) * 1e-4
    true = _perturbed(s, dx)
    w_B = np.array([40.0, -5.0, 0.3])
    p_map = true.p_BinG + true.R_BtoG @ w_B
    fix = PositionFix(1.0, p_map - s.R_BtoG @ w_B, np.eye(3) * 0.3, "mlla", 3, p_LinB_m=w_B)
    r, H, _ = position_fix_model(s, fix)
    np.testing.assert_allclose(r, H @ dx, atol=1e-5)  # second order: |lever| |dtheta|^2
    assert np.linalg.norm(H[:, 0:3] @ dx[0:3]) > 1e-3  # the lever term matters here


def test_vo_residual_sign_convention():
    """r = H dx: a state error dx that the true state would have produces r ~ H dx."""
    rng = np.random.default_rng(2)
    s = _state(rng)
    dx = np.zeros(DIM)
    dx[0:6] = rng.normal(size=6) * 1e-3
    true = _perturbed(s, dx)
    R_rel = true.R_clone_BtoG.T @ true.R_BtoG
    c, sn = np.cos(true.vo_heading_rad), np.sin(true.vo_heading_rad)
    A = (1.0 + true.vo_scale) * np.array([[c, -sn, 0.0], [sn, c, 0.0], [0.0, 0.0, 1.0]])
    p_rel = A @ true.R_clone_BtoG.T @ (true.p_BinG - true.p_clone_BinG)
    vo = VoMeasurement(0.0, 1.0, matrix_to_quat(R_rel), p_rel, np.eye(6) * 1e-4)
    r, H, _ = vo_model(s, vo)
    np.testing.assert_allclose(r, H @ dx, atol=1e-7)
    dx[:] = 0.0
    dx[21:23] = [1e-5, -2e-5]  # a calibration error alone
    true = _perturbed(s, dx)
    c, sn = np.cos(true.vo_heading_rad), np.sin(true.vo_heading_rad)
    A = (1.0 + true.vo_scale) * np.array([[c, -sn, 0.0], [sn, c, 0.0], [0.0, 0.0, 1.0]])
    R_rel = true.R_clone_BtoG.T @ true.R_BtoG
    vo = VoMeasurement(0.0, 1.0, matrix_to_quat(R_rel), A @ true.R_clone_BtoG.T @ (true.p_BinG - true.p_clone_BinG), np.eye(6) * 1e-4)
    r, H, _ = vo_model(s, vo)
    np.testing.assert_allclose(r, H @ dx, atol=1e-8)


def test_gate_rejects_a_20m_fix_and_keeps_a_good_one():
    rng = np.random.default_rng(3)
    s = _state(rng)
    good = PositionFix(1.0, s.p_BinG + 0.05, np.eye(3) * 0.01)
    bad = PositionFix(1.0, s.p_BinG + np.array([20.0, 0, 0]), np.eye(3) * 0.01)
    s2, outs = update_position_fixes(s, [good, bad], 0.99)
    assert [o.accepted for o in outs] == [True, False]
    assert outs[1].nis > 1000
    assert np.linalg.norm(s2.p_BinG - s.p_BinG) < 0.1


def test_noise_free_filter_stays_on_the_truth(noise_free):
    """Exact IMU and VO, exact external fixes every second: within 1 cm over the traverse."""
    gt = noise_free.groundtruth
    sel = np.flatnonzero(np.isclose(np.mod(gt.t_s, 1.0), 0.0))[1:]
    fixes = [PositionFix(float(gt.t_s[i]), gt.p_BinG_m[i].copy(), np.eye(3) * 1e-4) for i in sel]
    ds = replace(noise_free, fixes=fixes)
    res = run_ekf(ds, Config(), use_mlla=False)
    err = np.linalg.norm(position_errors(res, gt), axis=1)
    assert err.max() < 0.01
    # Without frames: recorded at the measurements and every ekf.record_interval_s (0.2 s).
    t = res.trajectory.t_s
    assert set(np.round([f.t_s for f in fixes], 6)) <= set(np.round(t, 6))
    assert np.diff(t).max() <= 0.2 + 1e-9 and len(t) == int(np.floor((t[-1] - t[0]) / 0.2 + 1e-9)) + 1


@pytest.fixture(scope="module")
def paper_results(paper):
    ds = paper.dataset
    out = {}
    runs = (("vins", ESTIMATORS["ekf-nocal"]), (False, ESTIMATORS["ekf"]), (True, ESTIMATORS["ekf+mlla"]))
    for key, run in runs:
        res = run(ds, Config())
        out[key] = (res, result_metrics(res, ds.groundtruth, ds.groundtruth_nav, DURATION_S))
    return out


def test_paper_scenario_mlla_removes_the_drift(paper_results):
    vins = paper_results["vins"][1]
    calibrated = paper_results[False][1]
    fused = paper_results[True][1]
    assert vins["rmse_pos_m"] > 8.0  # the paper's VINS filter (no VO calibration) drifts (paper: 12.01 m)
    # The VO calibration states take much of the drift out with the IMU alone; not all.
    assert 0.5 < calibrated["rmse_pos_m"] < 0.5 * vins["rmse_pos_m"]
    assert fused["rmse_pos_m"] < 1.0  # paper: 0.41 m
    assert fused["rmse_pos_m"] < 0.1 * calibrated["rmse_pos_m"]
    assert fused["rmse_pos_m"] < 0.02 * vins["rmse_pos_m"]
    assert fused["n_fixes_accepted"] > 2_000  # ~14 per matched frame, frames at 1 Hz
    assert fused["n_false_fixes_accepted"] < 0.02 * fused["n_fixes_accepted"]


def test_paper_scenario_biases_converge(paper, paper_results):
    res, m = paper_results[True]
    # Initial bias sigmas are the repeatabilities, 1 deg/h and 1 mg per axis; seed 0 starts
    # 1.70 deg/h and 0.83 mg off (norms). The accelerometer bias converges to ~0.02 mg; the
    # gyro's less (20 seeds, rms per axis: 1.05 / 0.85 / 0.87 -> 0.40 / 0.29 / 0.66 deg/h).
    nav = paper.dataset.groundtruth_nav
    bg0 = np.degrees(np.linalg.norm(nav[0, 4:7])) * 3600
    ba0 = np.linalg.norm(nav[0, 7:10]) / 9.80665e-3
    assert m["final_bias_accel_err_mg"] < 0.1 * ba0
    assert m["final_bias_gyro_err_dph"] < 0.7 * bg0


def test_paper_scenario_covariance_is_reported(paper_results):
    res, m = paper_results[True]
    assert res.cov_pos.shape == (len(res.trajectory), 3, 3)
    assert np.all(np.linalg.eigvalsh(res.cov_pos) > 0)
    assert 0.5 < m["nees_pos_mean"] < 6.0  # seed 0: ~2.2; the 100-seed check is `mlla montecarlo` (RESULTS.md)


def test_false_detections_do_not_make_it_diverge(paper_results):
    """~20 % of the detections false (commission): RMSE stays below twice the clean value."""
    cfg = Config.model_validate({"detector": {"commission_rate": 28.0}})
    ds = simulate(cfg, 0).dataset
    n_false = sum(d.true_id == -1 for f in ds.frames for d in f.detections)
    n_all = sum(len(f.detections) for f in ds.frames)
    assert 0.17 < n_false / n_all < 0.23
    res = run_ekf(ds, cfg, use_mlla=True)
    m = result_metrics(res, ds.groundtruth, ds.groundtruth_nav, DURATION_S)
    assert m["rmse_pos_m"] < 2.0 * paper_results[True][1]["rmse_pos_m"]
    print(f"\naccepted {m['n_fixes_accepted']}, false {m['n_false_fixes_accepted']}")
    # The false detections are refused: the accepted fixes are no more often false than on clean frames.
    assert m["n_false_fixes_accepted"] < 0.02 * m["n_fixes_accepted"]


def test_cli_ekf_writes_the_outputs(paper, tmp_path):
    run = write_dataset(replace(paper.dataset, frames=paper.dataset.frames[:200]), tmp_path / "run")
    res = mlla("ekf", str(run), "--out", str(tmp_path / "out"), "--mlla", "off")
    assert res.returncode == 0, res.stderr
    metrics = json.loads((tmp_path / "out" / "metrics.json").read_text())
    for key in ("rmse_pos_m", "rmse_ori_deg", "max_pos_err_m", "final_pos_err_m", "path_length_m", "n_fixes_accepted",
                "n_fixes_rejected", "n_false_fixes_accepted", "nees_pos_mean", "runtime_s", "realtime_factor"):
        assert key in metrics
    # The library's run on the same data (its estimates at the 200 frames' times), and no fix offered without MLLA.
    cut = replace(paper.dataset, frames=paper.dataset.frames[:200])
    own = result_metrics(run_ekf(cut, Config(), use_mlla=False), cut.groundtruth, cut.groundtruth_nav, DURATION_S)
    assert metrics["rmse_pos_m"] == pytest.approx(own["rmse_pos_m"], rel=1e-6)
    assert metrics["n_fixes_accepted"] == metrics["n_fixes_rejected"] == 0
    traj = np.loadtxt(tmp_path / "out" / "trajectory.tum")
    assert traj.shape == (200, 8)
    cov = np.loadtxt(tmp_path / "out" / "covariance.csv", delimiter=",", skiprows=1)
    assert cov.shape == (200, 13)


def test_cli_ekf_writes_the_match_log(paper, tmp_path):
    """With MLLA, matches.csv holds every detection of each matched frame (1 Hz) with its
    outcome; its counts are metrics.json's matcher counts. Without MLLA there is none."""
    frames = paper.dataset.frames[:100]
    run = write_dataset(replace(paper.dataset, frames=frames), tmp_path / "run")
    res = mlla("ekf", str(run), "--out", str(tmp_path / "out"))
    assert res.returncode == 0, res.stderr
    with open(tmp_path / "out" / "matches.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    by_t = {round(f.t_s, 6): len(f.detections) for f in frames}
    t_matched = sorted({round(float(r["t_s"]), 6) for r in rows})
    assert 15 <= len(t_matched) <= 21 and np.all(np.diff(t_matched) >= 1.0 - 1e-6)
    assert len(rows) == sum(by_t[t] for t in t_matched)
    outcomes = Counter(r["outcome"] for r in rows)
    assert outcomes == json.loads((tmp_path / "out" / "metrics.json").read_text())["matcher"]
    assert set(outcomes) <= {"matched"} | {r.value for r in RejectReason} and outcomes["matched"] > 100
    matched = [r for r in rows if r["outcome"] == "matched"]
    assert all(int(r["landmark_id"]) >= 0 and float(r["likelihood_ratio"]) >= 3.0 for r in matched)
    assert sum(r["landmark_id"] == r["true_id"] for r in matched) >= 0.95 * len(matched)
    assert all(r["landmark_id"] == "-1" for r in rows if r["outcome"] != "matched")
    off = mlla("ekf", str(run), "--out", str(tmp_path / "off"), "--mlla", "off")
    assert off.returncode == 0 and not (tmp_path / "off" / "matches.csv").exists()


def test_fixes_on_a_retired_landmark_are_refused():
    """A marginalised landmark's map error is already in the state: a later fix on it is
    refused (added again with the prior it would count twice); others still update."""
    rng = np.random.default_rng(5)
    cov_map = np.eye(3) * 0.25
    s = _state(rng)
    w_B = np.array([20.0, 1.0, -0.5])
    seen = s.p_BinG + s.R_BtoG @ w_B  # where both landmarks appear from the estimate
    s = add_landmarks(s, [7, 8], np.array([seen, seen + 0.05]), cov_map)
    s = keep_landmarks(s, np.array([False, True]), retire=True)
    assert s.landmark_ids == (8,) and s.retired_ids == frozenset({7})

    def fix(lid, x_map):
        return LandmarkMeasurement(1.0, lid, x_map, cov_map, w_B, np.eye(3) * 0.3 - cov_map, s.R_BtoG)

    new, outs = update_landmark_measurements(s, [fix(7, seen), fix(8, seen + 0.05)], 0.99)
    assert [o.accepted for o in outs] == [False, True]
    assert np.isnan(outs[0].nis)
    assert new.landmark_ids == (8,)
    assert np.trace(new.P[3:6, 3:6]) < np.trace(s.P[3:6, 3:6])
    only_retired, outs = update_landmark_measurements(s, [fix(7, seen)], 0.99)
    assert not outs[0].accepted and only_retired.landmark_ids == (8,)
    np.testing.assert_array_equal(only_retired.P, s.P)


def test_mlla_rate_limits_the_matched_frames(paper, paper_results):
    """Default sources.mlla.rate_hz = 1: one 5 Hz frame in five is matched, a second apart."""
    res, _ = paper_results[True]
    t = np.unique([f.t_s for f in res.fixes if f.source == "mlla"])
    assert np.all(np.diff(t) >= 1.0 - 1e-6)
    assert 200 < len(t) <= 245
    assert len(paper.dataset.frames) > 4 * len(t)
    assert len(res.trajectory) == len(paper.dataset.frames)  # every frame still recorded


def test_recorded_frames_equal_stopping_at_each_frame(paper):
    """Frames that only record are read off the next propagation's pass; forcing the
    filter to stop at every frame (a no-information external fix there) records the same
    estimates and covariances."""
    ds = replace(paper.dataset, frames=paper.dataset.frames[:203])  # ends between VO keyframes
    lazy = run_ekf(ds, Config(), use_mlla=False)
    stops = [PositionFix(f.t_s, np.zeros(3), np.eye(3) * 1e12) for f in ds.frames]
    forced = run_ekf(replace(ds, fixes=stops), Config(sources={"external": {"gate_probability": 0.999999}}), use_mlla=False)
    assert len(lazy.trajectory) == len(forced.trajectory) == len(ds.frames)
    np.testing.assert_array_equal(lazy.trajectory.t_s, [f.t_s for f in ds.frames])
    # Q of a longer segment leaves out a few second-order couplings: ~1e-5 m.
    np.testing.assert_allclose(lazy.trajectory.p_BinG_m, forced.trajectory.p_BinG_m, atol=1e-4)
    for a, b in ((lazy.cov_pos, forced.cov_pos), (lazy.cov_att, forced.cov_att)):
        trace = np.einsum("nii->n", b)[:, None, None]
        assert np.all(np.abs(a - b) <= 1e-3 * trace)


@pytest.mark.parametrize("rho", [0.0, 0.8])
def test_shared_box_noise_sits_in_the_landmark_prior(rho):
    """N sightings of a new landmark at once, each with noise C of which rho C is shared by
    the landmark's sightings (LandmarkMeasurement.cov_shared_G_m2), update the rover exactly
    as one position fix of covariance Sigma_map + rho C + (1 - rho) C / N: the shared part
    does not average down (rho = 0: the independent sightings' Sigma_map + C / N)."""
    rng = np.random.default_rng(8)
    s = _state(rng)
    cov_map, C, n = np.diag([0.2, 0.3, 0.1]), np.array([[0.5, 0.1, 0.0], [0.1, 0.4, 0.05], [0.0, 0.05, 0.6]]), 10
    w_B = np.array([18.0, -2.0, -0.7])
    x_map = s.p_BinG + s.R_BtoG @ w_B + np.array([0.3, -0.2, 0.1])
    shared = None if rho == 0 else rho * C
    ms = [LandmarkMeasurement(1.0, 7, x_map, cov_map, w_B, C, s.R_BtoG, shared) for _ in range(n)]
    new, outs = update_landmark_measurements(s, ms, None)
    assert all(o.accepted for o in outs)
    fix = PositionFix(t_s=1.0, p_BinG_m=x_map - s.R_BtoG @ w_B, cov_m2=cov_map + rho * C + (1 - rho) * C / n,
                      source="mlla", landmark_id=7, p_LinB_m=w_B)
    one, _ = update_position_fixes(s, [fix], None)
    np.testing.assert_allclose(new.P[:DIM, :DIM], one.P, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(new.p_BinG, one.p_BinG, rtol=0, atol=1e-9)
