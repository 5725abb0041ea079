"""The factor-graph estimator end to end on the paper scenario (seed 0): noise-free
recovery, online/batch agreement, the Huber kernel against a 20 m false fix, MLLA in both
forms against the graph alone, keyframes by distance, the landmark prior that holds a
shared box noise, and the clear errors.

One simulation serves the whole module (about 8 s); the MLLA runs take about 7 s each.
"""

from __future__ import annotations

from dataclasses import replace

import gtsam
import numpy as np
import pytest

from mlla_graph import MllaError
from mlla_graph.config import Config, ConfigError, config_from_dict
from mlla_graph.estimators.graph import run_batch, run_online, smooth
from mlla_graph.estimators.graph import keys
from mlla_graph.estimators.graph.keys import C, L
from mlla_graph.estimators.graph.online import Isam2Solver, online_pass, online_result, relinearize_thresholds
from mlla_graph.eval.metrics import compute_metrics, position_errors, truth_at
from mlla_graph.types import PositionFix


def _cfg(sources: dict | None = None, **graph) -> Config:
    return config_from_dict({"graph": graph, "sources": sources or {}})


@pytest.fixture(scope="module")
def with_fixes(paper):
    """The noisy paper run without camera frames, with GNSS-like external fixes every 2 s
    (sigma 0.3 m per axis, seeded)."""
    ds = paper.dataset
    gt = ds.groundtruth
    rng = np.random.default_rng(42)
    sel = np.flatnonzero(np.isclose(np.mod(gt.t_s, 2.0), 0.0))[1:]
    fixes = [
        PositionFix(t_s=float(gt.t_s[i]), p_BinG_m=gt.p_BinG_m[i] + 0.3 * rng.standard_normal(3), cov_m2=0.09 * np.eye(3))
        for i in sel
    ]
    return replace(ds, frames=None, fixes=fixes)


def _inject(ds, t_s: float, offset_m: np.ndarray):
    fixes = list(ds.fixes)
    i = int(np.argmin([abs(f.t_s - t_s) for f in fixes]))
    fixes[i] = replace(fixes[i], p_BinG_m=fixes[i].p_BinG_m + offset_m)
    return replace(ds, fixes=fixes)


# --- noise-free recovery ------------------------------------------------------------------


@pytest.mark.parametrize("runner", [run_online, run_batch])
def test_noise_free_data_recover_the_truth(noise_free, runner):
    """Acceptance: exact IMU + VO from the true start: every keyframe within 1 cm of the truth
    (measured: 4.9 and 4.0 mm, online and batch, over the 244 s, with the VO calibration
    variable and the VO at its stated sigmas)."""
    r = runner(noise_free, _cfg(), "off")
    err = np.linalg.norm(position_errors(r, noise_free.groundtruth), axis=1)
    assert len(r.trajectory) == 245
    assert err.max() < 0.01
    print(f"\nnoise-free max error {err.max() * 1e3:.2f} mm")
    assert err.max() < 6e-3  # the real margin
    m = compute_metrics(r, noise_free.groundtruth, noise_free.groundtruth_nav)
    assert m.rmse_ori_deg < 1e-3


def test_imu_only_noise_free_dead_reckoning(noise_free):
    """Without VO the graph dead-reckons the exact IMU: 2.4 cm after 244 s (GTSAM's 1 s
    preintegration windows; per-sample chaining would give the strapdown's 5 mm)."""
    r = run_online(replace(noise_free, vo=None), _cfg(), "off")
    err = np.linalg.norm(position_errors(r, noise_free.groundtruth), axis=1)
    assert err.max() < 0.05


def test_initial_priors_hold_the_initial_sigmas_in_G(noise_free):
    """The attitude sigma about G axes goes into Pose3's body tangent and comes back out:
    at keyframe 0 (priors only) the reported covariances are the initial ones."""
    fp, _ = online_pass(replace(noise_free, vo=None, imu=noise_free.imu), _cfg(), "off")
    r = online_result(fp)
    s = noise_free.initial
    np.testing.assert_allclose(r.cov_att[0], np.diag(s.sigma_att_rad**2), rtol=1e-6, atol=1e-14)
    np.testing.assert_allclose(r.cov_pos[0], np.diag(s.sigma_pos_m**2), rtol=1e-6, atol=1e-12)
    np.testing.assert_allclose(fp.records[0].cov_xv[6:, 6:], np.diag(s.sigma_vel_mps**2), rtol=1e-6, atol=1e-14)
    assert abs(s.sigma_att_rad[2] - s.sigma_att_rad[0]) > 1e-3  # anisotropic: the frame matters
    assert np.abs(np.diff(r.trajectory.t_s) - 1.0).max() < 1e-9


