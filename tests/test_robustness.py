"""Failure modes on the vehicle + GNSS scenario (configs/vehicle_gnss.yaml, seed 2, every
other fix given): a GNSS outage, a wrong start, multipath outliers, and an IMU stretch a
logger filled by interpolation (the cause of the EKF's run-away on GTSAM's KITTI drive)."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import yaml

from mlla_graph.config import config_from_dict
from mlla_graph.estimators.ekf import run_ekf
from mlla_graph.estimators.graph import run_batch, run_online
from mlla_graph.eval.metrics import compute_metrics, position_errors
from mlla_graph.sim.scenario import simulate

VEHICLE = Path(__file__).resolve().parents[1] / "configs" / "vehicle_gnss.yaml"
ESTIMATORS = {
    "ekf": lambda ds, cfg: run_ekf(ds, cfg, use_mlla=False),
    "online": lambda ds, cfg: run_online(ds, cfg, "off"),
}


def _config(**over):
    data = yaml.safe_load(VEHICLE.read_text())
    for key, value in over.items():
        data[key] = {**data.get(key, {}), **value}
    return config_from_dict(data)


def _given(cfg, seed: int = 2):
    ds = simulate(cfg, seed).dataset
    return replace(ds, fixes=ds.fixes[::2]), ds


def _horizontal_error_at(result, gt, times) -> np.ndarray:
    e = np.linalg.norm(position_errors(result, gt)[:, :2], axis=1)
    return e[np.searchsorted(result.trajectory.t_s, np.asarray(times) - 1e-9)]


@pytest.fixture(scope="module")
def clean():
    cfg = _config()
    return cfg, *_given(cfg)


@pytest.mark.parametrize("name", ESTIMATORS)
def test_outage_grows_as_dead_reckoning_then_reacquires(name):
    """60 s without GNSS: the error grows within its stated sigma, and three fixes after
    the outage it is back to the clean level."""
    cfg = _config(gnss={"outages": [[200.0, 60.0]]})
    ds, full = _given(cfg)
    r = ESTIMATORS[name](ds, cfg)
    gt = full.groundtruth
    before, end, after = _horizontal_error_at(r, gt, [199.0, 259.0, 266.0])
    assert before < 1.0 and end > 3.0 and after < 1.2
    i = np.searchsorted(r.trajectory.t_s, 259.0 - 1e-9)
    assert end < 3.0 * np.sqrt(np.trace(r.cov_pos[i][:2, :2]))  # the stated covariance grew with it
    assert r.health["n_reacquisitions"] == 0  # the honest covariance admits the next fix at once


@pytest.mark.parametrize("name", ESTIMATORS)
def test_a_20m_wrong_start_with_a_1m_sigma_reacquires(clean, name):
    cfg, ds, full = clean
    init = ds.initial
    wrong = replace(init, state=replace(init.state, p_BinG_m=init.state.p_BinG_m + np.array([12.0, 16.0, 0.0])))
    r = ESTIMATORS[name](replace(ds, initial=wrong), cfg)
    assert r.health["n_reacquisitions"] == 1
    late = _horizontal_error_at(r, full.groundtruth, np.arange(30.0, 470.0, 10.0))
    assert late.max() < 2.0
    if name == "ekf":  # without re-acquisition the filter refuses every fix for good
        stuck = run_ekf(replace(ds, initial=wrong), _config(sources={"external": {"reacquire_after": 0}}), use_mlla=False)
        assert stuck.health["refusing_at_end"] > 100
        assert _horizontal_error_at(stuck, full.groundtruth, [100.0])[0] > 15.0


def test_multipath_outliers_are_refused(clean):
    """5 % of the fixes jump 5-30 m: each estimator stays within 1.3x its clean RMSE."""
    cfg, ds, full = clean
    bad_cfg = _config(gnss={"outlier_fraction": 0.05})
    bad, full_bad = _given(bad_cfg)
    runs = {**ESTIMATORS, "smooth": lambda d, c: run_batch(d, c, "off")}
    for name, run in runs.items():
        rmse_clean = compute_metrics(run(ds, cfg), full.groundtruth).rmse_pos_m
        r = run(bad, bad_cfg)
        assert compute_metrics(r, full_bad.groundtruth).rmse_pos_m < 1.3 * rmse_clean, name
        refused = sum(not f.accepted for f in r.fixes)
        assert 0.03 * len(r.fixes) < refused < 0.10 * len(r.fixes), name


def _filled(ds, t_a: float, t_b: float):
    """The IMU between t_a and t_b replaced by the line between its ends, as a logger fills a dropout."""
    imu = ds.imu
    i0, i1 = np.searchsorted(imu.t_s, [t_a, t_b])
    a, w = imu.accel_mps2.copy(), imu.gyro_radps.copy()
    u = ((imu.t_s[i0 + 1 : i1] - imu.t_s[i0]) / (imu.t_s[i1] - imu.t_s[i0]))[:, None]
    a[i0 + 1 : i1] = (1 - u) * a[i0] + u * a[i1]
    w[i0 + 1 : i1] = (1 - u) * w[i0] + u * w[i1]
    return replace(ds, imu=replace(imu, accel_mps2=a, gyro_radps=w))


def _hardest_window(imu, length_s: float) -> float:
    """Start of the stretch of ``length_s`` whose samples stray furthest from the line
    between its ends (a turn entry or the end of a braking)."""
    best, t_best = -1.0, 0.0
    for t_a in np.arange(imu.t_s[0] + 1.0, imu.t_s[-1] - length_s - 1.0, 0.5):
        i0, i1 = np.searchsorted(imu.t_s, [t_a, t_a + length_s])
        u = ((imu.t_s[i0:i1] - imu.t_s[i0]) / (imu.t_s[i1] - imu.t_s[i0]))[:, None]
        line = (1 - u) * imu.accel_mps2[i0] + u * imu.accel_mps2[i1]
        dev = float(np.abs(imu.accel_mps2[i0:i1] - line).max())
        if dev > best:
            best, t_best = dev, float(t_a)
    return t_best


@pytest.mark.parametrize("name", ESTIMATORS)
def test_a_filled_imu_stretch_is_a_gap_not_a_measurement(clean, name):
    """3 s of interpolated IMU samples over the drive's least linear stretch: modelled as a
    gap, every estimator keeps its fixes; read as measurements, the EKF's honest covariance
    refuses the fixes that would correct it (what happened on the KITTI drive)."""
    cfg, ds, full = clean
    t_a = _hardest_window(ds.imu, 3.0)
    filled = _filled(ds, t_a, t_a + 3.0)
    r = ESTIMATORS[name](filled, cfg)
    assert sum(f.accepted for f in r.fixes) >= 0.97 * len(r.fixes)
    assert compute_metrics(r, full.groundtruth).rmse_pos_m < 1.5
    if name == "ekf":
        blind = _config(sources={"imu": {"filled_min_samples": 10**6}, "external": {"reacquire_after": 0}})
        lost = run_ekf(filled, blind, use_mlla=False)
        assert lost.health["longest_refusal_streak"] > 20


def test_estimates_past_the_truth_are_left_out_and_counted(paper):
    """The IMU runs on past the last truth sample (a longer world's last frame): the graph's
    last keyframe, at the last IMU sample, cannot be scored, and the metrics say so."""
    ds = replace(paper.dataset, frames=None)
    gt = ds.groundtruth
    keep = gt.t_s <= ds.imu.t_s[-1] - 0.07
    cut = replace(gt, t_s=gt.t_s[keep], p_BinG_m=gt.p_BinG_m[keep], q_BtoG=gt.q_BtoG[keep], v_BinG_mps=gt.v_BinG_mps[keep])
    r = run_online(ds, config_from_dict({}), "off")
    assert r.trajectory.t_s[-1] == pytest.approx(ds.imu.t_s[-1])  # no keyframe past the IMU
    m = compute_metrics(r, cut)
    # The online graph without MLLA and without frames: 1.28 m over the keyframes it can score.
    assert m.n_estimates_unscored == 1 and m.rmse_pos_m == pytest.approx(1.28, abs=0.05)


@pytest.mark.parametrize("name", ESTIMATORS)
def test_unix_time_stamps_give_the_same_estimates(clean, name):
    """A recording stamped in UNIX time (~1.7e9 s, float64 resolves 0.24 us there) gives the
    estimates of the same run stamped from zero."""
    cfg, ds, _ = clean
    head = replace(ds, imu=_imu_head(ds.imu, 60.0), fixes=[f for f in ds.fixes if f.t_s <= 60.0])
    T = 1.7e9
    shifted = replace(
        head, imu=replace(head.imu, t_s=head.imu.t_s + T), fixes=[replace(f, t_s=f.t_s + T) for f in head.fixes],
        initial=replace(head.initial, state=replace(head.initial.state, t_s=head.initial.state.t_s + T)),
    )
    a, b = ESTIMATORS[name](head, cfg), ESTIMATORS[name](shifted, cfg)
    np.testing.assert_allclose(b.trajectory.t_s - T, a.trajectory.t_s, atol=1e-6)
    np.testing.assert_allclose(b.trajectory.p_BinG_m, a.trajectory.p_BinG_m, atol=1e-4)


def _imu_head(imu, t_end: float):
    keep = imu.t_s <= t_end
    return replace(imu, t_s=imu.t_s[keep], accel_mps2=imu.accel_mps2[keep], gyro_radps=imu.gyro_radps[keep])
