"""Initial state from the data (estimators/alignment.py) on the simulated paper traverse with
synthetic external fixes: within its stated sigmas of the truth, and the refusals."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mlla_graph import MllaError
from mlla_graph.data.dataset import Dataset, write_dataset
from mlla_graph.estimators.alignment import _roll_pitch, align, ensure_initial
from mlla_graph.eval.metrics import truth_at
from mlla_graph.types import ImuSeries, PositionFix
from tests.test_cli import assert_one_line_error, mlla


def gnss_run(ds: Dataset, t_start: float, t_end: float, sigma_m: float = 0.05, rate_hz: float = 1.0, seed: int = 0) -> Dataset:
    """The simulated run cut to [t_start, t_end] as an IMU + GNSS run: fixes from the truth
    plus N(0, sigma) noise, no initial state, no camera, frames or VO."""
    rng = np.random.default_rng(seed)
    keep = (ds.imu.t_s >= t_start - 1e-9) & (ds.imu.t_s <= t_end + 1e-9)
    imu = ImuSeries(ds.imu.t_s[keep], ds.imu.accel_mps2[keep], ds.imu.gyro_radps[keep])
    t_fix = np.arange(t_start, t_end + 1e-9, 1.0 / rate_hz)
    p, _ = truth_at(ds.groundtruth, t_fix)
    fixes = [PositionFix(t, q + sigma_m * rng.standard_normal(3), sigma_m**2 * np.eye(3)) for t, q in zip(t_fix, p)]
    return replace(ds, imu=imu, fixes=fixes, initial=None, camera=None, stereo=None, frames=None, vo=None)


def _normalised_errors(ds: Dataset, initial) -> np.ndarray:
    """(attitude about G x, y, z; position; velocity) errors over their sigmas, at t0."""
    x, gt = initial.state, ds.groundtruth
    k = int(np.argmin(np.abs(gt.t_s - x.t_s)))
    assert abs(gt.t_s[k] - x.t_s) < 1e-6
    dtheta = (Rotation.from_quat(x.q_BtoG) * Rotation.from_quat(gt.q_BtoG[k]).inv()).as_rotvec()
    return np.concatenate([
        dtheta / initial.sigma_att_rad,
        (x.p_BinG_m - gt.p_BinG_m[k]) / initial.sigma_pos_m,
        (x.v_BinG_mps - gt.v_BinG_mps[k]) / initial.sigma_vel_mps,
    ])


@pytest.mark.parametrize("t_start, seed", [(20.0, 1), (60.0, 2), (150.0, 3), (200.0, 4)])
def test_aligned_state_within_its_sigmas(paper, t_start, seed):
    ds = gnss_run(paper.dataset, t_start, t_start + 20.0, seed=seed)
    out, text = ensure_initial(ds)
    s = out.initial
    assert s.state.t_s == pytest.approx(t_start)
    assert np.all(np.abs(_normalised_errors(ds, s)) < 4.0)  # one draw of 9 errors (t = 150 s: 3.5 sigma in v_x)
    # honest, but not vacuous: the sigmas stay those of an alignment that worked
    assert np.degrees(s.sigma_att_rad[2]) < 10.0 and np.degrees(s.sigma_att_rad[0]) < 5.0
    assert np.all(s.sigma_vel_mps[:2] < 0.2) and s.sigma_vel_mps[2] < 0.5 and np.allclose(s.sigma_pos_m, 0.05)
    assert np.all(s.state.bias_accel_mps2 == 0) and np.all(s.sigma_bias_gyro_radps > 0)
    assert f"t0 = {t_start:.3f} s" in text and "\n" not in text


def test_consistent_over_many_starts(paper):
    """Over 40 start times the normalised errors scatter as they should (RMS ~1 or below:
    measured 0.4 about the level axes, 0.7 in heading, 0.6-0.9 in velocity)."""
    z = np.array([
        _normalised_errors(ds, align(ds)[0])
        for ds in (gnss_run(paper.dataset, t, t + 8.0, seed=int(t)) for t in np.arange(16.0, 236.0, 5.6))
    ])
    rms = np.sqrt(np.mean(z**2, axis=0))
    assert np.all(rms < 1.5), rms
    assert np.mean(np.abs(z) > 3.0) < 0.02


def test_run_with_initial_state_unchanged(paper):
    out, text = ensure_initial(paper.dataset)
    assert out is paper.dataset and text is None


def test_starts_after_an_imu_gap(paper):
    ds = gnss_run(paper.dataset, 30.0, 50.0)
    t = ds.imu.t_s
    gap = (t > 31.2) & (t < 31.7)
    cut = replace(ds, imu=ImuSeries(t[~gap], ds.imu.accel_mps2[~gap], ds.imu.gyro_radps[~gap]))
    s, _ = align(cut)
    assert s.state.t_s == pytest.approx(32.0)
    assert np.all(np.abs(_normalised_errors(cut, s)) < 4.0)


def test_roll_pitch_recovers_a_tilt():
    rng = np.random.default_rng(5)
    for _ in range(20):
        roll, pitch = rng.uniform(-0.6, 0.6, 2)
        y_H = np.array([*rng.normal(0.0, 0.3, 2), 1.62])  # a - g in the heading frame
        f_B = Rotation.from_euler("YX", [pitch, roll]).inv().apply(y_H)
        assert _roll_pitch(f_B, y_H) == pytest.approx((roll, pitch), abs=1e-9)


def test_no_fixes_needs_an_initial_state(paper):
    ds = replace(gnss_run(paper.dataset, 20.0, 30.0), fixes=None)
    with pytest.raises(MllaError, match="no initial_state, and no fixes.*give one in meta.yaml"):
        ensure_initial(ds)


def test_at_rest_needs_an_initial_state(paper):
    """The rover starts from rest: no heading from the fixes."""
    with pytest.raises(MllaError, match=r"horizontal speed at t = 0\.000 s, 0\.\d\d m/s .* too low for a heading"):
        ensure_initial(gnss_run(paper.dataset, 0.0, 20.0))


def test_too_few_fixes(paper):
    ds = gnss_run(paper.dataset, 20.0, 30.0)
    with pytest.raises(MllaError, match="fewer than 3 fixes"):
        ensure_initial(replace(ds, fixes=ds.fixes[:2]))
    with pytest.raises(MllaError, match="no fix inside the IMU.s span"):
        ensure_initial(replace(ds, fixes=[replace(f, t_s=f.t_s + 100.0) for f in ds.fixes]))


def test_cli_prints_what_it_chose(paper, tmp_path):
    run = write_dataset(gnss_run(paper.dataset, 20.0, 30.0), tmp_path / "run")
    res = mlla("online", str(run), "--mlla", "off", "--out", str(tmp_path / "out"))
    assert res.returncode == 0, res.stderr
    assert res.stdout.startswith("initial state from the data (the run has none): t0 = 20.000 s")
    assert (tmp_path / "out" / "trajectory.tum").exists()
    bare = write_dataset(replace(gnss_run(paper.dataset, 20.0, 30.0), fixes=None), tmp_path / "bare")
    assert_one_line_error(mlla("ekf", str(bare), "--mlla", "off", "--out", str(tmp_path / "o2")), "no initial_state", "no fixes")