# --- online and batch -----------------------------------------------------------------------


@pytest.mark.parametrize("mode", ["off", "absolute", "relative"])
def test_online_and_batch_agree_at_the_last_keyframe(with_fixes, mode):
    """Acceptance: at the last keyframe both have all the data; their estimates differ by
    less than either's stated 1 sigma, per axis."""
    b = smooth(with_fixes, _cfg(), mode)
    fp = b.forward
    last = fp.records[-1]
    on_p = last.pose.translation()
    R = last.pose.rotation().matrix()
    on_sig = np.sqrt(np.diag(R @ last.cov_xv[3:6, 3:6] @ R.T))
    ba = b.result
    diff = np.abs(on_p - ba.trajectory.p_BinG_m[-1])
    ba_sig = np.sqrt(np.diag(ba.cov_pos[-1]))
    assert np.all(diff < on_sig) and np.all(diff < ba_sig)
    assert b.iterations >= 1 and b.error_final <= b.error_initial
    # and the smoother is no worse than the causal estimate over the run
    on = run_online(with_fixes, _cfg(), mode)
    rmse = lambda r: np.sqrt(np.mean(np.sum(position_errors(r, with_fixes.groundtruth) ** 2, axis=1)))
    assert rmse(ba) <= rmse(on) * 1.05


def test_vo_calibration_converges_to_the_simulated_vo_biases(paper):
    """The graph alone (IMU + VO) estimates the VO's 7 % scale error and 4.3 deg heading
    bias (the scenario's vo.scale_error, vo.heading_error_deg). Measured: 0.068, 3.96 deg at
    the last keyframe; without the calibration variables no C(k) exists."""
    cfg = Config()
    fp, solver = online_pass(replace(paper.dataset, frames=None), cfg, "off")
    scale, heading = solver.vector(C(len(fp.keyframe_t) - 1))
    assert scale == pytest.approx(cfg.vo.scale_error, abs=0.01)
    assert np.degrees(heading) == pytest.approx(cfg.vo.heading_error_deg, abs=0.6)
    assert solver.vector(C(0))[0] > 0.05  # smoothed back to the start
    nocal = _cfg(vo_scale_sigma=0.0, vo_heading_sigma_deg=0.0)
    _, plain = online_pass(replace(_head(paper.dataset, 10.0), frames=None), nocal, "off")
    assert not plain.isam.calculateEstimate().exists(C(0))


def test_vo_calibration_config_and_relinearisation_thresholds():
    with pytest.raises(ConfigError, match="vo_scale_sigma and vo_heading_sigma_deg"):
        config_from_dict({"graph": {"vo_scale_sigma": 0.1, "vo_heading_sigma_deg": 0.0}}, "test")
    assert not _cfg(use_vo=False).graph.vo_calibrated and Config().graph.vo_calibrated
    # One threshold vector per kind of key (iSAM2 looks every variable's letter up).
    assert relinearize_thresholds(Config().graph).size() == len(keys.__all__)


def _point_updates() -> list[tuple[gtsam.NonlinearFactorGraph, gtsam.Values]]:
    """Three updates on landmark points; the second leaves L(3)'s z unconstrained, which
    Cholesky cannot eliminate and QR can."""
    iso, prec = gtsam.noiseModel.Isotropic.Sigma, gtsam.noiseModel.Diagonal.Precisions
    out = []
    for factors, values in (
        ([gtsam.PriorFactorPoint3(L(1), np.zeros(3), iso(3, 1.0))], {1: np.zeros(3)}),
        ([gtsam.BetweenFactorPoint3(L(1), L(2), np.ones(3), iso(3, 0.2)),
          gtsam.PriorFactorPoint3(L(3), np.zeros(3), prec(np.array([1.0, 1.0, 0.0])))], {2: np.full(3, 0.5), 3: np.full(3, 0.25)}),
        ([gtsam.BetweenFactorPoint3(L(2), L(4), np.ones(3), iso(3, 0.5))], {4: np.full(3, 2.1)}),
    ):
        graph, init = gtsam.NonlinearFactorGraph(), gtsam.Values()
        for f in factors:
            graph.add(f)
        for k, x in values.items():
            init.insert(L(k), x)
        out.append((graph, init))
    return out


