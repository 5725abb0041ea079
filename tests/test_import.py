"""mlla import: ROS 1 / ROS 2 bags and EuRoC folders into the run format. A simulated
vehicle run written as a bag (with rosbags' own writers) or as a EuRoC folder and imported
back gives the run's own estimator results; bad input is one line on stderr, exit 2 and no
run directory."""

from __future__ import annotations

import dataclasses
import math

import gtsam
import numpy as np
import pymap3d
import pytest
import yaml
from scipy.spatial.transform import Rotation

from mlla_graph import DataError
from mlla_graph.config import load_config
from mlla_graph.data.dataset import load_dataset
from mlla_graph.data.importers import BagOptions, BagTopics, read_bag, read_euroc, write_imported
from mlla_graph.data.importers.bag import DEFAULT_ODOM_SIGMAS
from mlla_graph.estimators.ekf import run_ekf
from mlla_graph.estimators.graph import run_online
from mlla_graph.sim.scenario import simulate
from mlla_graph.types import ImuSeries, Trajectory
from tests.bags import EPOCH_NS, ORIGIN_LLA, Messages, run_streams, stamps_ns, still_imu, write_bag
from tests.test_cli import assert_one_line_error, mlla

SPAN_S = 90.0
TOPICS = BagTopics(imu="/imu", fix="/fix", groundtruth="/groundtruth")


@pytest.fixture(scope="module")
def cfg():
    return load_config("configs/vehicle_gnss.yaml")


@pytest.fixture(scope="module")
def run(cfg):
    """The first 90 s of the vehicle + GNSS scenario, seed 3, without its initial state."""
    ds = simulate(cfg, 3).dataset
    keep, g = ds.imu.t_s <= SPAN_S, ds.groundtruth
    kg = g.t_s <= SPAN_S
    return dataclasses.replace(
        ds, initial=None, groundtruth_nav=ds.groundtruth_nav[kg],
        imu=ImuSeries(ds.imu.t_s[keep], ds.imu.accel_mps2[keep], ds.imu.gyro_radps[keep]),
        groundtruth=Trajectory(g.t_s[kg], g.p_BinG_m[kg], g.q_BtoG[kg]),
        fixes=[f for f in ds.fixes if f.t_s <= SPAN_S],
    )


@pytest.fixture(scope="module")
def estimates(run, cfg):
    return {"ekf": run_ekf(run, cfg, use_mlla=False).trajectory, "online": run_online(run, cfg, "off").trajectory}


def _positions(fixes) -> np.ndarray:
    return np.array([f.p_BinG_m for f in fixes])


def _assert_same_estimates(ds, cfg, expected: dict, to_frame=lambda p: p) -> None:
    """The imported run's EKF and iSAM2 trajectories against the run's (mapped into the
    imported frame by ``to_frame``), at the same times, within 1 mm."""
    for name, got in (("ekf", run_ekf(ds, cfg, use_mlla=False).trajectory), ("online", run_online(ds, cfg, "off").trajectory)):
        ref = expected[name]
        np.testing.assert_allclose(got.t_s, ref.t_s, atol=1e-6, err_msg=name)
        assert np.abs(got.p_BinG_m - to_frame(ref.p_BinG_m)).max() < 1e-3, name


