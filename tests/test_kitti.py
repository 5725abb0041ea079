"""GTSAM's recorded KITTI drive (data/gtsam_kitti.py): the facts of the shipped files, the
reference baseline's held-out accuracy on its first 120 s, the run script, bad inputs."""

from __future__ import annotations

import math
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from mlla_graph import DataError
from mlla_graph.config import Config
from mlla_graph.data.dataset import load_dataset
from mlla_graph.data.gtsam_kitti import GPS_FILE, IMU_FILE, META_FILE, kitti_data_dir, load_kitti
from mlla_graph.estimators.graph.reference import run_reference
from mlla_graph.estimators.sources import imu_gaps
from mlla_graph.eval.heldout import score_heldout, split_fixes
from mlla_graph.types import ImuSeries

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "kitti_run.py"


@pytest.fixture(scope="module")
def kitti():
    return load_kitti()


def test_kitti_facts(kitti):
    imu, fixes = kitti.imu, kitti.fixes
    assert len(imu) == 46967  # the file's 46968 samples less the one before the 1.92 s gap
    assert imu.t_s[0] == pytest.approx(46536.397971133) and imu.t_s[-1] - imu.t_s[0] == pytest.approx(469.617, abs=1e-3)
    dt = np.diff(imu.t_s)
    assert np.median(dt) == pytest.approx(0.01, abs=2e-4) and dt.max() < 0.025
    assert len(fixes) == 470 and np.median(np.diff([f.t_s for f in fixes])) == pytest.approx(1.0, abs=1e-3)
    assert fixes[0].t_s < imu.t_s[0] < fixes[1].t_s  # the first fix is before the IMU starts
    np.testing.assert_allclose(fixes[0].cov_m2, 0.09 * np.eye(3))
    assert all(f.source == "external" for f in fixes)
    c = kitti.imu_calibration
    assert c.rate_hz == pytest.approx(99.6, abs=0.1)
    assert (c.accel_noise_density, c.gyro_noise_density) == (0.01, 0.000175)
    assert c.accel_bias_random_walk == pytest.approx(0.000167 * math.sqrt(c.rate_hz))
    assert c.gyro_bias_random_walk == pytest.approx(2.91e-6 * math.sqrt(c.rate_hz))
    np.testing.assert_array_equal(kitti.gravity_G, [0.0, 0.0, -9.8])
    assert kitti.camera is None and kitti.initial is None and kitti.groundtruth is None and kitti.frames is None


def test_reference_heldout_first_120_s(kitti):
    t_end = kitti.imu.t_s[0] + 120.0
    keep = kitti.imu.t_s <= t_end
    imu = ImuSeries(kitti.imu.t_s[keep], kitti.imu.accel_mps2[keep], kitti.imu.gyro_radps[keep])
    given, held = split_fixes(replace(kitti, imu=imu, fixes=[f for f in kitti.fixes if f.t_s <= t_end]))
    s = score_heldout(run_reference(given).trajectory, held)
    assert s["n"] == 59 and s["n_left_out"] == 1  # the held-out fix before the aligned start
    assert s["rmse_m"] < 1.5  # measured 0.96 m (p50 0.79 m, max 2.5 m)


@pytest.mark.parametrize("estimator", ["ekf", "online"])
def test_estimators_keep_every_fix_through_the_filled_stretches(kitti, estimator):
    """The test that would have caught the EKF's 22 km run-away: the first 120 s hold the
    1.6 s stretch at 34 s that the logger filled by interpolation over a stop. Modelled as
    an IMU gap, every given fix is accepted and the held-out error stays sub-metre; read as
    measurements (no gap model, no re-acquisition) the EKF refuses every fix after it."""
    from mlla_graph.config import config_from_dict
    from mlla_graph.estimators.ekf import run_ekf
    from mlla_graph.estimators.graph import run_online

    head = replace(kitti, fixes=[f for f in kitti.fixes if f.t_s < kitti.imu.t_s[0] + 120.0])
    given, held = split_fixes(head)
    run = {"ekf": lambda ds, cfg: run_ekf(ds, cfg, use_mlla=False), "online": lambda ds, cfg: run_online(ds, cfg, "off")}[estimator]
    r = run(given, Config())
    assert all(f.accepted for f in r.fixes)
    s = score_heldout(r.trajectory, held)
    assert s["rmse_m"] < 0.6 and s["max_m"] < 2.0  # measured: EKF 0.22 / 0.53 m, online 0.25 / 1.2 m (RMSE / max)
    if estimator == "ekf":
        blind = config_from_dict({"sources": {"imu": {"filled_min_samples": 10**6}, "external": {"reacquire_after": 0}}})
        lost = run_ekf(given, blind, use_mlla=False)
        # measured: 42 refused to the end, 650 m RMSE
        assert lost.health["refusing_at_end"] > 30 and score_heldout(lost.trajectory, held)["rmse_m"] > 50.0


def test_run_script(tmp_path, kitti):
    res = subprocess.run([sys.executable, str(SCRIPT), "--out", str(tmp_path / "kitti")], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    ds = load_dataset(tmp_path / "kitti")
    assert len(ds.imu) == len(kitti.imu) and len(ds.fixes) == 470 and ds.initial is None and ds.camera is None
    # imu.csv keeps the times to the nanosecond, so the logger's filled stretches stay exactly collinear
    np.testing.assert_allclose(ds.imu.t_s, kitti.imu.t_s, rtol=0, atol=1e-9)
    cfg = Config().sources.imu
    gaps_disk, gaps_mem = np.array(imu_gaps(ds.imu, cfg)), np.array(imu_gaps(kitti.imu, cfg))
    assert gaps_mem.shape == gaps_disk.shape == (8, 2)
    np.testing.assert_allclose(gaps_disk, gaps_mem, rtol=0, atol=0.1)  # the values' 12 digits move one end by 7 samples
    again = subprocess.run([sys.executable, str(SCRIPT), "--out", str(tmp_path / "kitti")], capture_output=True, text=True)
    assert again.returncode == 2 and "already exists" in again.stderr and len(again.stderr.strip().splitlines()) == 1


@pytest.fixture
def small_copy(tmp_path):
    """The first 300 IMU samples and 6 fixes of the shipped files, in tmp_path."""
    src = kitti_data_dir()
    for name, n in ((IMU_FILE, 301), (GPS_FILE, 7), (META_FILE, 2)):
        lines = (src / name).read_text().splitlines()[:n]
        (tmp_path / name).write_text("\n".join(lines) + "\n")
    return tmp_path


def test_bad_inputs(small_copy):
    assert len(load_kitti(small_copy).imu) == 299
    imu = small_copy / IMU_FILE
    lines = imu.read_text().splitlines()
    imu.write_text("\n".join(lines[:5] + [lines[5].replace(" ", " x", 1)] + lines[6:]) + "\n")
    with pytest.raises(DataError, match=rf"{IMU_FILE}:6: field 'dt': ' ?x"):
        load_kitti(small_copy)
    meta = small_copy / META_FILE
    meta.write_text(meta.read_text().replace("\n0 0 0", "\n0.5 0 0"))
    imu.write_text("\n".join(lines) + "\n")
    with pytest.raises(DataError, match=rf"{META_FILE}:2: field 'BodyPtx': the body-to-IMU pose must be the identity"):
        load_kitti(small_copy)
    (small_copy / GPS_FILE).unlink()
    with pytest.raises(DataError, match=rf"{GPS_FILE}: missing"):
        load_kitti(small_copy)
    with pytest.raises(DataError, match="fix sigma"):
        load_kitti(small_copy, fix_sigma_m=0.0)