def test_isam2_falls_back_to_qr_with_every_factor():
    """An indeterminate update under Cholesky: the solver rebuilds itself with QR from all the
    factors so far (iSAM2's own list, the failed update's included once) and goes on; its
    estimate is that of a QR solver from the start."""
    solver, qr = Isam2Solver(Config().graph), Isam2Solver(_cfg(isam2_factorization="QR").graph)
    for graph, values in _point_updates():
        solver.update(graph, values)
        qr.update(graph, values)
    assert (solver.fallbacks, solver.factorization, qr.fallbacks) == (1, "QR", 0)
    assert solver.isam.getFactorsUnsafe().size() == qr.isam.getFactorsUnsafe().size() == 4
    for k in (1, 2, 4):
        np.testing.assert_allclose(solver.vector(L(k)), qr.vector(L(k)), atol=1e-9)
    np.testing.assert_allclose(solver.vector(L(3))[:2], qr.vector(L(3))[:2], atol=1e-9)


def test_external_fixes_anchor_the_graph(with_fixes, paper):
    """Absolute fixes (sigma 0.3 m every 2 s) bound the drift the graph alone has. Measured:
    1.20 m alone (NEES 3.8; 10.9 m without the VO calibration), 0.15 m with the fixes (NEES 1.5)."""
    alone = compute_metrics(run_online(replace(paper.dataset, frames=None), _cfg(), "off"), paper.dataset.groundtruth)
    fixed = compute_metrics(run_online(with_fixes, _cfg(), "absolute"), with_fixes.groundtruth)
    assert alone.rmse_pos_m > 0.8
    assert fixed.rmse_pos_m < 0.25 and fixed.rmse_pos_m < 0.2 * alone.rmse_pos_m
    assert 0.5 < fixed.nees_pos_mean < 6.0


# --- robustness -----------------------------------------------------------------------------


@pytest.mark.parametrize("mode", ["absolute", "relative"])
def test_a_20m_false_fix_barely_moves_the_estimate(with_fixes, mode):
    """Acceptance: one fix 20 m off (mid traverse) moves no keyframe by 0.5 m with the Huber
    kernel; without it (k huge, i.e. Gaussian) the same fix drags the estimate metres."""
    bad = _inject(with_fixes, 120.0, np.array([16.0, -12.0, 0.0]))  # 20 m
    cfg = _cfg()
    ref = run_online(with_fixes, cfg, mode).trajectory.p_BinG_m
    moved = np.linalg.norm(run_online(bad, cfg, mode).trajectory.p_BinG_m - ref, axis=1).max()
    assert moved < 0.5
    gauss = _cfg({"external": {"kernel": "none", "gate_probability": None, "reacquire_after": 0}})
    ref_g = run_online(with_fixes, gauss, mode).trajectory.p_BinG_m
    moved_g = np.linalg.norm(run_online(bad, gauss, mode).trajectory.p_BinG_m - ref_g, axis=1).max()
    assert moved_g > 2.0 * moved and moved_g > 0.5


def test_fix_batches_and_factor_counts(with_fixes):
    """External fixes enter when they arrive, one absolute factor each in every mode (the
    relative chain is MLLA's); the gate at p = 0.99 refuses about 1 % of good ones."""
    n_fix = len(with_fixes.fixes)
    fp_abs, _ = online_pass(with_fixes, _cfg(), "absolute")
    n_ok = sum(f.accepted for f in fp_abs.fixes)
    assert fp_abs.n_fix_factors == n_ok and n_ok >= 0.97 * n_fix
    fp_rel, _ = online_pass(with_fixes, _cfg(), "relative")
    assert fp_rel.n_fix_factors == n_ok
    assert all(f.source == "external" for f in fp_abs.fixes)
    nis = np.array([f.nis for f in fp_abs.fixes])
    assert np.all(np.isfinite(nis)) and np.median(nis) < 10.0


