"""The vehicle + GNSS scenario (configs/vehicle_gnss.yaml): the car's route and speed
limits, irregular IMU sampling, the kinematics under Earth gravity, GNSS fixes, the truth
span, and the config checks."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from mlla_graph import ConfigError
from mlla_graph.config import Config, config_from_dict, load_config
from mlla_graph.data.dataset import load_dataset
from mlla_graph.random_streams import STREAMS, spawn_streams
from mlla_graph.sim.gnss import simulate_gnss
from mlla_graph.sim.imu import sample_times, simulate_imu
from mlla_graph.sim.scenario import simulate
from mlla_graph.sim.vehicle import plan_route, vehicle_motion
from mlla_graph.strapdown import dead_reckon
from mlla_graph.types import ImuSeries
from tests.test_cli import mlla

VEHICLE = Path(__file__).resolve().parent.parent / "configs" / "vehicle_gnss.yaml"
SEED = 1


@pytest.fixture(scope="module")
def cfg() -> Config:
    return load_config(VEHICLE)


@pytest.fixture(scope="module")
def motion(cfg):
    return vehicle_motion(cfg.trajectory, spawn_streams(SEED)["trajectory"])


@pytest.fixture(scope="module")
def kinematics(motion):
    """Speed, horizontal velocity and acceleration of the truth at 100 Hz."""
    t = np.arange(0.0, motion.t_end, 0.01)
    v, a = motion.velocity(t), motion.acceleration(t)
    return t, np.linalg.norm(v[:, :2], axis=1), v, a


@pytest.fixture(scope="module")
def sim(cfg):
    return simulate(cfg, SEED)


def test_old_streams_keep_their_places():
    assert STREAMS[:11] == (
        "terrain", "craters", "rocks", "map_error", "trajectory", "imu", "stereo", "detector", "vo", "initial", "render"
    )


def test_route_starts_moving_and_keeps_the_speed_limits(cfg, motion, kinematics):
    vc = cfg.trajectory.vehicle
    t, speed, v, a = kinematics
    assert motion.t_end == 480.0
    assert speed[0] == pytest.approx(vc.start_speed_mps, abs=1e-3)  # 7.5 m/s at t0
    assert speed.max() == pytest.approx(vc.cruise_speed_mps, abs=0.01)  # cruises at 10 m/s
    moving = speed > 0.5
    along = np.einsum("ij,ij->i", v[moving, :2], a[moving, :2]) / speed[moving]
    assert -vc.max_decel_mps2 * 1.01 < along.min() < -0.9 * vc.max_decel_mps2
    assert 0.9 * vc.max_accel_mps2 < along.max() < vc.max_accel_mps2 * 1.01
    distance = np.sum(speed) * 0.01
    assert 2800.0 < distance < 3600.0  # ~3.2 km of city driving


def test_lateral_acceleration_and_roll(cfg, motion, kinematics):
    vc = cfg.trajectory.vehicle
    t, speed, v, a = kinematics
    moving = speed > 0.5
    lateral = (v[moving, 0] * a[moving, 1] - v[moving, 1] * a[moving, 0]) / speed[moving]  # left positive
    assert np.abs(lateral).max() < vc.max_lateral_accel_mps2 * 1.01
    assert np.abs(lateral).max() > 0.95 * vc.max_lateral_accel_mps2  # corners are taken at the limit
    # corners turn both ways; roll towards the outside of the turn, 0.5 deg per m/s^2
    assert lateral.min() < -2.0 and lateral.max() > 2.0
    roll_deg = motion.rotation(t[moving]).as_euler("ZYX", degrees=True)[:, 2]
    k = np.argmax(np.abs(lateral))
    assert roll_deg[k] == pytest.approx(vc.roll_gain_deg_per_mps2 * lateral[k], rel=0.05)


def test_yaw_follows_the_road_and_the_grade_gives_pitch(motion, kinematics):
    t, speed, v, _ = kinematics
    moving = speed > 1.0
    x_B = motion.rotation(t[moving]).apply([1.0, 0.0, 0.0])
    yaw_err = np.angle(np.exp(1j * (np.arctan2(x_B[:, 1], x_B[:, 0]) - np.arctan2(v[moving, 1], v[moving, 0]))))
    assert np.degrees(np.abs(yaw_err)).max() < 0.1
    climb = np.degrees(np.arctan2(v[moving, 2], speed[moving]))
    pitch_up = np.degrees(np.arcsin(x_B[:, 2]))
    assert np.abs(pitch_up - climb).max() < 0.05
    assert 0.8 < np.abs(climb).max() < 2.0  # grade up to ~2.4 %
    z = motion.position(t)[:, 2]
    assert 2.0 < np.ptp(z) < 6.1  # a few metres of height change


def test_stops_are_real_stops(cfg, motion, kinematics):
    t, speed, _, _ = kinematics
    route = plan_route(cfg.trajectory.vehicle, spawn_streams(SEED)["trajectory"])
    still = speed < 0.05
    edges = np.flatnonzero(np.diff(still.astype(int)))
    starts, ends = t[edges[::2] + 1], t[edges[1::2] + 1]
    assert not still[0] and len(starts) == len(ends)  # the run does not end stopped (seed 1)
    durations = ends - starts
    assert len(durations) >= 3  # a few full stops
    # at rest (speed exactly 0) for each stop's duration, creeping below 0.05 m/s ~0.6 s either side
    dwell = route.stop_duration_s[: len(durations)]
    assert np.all(durations >= dwell) and np.all(durations < dwell + 1.5)
    for t0, t1, d in zip(starts, ends, dwell):
        middle = np.linspace(0.5 * (t0 + t1 - d), 0.5 * (t0 + t1 + d), 50)
        assert np.ptp(motion.position(middle), axis=0).max() < 1e-6  # the car stands still (measured 5e-9 m)
        assert np.abs(motion.angular_rate_B(middle)).max() < 1e-8


def test_imu_intervals_are_irregular_and_increasing(cfg, motion):
    t = sample_times(motion.t_start, motion.t_end, cfg.imu, spawn_streams(SEED)["imu_timing"])
    dt = np.diff(t)
    assert t[0] == motion.t_start and t[-1] <= motion.t_end
    assert dt.min() > 0.0026 and dt.max() < 0.029  # recorded car data: 2.6-20 ms
    assert dt.min() < 0.005 and dt.max() > 0.018
    single = dt[dt < 0.015]
    assert single.std() == pytest.approx(np.sqrt(2) * cfg.imu.timing_jitter_s, rel=0.05)
    doubled = np.count_nonzero(dt >= 0.015)
    assert doubled == pytest.approx(cfg.imu.dropout_fraction * len(t), rel=0.15)


def test_regular_imu_draws_no_timing():
    rng = np.random.default_rng(0)
    t = sample_times(0.0, 2.0, Config().imu, rng)
    np.testing.assert_array_equal(t, np.arange(401) / 200.0)
    assert rng.random() == np.random.default_rng(0).random()


def test_bias_random_walk_scales_with_the_interval(cfg, motion):
    rngs = spawn_streams(SEED)
    imu, truth = simulate_imu(motion, cfg.imu, np.asarray(cfg.gravity_mps2), rngs["imu"], timing_rng=rngs["imu_timing"])
    steps = np.diff(truth.bias_accel_mps2, axis=0) / np.sqrt(np.diff(imu.t_s))[:, None]
    assert steps.std() == pytest.approx(cfg.imu.accel_bias_random_walk, rel=0.02)
    assert np.abs(truth.bias_gyro_radps[0]).max() < 4 * cfg.imu.gyro_bias_repeatability_radps


def test_noise_free_imu_dead_reckons_along_the_truth(cfg, motion):
    """The kinematics: Earth gravity, irregular intervals, 60 s of city driving."""
    gravity = np.asarray(cfg.gravity_mps2)
    imu, _ = simulate_imu(motion, cfg.imu, gravity, None, noise=False, timing_rng=spawn_streams(SEED)["imu_timing"])
    n = np.searchsorted(imu.t_s, 60.0)
    part = ImuSeries(t_s=imu.t_s[:n], accel_mps2=imu.accel_mps2[:n], gyro_radps=imu.gyro_radps[:n])
    traj = dead_reckon(part, motion.nav_state(motion.t_start), gravity)
    err = np.linalg.norm(traj.p_BinG_m - motion.position(part.t_s), axis=1)
    assert err.max() < 0.01  # measured 2.4 mm
    assert np.linalg.norm(np.diff(traj.p_BinG_m, axis=0), axis=1).sum() > 400.0  # with corners and a stop


def test_gnss_fixes_rate_covariance_and_errors(cfg, motion):
    fixes = simulate_gnss(motion, cfg.gnss, spawn_streams(SEED)["gnss"])
    t = np.array([f.t_s for f in fixes])
    np.testing.assert_allclose(t, np.arange(481.0))  # 1 Hz over 480 s, no latency
    cov = np.diag([0.5**2, 0.5**2, 1.0**2])
    assert all(f.source == "external" and f.p_LinB_m is None and np.array_equal(f.cov_m2, cov) for f in fixes)
    err = np.array([f.p_BinG_m for f in fixes]) - motion.position(t)
    nees = np.einsum("ni,ij,nj->n", err, np.linalg.inv(cov), err)
    assert nees.mean() == pytest.approx(3.0, abs=3 * np.sqrt(6.0 / len(t)))  # honest stated covariance


def test_gnss_outages_and_outliers(cfg, motion):
    gnss = cfg.gnss.model_copy(update={"outlier_fraction": 0.2, "outages": [(100.0, 30.0), (300.0, 5.5)]})
    fixes = simulate_gnss(motion, gnss, spawn_streams(SEED)["gnss"])
    t = np.array([f.t_s for f in fixes])
    assert len(t) == 481 - 30 - 6
    assert not np.any((t >= 100.0) & (t < 130.0)) and not np.any((t >= 300.0) & (t < 305.5))
    assert 130.0 in t and 99.0 in t
    err = np.array([f.p_BinG_m for f in fixes]) - motion.position(t)
    horizontal = np.linalg.norm(err[:, :2], axis=1)
    outlier = horizontal > 2.5  # white errors (0.5 m per axis) pass 2.5 m with probability 4e-6
    n, p = len(t), gnss.outlier_fraction
    assert abs(outlier.sum() - n * p) < 4.0 * np.sqrt(n * p * (1 - p))
    assert horizontal[outlier].min() > 3.0 and horizontal.max() < 32.0
    assert np.abs(err[outlier, 2]).max() > 3.0  # the jumps have a vertical part
    # the outliers leave the other fixes' errors as they were
    clean = simulate_gnss(motion, cfg.gnss, spawn_streams(SEED)["gnss"])
    clean_err = {f.t_s: f.p_BinG_m for f in clean}
    same = [np.array_equal(f.p_BinG_m, clean_err[f.t_s]) for f, o in zip(fixes, outlier) if not o]
    assert all(same)


def test_scenario_without_camera(sim, cfg):
    ds = sim.dataset
    assert sim.scene is None and ds.frames is None and ds.vo is None
    assert ds.map_landmarks is None and ds.true_landmarks is None
    assert len(ds.fixes) == 481
    gt = ds.groundtruth
    assert gt.t_s[0] <= ds.imu.t_s[0] and gt.t_s[-1] >= ds.imu.t_s[-1]  # the truth spans the IMU
    np.testing.assert_allclose(np.diff(gt.t_s), 0.1, atol=1e-9)  # 10 Hz
    np.testing.assert_array_equal(ds.groundtruth_nav[:, 0], gt.t_s)
    assert np.array_equal(ds.gravity_G, [0.0, 0.0, -9.80665])
    assert ds.imu_calibration.rate_hz == 100.0 and ds.imu_calibration.gyro_noise_density == 1e-4
    assert ds.initial.sigma_bias_accel_mps2[0] == pytest.approx(5 * 9.80665e-3)
    assert ds.initial.state.t_s == ds.imu.t_s[0]


def test_cli_simulate_and_info(tmp_path):
    out = tmp_path / "v1"
    res = mlla("simulate", "--config", str(VEHICLE), "--seed", str(SEED), "--out", str(out))
    assert res.returncode == 0, res.stderr
    assert "external fixes    481" in res.stdout
    assert {p.name for p in out.iterdir()} == {"meta.yaml", "imu.csv", "groundtruth.tum", "groundtruth_nav.csv", "fixes.csv"}
    ds = load_dataset(out)
    assert len(ds.fixes) == 481 and np.all(np.diff(ds.imu.t_s) > 0.002)
    info = mlla("info", str(out))
    assert info.returncode == 0 and "external fixes    481" in info.stdout
    # only the parts the run has: no frame, map or VO lines for a GNSS run
    assert "frames" not in info.stdout and "orbital map" not in info.stdout and "initial state     meta.yaml" in info.stdout


def test_routes_differ_by_seed(cfg):
    a = plan_route(cfg.trajectory.vehicle, spawn_streams(1)["trajectory"])
    b = plan_route(cfg.trajectory.vehicle, spawn_streams(2)["trajectory"])
    assert not np.allclose(a.xy_m[-1], b.xy_m[-1])


@pytest.mark.parametrize(
    "data, match",
    [
        ({"gnss": {"outages": [[10.0, 0.0]]}}, "key 'gnss'.*duration_s > 0"),
        ({"gnss": {"outlier_min_m": 30.0, "outlier_max_m": 5.0}}, "key 'gnss'.*outlier_max_m"),
        ({"trajectory": {"vehicle": {"block_length_m": [200.0, 100.0]}}}, "key 'trajectory.vehicle'.*block_length_m"),
        ({"trajectory": {"vehicle": {"start_speed_mps": 12.0}}}, "start_speed_mps"),
        ({"imu": {"rate_hz": 100.0, "timing_jitter_s": 0.002}}, "key 'imu'.*timing_jitter_s"),
        ({"imu": {"dropout_fraction": 0.5}}, "key 'imu.dropout_fraction'"),
        ({"trajectory": {"source": "vehicle"}}, "camera.enabled false"),
        ({"camera": {"enabled": False}}, "trajectory.source 'spline'"),
    ],
)
def test_bad_vehicle_config(data, match):
    with pytest.raises(ConfigError, match=match):
        config_from_dict(data, "x.yaml")