def test_ros1_round_trip_rotated_imu(run, cfg, estimates, tmp_path):
    """ROS 1, an IMU mounted turned (x right, y forward, z up) undone by --imu-to-body, and
    the simulation's own geodetic origin: the run comes back as it was."""
    R_BtoI = Rotation.from_euler("z", 90, degrees=True).as_matrix()
    bag = write_bag(tmp_path / "drive.bag", 1, run_streams(run, 1, R_BtoI))
    q_ItoB = tuple(Rotation.from_matrix(R_BtoI.T).as_quat())
    imported = read_bag(bag, TOPICS, BagOptions(imu_to_body=q_ItoB, origin_lla=ORIGIN_LLA))
    assert imported.kind == "ROS 1 bag" and imported.time_origin_ns == EPOCH_NS
    ds = load_dataset(write_imported(imported, tmp_path / "run"))
    np.testing.assert_allclose(ds.imu.t_s, run.imu.t_s, atol=1e-9)
    np.testing.assert_allclose(ds.imu.accel_mps2, run.imu.accel_mps2, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(ds.imu.gyro_radps, run.imu.gyro_radps, rtol=1e-10, atol=1e-12)
    assert np.abs(_positions(ds.fixes) - _positions(run.fixes)).max() < 1e-4
    np.testing.assert_allclose([f.cov_m2 for f in ds.fixes], [f.cov_m2 for f in run.fixes], rtol=1e-10)
    np.testing.assert_allclose(ds.groundtruth.p_BinG_m, run.groundtruth.p_BinG_m, atol=1e-6)
    assert ds.initial is None and ds.camera is None and ds.vo is None
    np.testing.assert_allclose(ds.gravity_G, [0, 0, -9.80665])
    assert ds.imu_calibration.accel_noise_density == 1e-3 and ds.imu_calibration.gyro_bias_random_walk == 2e-6
    assert 99 < ds.imu_calibration.rate_hz < 101
    origin = yaml.safe_load((tmp_path / "run" / "origin.yaml").read_text())
    assert origin["time_origin_ns"] == EPOCH_NS and origin["latitude_deg"] == ORIGIN_LLA[0]
    _assert_same_estimates(ds, cfg, estimates)


def test_ros2_round_trip_through_the_cli(run, cfg, estimates, tmp_path):
    """ROS 2 through `mlla import bag` with the default origin, the first valid fix: the
    fixes and the estimates are the run's, carried into ENU about that fix."""
    bag = write_bag(tmp_path / "drive_ros2", 2, run_streams(run, 2))
    res = mlla("import", "bag", str(bag), "--imu", "/imu", "--fix", "/fix", "--groundtruth", "/groundtruth",
               "--out", str(tmp_path / "run"))
    assert res.returncode == 0, res.stderr
    assert "ROS 2 bag" in res.stdout and "first valid fix on /fix" in res.stdout and "initial state     none" in res.stdout
    ds = load_dataset(tmp_path / "run")
    p0 = run.fixes[0].p_BinG_m
    lla0 = pymap3d.enu2geodetic(*p0, *ORIGIN_LLA)

    def to_frame(p):
        return np.column_stack(pymap3d.geodetic2enu(*pymap3d.enu2geodetic(p[:, 0], p[:, 1], p[:, 2], *ORIGIN_LLA), *lla0))

    assert np.abs(_positions(ds.fixes) - to_frame(_positions(run.fixes))).max() < 1e-4
    np.testing.assert_allclose(ds.fixes[0].p_BinG_m, 0.0, atol=1e-6)
    _assert_same_estimates(ds, cfg, estimates, to_frame)


def _write_euroc(folder, run) -> None:
    imu, gt, nav = run.imu, run.groundtruth, run.groundtruth_nav
    (folder / "mav0/imu0").mkdir(parents=True)
    (folder / "mav0/state_groundtruth_estimate0").mkdir()
    ns = stamps_ns(imu.t_s)
    rows = [f"{n}," + ",".join(repr(float(x)) for x in (*w, *a)) for n, w, a in zip(ns, imu.gyro_radps, imu.accel_mps2)]
    header = "#timestamp [ns],w_RS_S_x [rad s^-1],w_RS_S_y [rad s^-1],w_RS_S_z [rad s^-1],a_RS_S_x [m s^-2],a_RS_S_y [m s^-2],a_RS_S_z [m s^-2]"
    (folder / "mav0/imu0/data.csv").write_text("\n".join([header, *rows]) + "\n")
    (folder / "mav0/imu0/sensor.yaml").write_text(
        "%YAML:1.0\n#Default imu sensor yaml file\nsensor_type: imu\ncomment: VI-Sensor IMU (ADIS16448)\n"
        "T_BS:\n  cols: 4\n  rows: 4\n  data: [1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0,\n         0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0]\n"
        "rate_hz: 100\ngyroscope_noise_density: 1.0e-04\ngyroscope_random_walk: 2.0e-06\n"
        "accelerometer_noise_density: 1.0e-3\naccelerometer_random_walk: 1.0e-4\n"
    )
    cols = ["p_RS_R_x [m]", "p_RS_R_y [m]", "p_RS_R_z [m]", "q_RS_w []", "q_RS_x []", "q_RS_y []", "q_RS_z []",
            "v_RS_R_x [m s^-1]", "v_RS_R_y [m s^-1]", "v_RS_R_z [m s^-1]", "b_w_RS_S_x [rad s^-1]", "b_w_RS_S_y [rad s^-1]",
            "b_w_RS_S_z [rad s^-1]", "b_a_RS_S_x [m s^-2]", "b_a_RS_S_y [m s^-2]", "b_a_RS_S_z [m s^-2]"]
    values = np.column_stack([gt.p_BinG_m, gt.q_BtoG[:, [3, 0, 1, 2]], nav[:, 1:]])
    lines = ["#timestamp, " + ", ".join(cols)] + [f"{n}, " + ", ".join(repr(float(x)) for x in v) for n, v in zip(stamps_ns(gt.t_s), values)]
    (folder / "mav0/state_groundtruth_estimate0/data.csv").write_text("\n".join(lines) + "\n")


def test_euroc_round_trip(run, cfg, tmp_path):
    """A EuRoC folder (ns stamps, w before a, sensor.yaml behind %YAML:1.0, the estimate's
    ground truth with w-first quaternions): the IMU and ground truth come back, the start
    is the ground truth's first pose, and the EKF gives the run's own result from there."""
    _write_euroc(tmp_path / "MH_00", run)
    imported = read_euroc(tmp_path / "MH_00")
    assert "the start is known" in imported.format()
    ds = load_dataset(write_imported(imported, tmp_path / "run"))
    np.testing.assert_allclose(ds.imu.t_s, run.imu.t_s, atol=1e-9)
    np.testing.assert_allclose(ds.imu.accel_mps2, run.imu.accel_mps2, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(ds.imu.gyro_radps, run.imu.gyro_radps, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(ds.groundtruth.p_BinG_m, run.groundtruth.p_BinG_m, atol=1e-6)
    np.testing.assert_allclose(ds.groundtruth_nav, run.groundtruth_nav, atol=1e-6)
    np.testing.assert_allclose(ds.gravity_G, [0, 0, -9.81])
    assert ds.imu_calibration.rate_hz == 100 and ds.imu_calibration.gyro_noise_density == 1e-4
    x0 = ds.initial.state
    assert x0.t_s == pytest.approx(0.0, abs=1e-9)
    np.testing.assert_allclose(x0.p_BinG_m, run.groundtruth.p_BinG_m[0], atol=1e-6)
    np.testing.assert_allclose(x0.bias_gyro_radps, run.groundtruth_nav[0, 4:7], atol=1e-9)
    ref = run_ekf(dataclasses.replace(run, fixes=None, initial=ds.initial, gravity_G=ds.gravity_G), cfg, use_mlla=False)
    got = run_ekf(ds, cfg, use_mlla=False)
    assert np.abs(got.trajectory.p_BinG_m - ref.trajectory.p_BinG_m).max() < 1e-3


def test_fix_covariance_types_dropped_fixes_and_imu_gaps(tmp_path):
    """Each NavSatFix covariance type, fixes without a fix (one with NaN) dropped and
    counted, an IMU gap counted, all in the summary."""
    m = Messages(2)
    t_imu = np.concatenate([np.arange(0.0, 2.0, 0.01), np.arange(2.1, 4.0, 0.01)])  # a 0.11 s gap
    full = np.array([[2.0, 0.3, 0.1], [0.3, 3.0, 0.2], [0.1, 0.2, 4.0]])
    diag_only = np.diag([1.0, 2.0, 3.0]) + 0.5 * (np.ones((3, 3)) - np.eye(3))  # type 2: the diagonal is used
    cases = [(0, 0, np.zeros(9)), (0, 1, full), (0, 2, diag_only), (0, 3, full), (-1, 0, np.zeros(9)), (-1, 0, np.zeros(9))]
    fixes = []
    for k, (status, kind, cov) in enumerate(cases):
        n = int(stamps_ns([0.5 * k])[0])
        lla = (math.nan, math.nan, math.nan) if k == 5 else pymap3d.enu2geodetic(10.0 * k, 0.0, 0.0, *ORIGIN_LLA)
        fixes.append((n, m.fix(n, lla, cov, status=status, cov_type=kind)))
    bag = write_bag(tmp_path / "fixes", 2, {"/imu": still_imu(m, t_imu), "/fix": fixes})
    imported = read_bag(bag, BagTopics(imu="/imu", fix="/fix"), BagOptions(fix_sigma_m=2.0, origin_lla=ORIGIN_LLA))
    got = imported.dataset.fixes
    assert len(got) == 4 and imported.fixes_no_fix == 2 and imported.fixes_default_cov == 1
    np.testing.assert_allclose(got[0].cov_m2, 4.0 * np.eye(3))
    np.testing.assert_allclose(got[1].cov_m2, full)
    np.testing.assert_allclose(got[2].cov_m2, np.diag([1.0, 2.0, 3.0]))
    np.testing.assert_allclose(got[3].cov_m2, full)
    np.testing.assert_allclose(_positions(got)[:, 0], [0.0, 10.0, 20.0, 30.0], atol=1e-6)
    text = imported.format()
    assert "4 kept" in text and "dropped 2 (no fix)" in text and "1 with unknown covariance (sigma 2 m assumed)" in text
    assert "1 gaps" in text and "longest interval 110.0 ms" in text


def _expected_relative_cov(T0: gtsam.Pose3, C0: np.ndarray, T1: gtsam.Pose3, C1: np.ndarray) -> np.ndarray:
    """Numerical propagation: ROS pose errors (dp, dtheta about the parent's axes) of both
    poses -> the relative pose's right tangent error, through gtsam's Pose3."""
    T01 = T0.inverse().compose(T1)

    def perturbed(T, d):
        return gtsam.Pose3(gtsam.Rot3.Expmap(d[3:]).compose(T.rotation()), T.translation() + d[:3])

    def xi(d):
        return gtsam.Pose3.Logmap(T01.inverse().compose(perturbed(T0, d[:6]).inverse().compose(perturbed(T1, d[6:]))))

    h = 1e-6
    J = np.column_stack([(xi(h * e) - xi(-h * e)) / (2 * h) for e in np.eye(12)])
    C = np.zeros((12, 12))
    C[:6, :6], C[6:, 6:] = C0, C1
    return J @ C @ J.T


def test_odometry_relative_poses_and_transform_groundtruth(run, tmp_path):
    """nav_msgs/Odometry -> relative poses 1 s apart with the propagated covariance (checked
    numerically through gtsam), all-zero covariances -> the default; TransformStamped ->
    ground truth."""
    m = Messages(2)
    gt = run.groundtruth
    sel = gt.t_s <= 5.0
    rng = np.random.default_rng(0)
    covs = []
    for k in range(int(sel.sum())):
        A = rng.normal(size=(6, 6)) * 0.05
        covs.append(np.zeros((6, 6)) if k >= 30 else A @ A.T + 1e-3 * np.eye(6))  # from 3 s on: no covariance
    ns = stamps_ns(gt.t_s[sel])
    streams = {
        "/imu": still_imu(m, np.arange(0.0, 6.0, 0.01)),
        "/odom": [(int(n), m.odometry(int(n), gt.p_BinG_m[k], gt.q_BtoG[k], covs[k])) for k, n in enumerate(ns)],
        "/tf_truth": [(int(n), m.transform(int(n), gt.p_BinG_m[k], gt.q_BtoG[k])) for k, n in enumerate(ns)],
    }
    bag = write_bag(tmp_path / "odom", 2, streams)
    imported = read_bag(bag, BagTopics(imu="/imu", odom="/odom", groundtruth="/tf_truth"))
    vo = imported.dataset.vo
    np.testing.assert_allclose([(v.t0_s, v.t1_s) for v in vo], [(0, 1), (1, 2), (2, 3), (3, 4), (4, 5)], atol=1e-9)
    assert imported.vo_default_cov == 2
    pose = [gtsam.Pose3(gtsam.Rot3.Quaternion(q[3], *q[:3]), p) for p, q in zip(gt.p_BinG_m, gt.q_BtoG)]
    for v in vo:
        i, j = round(10 * v.t0_s), round(10 * v.t1_s)
        T01 = pose[i].inverse().compose(pose[j])
        np.testing.assert_allclose(v.p_B1inB0_m, T01.translation(), atol=1e-9)
        np.testing.assert_allclose(Rotation.from_quat(v.q_B1toB0).as_matrix(), T01.rotation().matrix(), atol=1e-9)
        if j < 30:
            np.testing.assert_allclose(v.cov, _expected_relative_cov(pose[i], covs[i], pose[j], covs[j]), rtol=1e-5, atol=1e-10)
        elif i >= 30:
            rot, trans = DEFAULT_ODOM_SIGMAS
            np.testing.assert_allclose(v.cov, np.diag([rot**2] * 3 + [trans**2] * 3))
    np.testing.assert_allclose(imported.dataset.groundtruth.p_BinG_m, gt.p_BinG_m[sel], atol=1e-12)
    assert "5 relative poses; 2 with unknown covariance" in imported.format()


# ---------------------------------------------------------------- bad input


def _bad_bag(tmp_path, case: str):
    """(bag, topics args, the fragments the one-line error must hold)."""
    m = Messages(1)
    t = np.arange(0.0, 3.0, 0.01)
    imu = still_imu(m, t)
    fix = [(int(n), m.fix(int(n), ORIGIN_LLA, np.eye(3))) for n in stamps_ns(np.arange(0.0, 3.0, 1.0))]
    args = ["--imu", "/imu", "--fix", "/fix"]
    if case == "garbage":
        bag = tmp_path / "garbage.bag"
        bag.write_bytes(np.random.default_rng(0).bytes(5000))
        return bag, args, ["garbage.bag", "cannot read the bag"]
    if case == "missing topic":
        return write_bag(tmp_path / "b.bag", 1, {"/imu": imu}), args, ["b.bag, topic /fix", "not in the bag"]
    if case == "time backwards":
        n_prev = imu[99][0]
        imu[100] = (imu[100][0], m.imu(n_prev - 5_000_000, [0.0, 0.0, 9.8], [0.0, 0.0, 0.0]))
        return write_bag(tmp_path / "b.bag", 1, {"/imu": imu, "/fix": fix}), args, ["topic /imu", "header.stamp", "message 100", "backwards"]
    if case == "nan":
        imu[42] = (imu[42][0], m.imu(imu[42][0], [0.0, math.nan, 9.8], [0.0, 0.0, 0.0]))
        return write_bag(tmp_path / "b.bag", 1, {"/imu": imu, "/fix": fix}), args, ["topic /imu", "linear_acceleration.y", "message 42", "not finite"]
    assert case == "no fix"
    fix = [(n, m.fix(n, (math.nan,) * 3, np.zeros(9), status=-1, cov_type=0)) for n, _ in fix]
    return write_bag(tmp_path / "b.bag", 1, {"/imu": imu, "/fix": fix}), args, ["topic /fix", "no valid fix on /fix"]


@pytest.mark.parametrize("case", ["garbage", "missing topic", "time backwards", "nan", "no fix"])
def test_bad_bag_is_one_line_and_no_run(tmp_path, case):
    bag, args, fragments = _bad_bag(tmp_path, case)
    out = tmp_path / "out" / "run"
    assert_one_line_error(mlla("import", "bag", str(bag), *args, "--out", str(out)), *fragments)
    assert not (tmp_path / "out").exists() or not any((tmp_path / "out").iterdir())


def test_bad_euroc_is_one_line_and_no_run(run, tmp_path):
    _write_euroc(tmp_path / "MH_00", run)
    imu_csv = tmp_path / "MH_00/mav0/imu0/data.csv"
    lines = imu_csv.read_text().splitlines()
    lines[7] = ",".join(lines[7].split(",")[:6] + ["nan"])
    imu_csv.write_text("\n".join(lines) + "\n")
    out = tmp_path / "out" / "run"
    assert_one_line_error(mlla("import", "euroc", str(tmp_path / "MH_00"), "--out", str(out)), "data.csv:8", "a_RS_S_z", "not finite")
    assert not (tmp_path / "out").exists() or not any((tmp_path / "out").iterdir())


@pytest.mark.parametrize("case", ["absent rate", "covariance type", "quaternion"])
def test_bad_messages_name_topic_message_and_field(tmp_path, case):
    m = Messages(2)
    imu = still_imu(m, np.arange(0.0, 2.0, 0.01))
    fix = [(int(n), m.fix(int(n), ORIGIN_LLA, np.eye(3))) for n in stamps_ns([0.0, 1.0])]
    gt = [(int(n), m.pose(int(n), [0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0])) for n in stamps_ns([0.0, 1.0])]
    if case == "absent rate":
        msg = imu[3][1]
        msg.angular_velocity_covariance[0] = -1.0
        fragments = ("topic /imu", "message 3", "angular_velocity_covariance", "no such measurement")
    elif case == "covariance type":
        fix[1] = (fix[1][0], m.fix(fix[1][0], ORIGIN_LLA, np.eye(3), cov_type=7))
        fragments = ("topic /fix", "message 1", "position_covariance_type", "7 is not 0, 1, 2 or 3")
    else:
        gt[1] = (gt[1][0], m.pose(gt[1][0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.5, 1.0]))
        fragments = ("topic /gt", "message 1", "orientation", "quaternion norm 1.11803")
    bag = write_bag(tmp_path / "bad", 2, {"/imu": imu, "/fix": fix, "/gt": gt})
    with pytest.raises(DataError) as err:
        read_bag(bag, BagTopics(imu="/imu", fix="/fix", groundtruth="/gt"))
    assert all(f in str(err.value) for f in fragments), str(err.value)