def test_keyframes_by_distance(with_fixes):
    cfg = _cfg(keyframe_distance_m=0.4)
    r = run_online(with_fixes, cfg, "absolute")
    assert len(r.trajectory) > 400  # 245 VO keyframes + one every 0.4 m between them
    p, _ = truth_at(with_fixes.groundtruth, r.trajectory.t_s)
    assert np.linalg.norm(np.diff(p, axis=0), axis=1).max() < 0.42  # at most a 5 ms sample past 0.4 m
    assert set(np.round(with_fixes.groundtruth.t_s[::5], 6)) <= set(np.round(r.trajectory.t_s, 6))  # VO keyframes kept


def test_clear_errors(with_fixes):
    with pytest.raises(MllaError, match="unknown mlla mode 'loose'"):
        run_online(with_fixes, _cfg(), "loose")
    imu = with_fixes.imu
    keep = (imu.t_s < 50.0) | (imu.t_s > 62.0)
    gap = replace(with_fixes, imu=replace(imu, t_s=imu.t_s[keep], accel_mps2=imu.accel_mps2[keep], gyro_radps=imu.gyro_radps[keep]))
    with pytest.raises(MllaError, match="the IMU measured nothing from t = 49.995 s to 62.005 s"):
        run_batch(gap, _cfg(), "off")


# --- the paper scenario with MLLA -----------------------------------------------------------


@pytest.fixture(scope="module")
def paper_results(paper):
    """Online runs of the three modes: (result, solver fallbacks to QR)."""
    out = {}
    for mode in ("off", "relative", "absolute"):
        fp, solver = online_pass(paper.dataset, Config(), mode)
        out[mode] = online_result(fp)
        assert solver.fallbacks == 0, f"{mode}: iSAM2 met an indeterminate system"
    return out


def test_paper_scenario_mlla_beats_the_graph_alone(paper, paper_results):
    """Acceptance (seed 0): relative MLLA RMSE below the graph alone, absolute below 1 m,
    position NEES reported. Measured (online, VO calibration on): off 1.20 m, relative 1.07 m,
    absolute 0.097 m (position NEES 3.8, 3.9, 2.0; without the calibration the scenario's
    biased VO gave 11.5 / 9.2 / 0.17 m at NEES 108 / 94 / 6.3)."""
    ds = paper.dataset
    m = {k: compute_metrics(r, ds.groundtruth, ds.groundtruth_nav) for k, r in paper_results.items()}
    assert m["relative"].rmse_pos_m < m["off"].rmse_pos_m
    assert m["absolute"].rmse_pos_m < 0.2
    assert m["absolute"].rmse_pos_m < 0.15 * m["off"].rmse_pos_m
    for k in m:
        assert np.isfinite(m[k].nees_pos_mean) and m[k].nees_pos_mean < 8.0
    # no bias blow-up (initial sigmas 1 deg/h, 1 mg): anchored, the biases are estimated well
    assert m["absolute"].final_bias_gyro_err_dph < 2.0
    assert m["absolute"].final_bias_accel_err_mg < 1.0
    for k in m:
        assert m[k].final_bias_gyro_err_dph < 10.0 and m[k].final_bias_accel_err_mg < 2.0
    r = paper_results["absolute"]
    assert r.matches.get("matched", 0) > 1000 and len(r.fixes) > 1000
    assert sum(f.is_false for f in r.fixes) < 0.05 * len(r.fixes)


def test_paper_scenario_records_latency_and_covariances(paper_results):
    for mode, r in paper_results.items():
        n = len(r.trajectory)
        assert n == 245
        assert r.latency_ms is not None and len(r.latency_ms) == n - 1
        assert np.all(np.linalg.eigvalsh(r.cov_pos) > 0) and np.all(np.linalg.eigvalsh(r.cov_att) > 0)
        assert np.all(np.diff(r.trajectory.t_s) > 0)


def _head(ds, t_end: float):
    """The first t_end seconds of a run (IMU, VO, frames)."""
    imu = ds.imu
    keep = imu.t_s <= t_end + 1e-9
    return replace(
        ds,
        imu=replace(imu, t_s=imu.t_s[keep], accel_mps2=imu.accel_mps2[keep], gyro_radps=imu.gyro_radps[keep]),
        vo=[m for m in ds.vo if m.t1_s <= t_end + 1e-9],
        frames=[f for f in ds.frames if f.t_s <= t_end + 1e-9],
    )


def test_absolute_forms_on_the_first_minute(paper):
    """Both absolute forms anchor the first 60 s; the landmark form keeps one variable and
    one map prior per matched landmark, the fix form none."""
    ds = _head(paper.dataset, 60.0)
    out = {}
    for form in ("landmarks", "fixes"):
        fp, solver = online_pass(ds, _cfg(absolute_form=form), "absolute")
        r = online_result(fp)
        n_priors = sum(isinstance(fp.graph.at(i), gtsam.PriorFactorPoint3) for i in range(fp.graph.size()))
        ids = {f.landmark_id for f in fp.fixes}
        out[form] = (compute_metrics(r, ds.groundtruth).rmse_pos_m, n_priors, len(ids))
    assert out["landmarks"][1] == out["landmarks"][2] > 20
    assert out["fixes"][1] == 0
    assert out["landmarks"][0] < 0.5 and out["fixes"][0] < 1.0


def test_mlla_rate_limits_the_matched_frames(paper):
    """sources.mlla.rate_hz = 1 (the default): one 5 Hz frame in five matched, a second apart
    (null: every frame); still anchored."""
    ds = _head(paper.dataset, 30.0)
    every = run_online(ds, _cfg({"mlla": {"rate_hz": None}}), "absolute")
    slow = run_online(ds, _cfg(), "absolute")
    t_every = np.unique([f.t_s for f in every.fixes if f.source == "mlla"])
    t_slow = np.unique([f.t_s for f in slow.fixes if f.source == "mlla"])
    assert np.all(np.diff(t_slow) >= 1.0 - 1e-6) and 25 <= len(t_slow) <= 31
    assert len(t_every) > 4 * len(t_slow)
    assert compute_metrics(slow, ds.groundtruth).rmse_pos_m < 0.5


def test_gnc_batch_matches_huber_on_external_fixes_and_refuses_custom_factors(with_fixes):
    """graph.batch_robust = gnc over IMU + external fixes agrees with the Huber smoother; a
    graph with Python CustomFactors (the VO calibration) cannot be cloned by GNC: a clear error."""
    ds = replace(with_fixes, vo=None)
    huber = run_batch(ds, _cfg(), "off")
    gnc = run_batch(ds, _cfg(batch_robust="gnc"), "off")
    d = np.linalg.norm(gnc.trajectory.p_BinG_m - huber.trajectory.p_BinG_m, axis=1)
    assert d.max() < 0.05
    with pytest.raises(MllaError, match="GncOptimizer cannot clone"):
        run_batch(with_fixes, _cfg(batch_robust="gnc"), "off")


@pytest.mark.parametrize("rho", [0.0, 0.8])
def test_shared_box_noise_sits_in_the_landmark_prior(rho):
    """The landmark form: N sightings of one landmark from one keyframe, each with noise C
    of which rho C its sightings share (AttachedFix.cov_shared), constrain the keyframe's
    position as one fix of covariance Sigma_map + rho C + (1 - rho) C / N would."""
    from mlla_graph.estimators.graph.fixes import AttachedFix, FixBatcher
    from mlla_graph.estimators.graph.keys import X

    cov_map, C, n = np.diag([0.2, 0.3, 0.1]), np.array([[0.5, 0.1, 0.0], [0.1, 0.4, 0.05], [0.0, 0.05, 0.6]]), 10
    w = np.array([18.0, -2.0, -0.7])
    batcher = FixBatcher("absolute", n, None, cov_map, "landmarks")
    for _ in range(n):
        batcher.add(AttachedFix(0, 1.0, w, w, C + cov_map, C, np.eye(3), 7, 7, "mlla", 1.0, None,
                                None if rho == 0 else rho * C))
    graph, values, _ = batcher.take()
    prior_pos = 4.0 * np.eye(3)
    graph.add(gtsam.PriorFactorPose3(X(0), gtsam.Pose3(), gtsam.noiseModel.Gaussian.Covariance(
        np.block([[1e-10 * np.eye(3), np.zeros((3, 3))], [np.zeros((3, 3)), prior_pos]]))))
    values.insert(X(0), gtsam.Pose3())
    P = gtsam.Marginals(graph, values).marginalCovariance(X(0))[3:, 3:]
    fix = cov_map + rho * C + (1 - rho) * C / n
    np.testing.assert_allclose(P, np.linalg.inv(np.linalg.inv(prior_pos) + np.linalg.inv(fix)), rtol=1e-5, atol=1e-6)
