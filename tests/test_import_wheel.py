"""mlla import bag --wheel: a nav_msgs/Odometry twist as streams/wheel.csv. A synthetic bag
whose twist is a known body velocity stated in a rotated child frame, with a known
covariance (then none): the velocity and sigmas come back in B, the default sigmas are
counted, bad twists are one-line errors naming the topic, message and field."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mlla_graph import DataError
from mlla_graph.config import Config
from mlla_graph.data.dataset import load_dataset
from mlla_graph.data.importers import BagOptions, BagTopics, read_bag, write_imported
from mlla_graph.data.importers.bag import DEFAULT_WHEEL_SIGMAS_MPS
from mlla_graph.estimators.state_sources import run_sources
from mlla_graph.estimators.state_sources.wheel import WheelOdometer
from tests.bags import Messages, stamps_ns, still_imu, write_bag
from tests.test_cli import assert_one_line_error, mlla

R_WTOB = Rotation.from_euler("ZYX", [35.0, -12.0, 8.0], degrees=True).as_matrix()  # the child frame's axes -> B
Q_WTOB = tuple(float(x) for x in Rotation.from_matrix(R_WTOB).as_quat())
# The twist covariance in B, sigmas 0.04, 0.1, 0.2 m/s; the bag states it in the child frame.
C_B = np.array([[0.0016, 0.0003, 0.0], [0.0003, 0.01, 0.0004], [0.0, 0.0004, 0.04]])
T_IMU0 = 0.1  # the IMU starts after the first wheel message: that one has t < 0
T_WHEEL = 0.05 + 0.1 * np.arange(20)  # recorder times of the odometry [s]
N_STATED = 15  # messages 15 .. 19 state no twist covariance


def _v_body(t: float) -> np.ndarray:
    return np.array([0.8 + 0.1 * t, 0.03, -0.02])


def _odometry(m: Messages, k: int, ns: int | None = None):
    """Message k: at 1 m/s along x (the pose, for --odom), the twist _v_body in the child frame
    and a yaw rate of 0.2 rad/s (no lever arm is added: the wheel stream is _v_body)."""
    t = T_WHEEL[k]
    cov = np.zeros((6, 6))
    if k < N_STATED:
        cov[:3, :3] = R_WTOB.T @ C_B @ R_WTOB
    cov[3:, 3:] = 0.3 * np.eye(3)  # the angular block, always stated, is not read
    n = int(stamps_ns([t])[0]) if ns is None else ns
    return n, m.odometry(n, [t, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0], 1e-4 * np.eye(6), linear=R_WTOB.T @ _v_body(t),
                         angular=[0.0, 0.0, 0.2], twist_cov=cov)


def _wheel_bag(path, version: int, edit=None):
    """/imu at 100 Hz from T_IMU0, /odom at 10 Hz; ``edit(m, odom)`` changes the messages."""
    m = Messages(version)
    odom = [_odometry(m, k) for k in range(len(T_WHEEL))]
    if edit is not None:
        edit(m, odom)
    return write_bag(path, version, {"/imu": still_imu(m, np.arange(T_IMU0, 2.5, 0.01)), "/odom": odom})


def _assert_wheel_stream(ds) -> None:
    """The run's wheel stream: the known velocity and sigmas in B, at the IMU's time origin."""
    w = ds.streams["wheel"]
    assert w.columns == ("t", *WheelOdometer.columns) == ("t", "vx", "vy", "vz", "sx", "sy", "sz")
    np.testing.assert_allclose(w.t_s, T_WHEEL - T_IMU0, rtol=0, atol=1e-9)
    np.testing.assert_allclose(w.values[:, 1:4], [_v_body(t) for t in T_WHEEL], rtol=0, atol=1e-9)
    np.testing.assert_allclose(w.values[:N_STATED, 4:7], np.broadcast_to([0.04, 0.1, 0.2], (N_STATED, 3)), rtol=0, atol=1e-9)
    assert DEFAULT_WHEEL_SIGMAS_MPS == (0.05, 0.05, 0.05)  # docs/recorded-data.md
    np.testing.assert_allclose(w.values[N_STATED:, 4:7], np.full((5, 3), 0.05), rtol=0, atol=1e-12)


@pytest.mark.parametrize("version", [1, 2])
def test_wheel_velocity_and_sigmas_rotated_into_b(tmp_path, version):
    bag = _wheel_bag(tmp_path / ("drive.bag" if version == 1 else "drive"), version)
    imported = read_bag(bag, BagTopics(imu="/imu", wheel="/odom"), BagOptions(wheel_to_body=Q_WTOB))
    assert imported.wheel_from == "/odom" and imported.wheel_default_sigma == 5
    assert imported.time_origin_ns == stamps_ns([T_IMU0])[0]
    run = write_imported(imported, tmp_path / "run")
    assert (run / "streams" / "wheel.csv").read_text().splitlines()[0] == "t,vx,vy,vz,sx,sy,sz"
    ds = load_dataset(run)
    _assert_wheel_stream(ds)
    assert ds.vo is None
    assert [type(s) for s in run_sources(ds, Config())] == [WheelOdometer]
    text = imported.format()
    assert "wheel             /odom: 20 samples (10.0 Hz); 5 with unknown covariance (default sigma assumed)" in text, text


def test_the_default_rotation_is_the_identity(tmp_path):
    """Without --wheel-to-body the child frame is B: the twist as recorded, and the sigmas of
    its own diagonal (C_B turned into the child frame: 0.0792, 0.0861, 0.1947 m/s)."""
    imported = read_bag(_wheel_bag(tmp_path / "drive", 2), BagTopics(imu="/imu", wheel="/odom"))
    w = imported.dataset.streams["wheel"]
    np.testing.assert_allclose(w.values[:, 1:4], [R_WTOB.T @ _v_body(t) for t in T_WHEEL], rtol=0, atol=1e-12)
    C_W = R_WTOB.T @ C_B @ R_WTOB
    np.testing.assert_allclose(w.values[0, 4:7], np.sqrt(np.diag(C_W)), rtol=0, atol=1e-12)
    np.testing.assert_allclose(w.values[0, 4:7], [0.0792, 0.0861, 0.1947], rtol=0, atol=5e-5)


def test_the_same_topic_as_odom_and_wheel_through_the_cli(tmp_path):
    """`mlla import bag --odom /odom --wheel /odom --wheel-to-body ...`: the poses as one
    relative pose (0.05 s to 1.05 s, 1 m along x) and the twist as the wheel stream."""
    bag = _wheel_bag(tmp_path / "drive", 2)
    res = mlla("import", "bag", str(bag), "--imu", "/imu", "--odom", "/odom", "--wheel", "/odom",
               "--wheel-to-body", ",".join(repr(x) for x in Q_WTOB), "--out", str(tmp_path / "run"))
    assert res.returncode == 0, res.stderr
    assert "wheel             /odom: 20 samples" in res.stdout and "odometry          /odom: 1 relative poses" in res.stdout
    ds = load_dataset(tmp_path / "run")
    _assert_wheel_stream(ds)
    assert len(ds.vo) == 1
    np.testing.assert_allclose([ds.vo[0].t0_s, ds.vo[0].t1_s], [0.05 - T_IMU0, 1.05 - T_IMU0], atol=1e-6)
    np.testing.assert_allclose(ds.vo[0].p_B1inB0_m, [1.0, 0.0, 0.0], atol=1e-9)


def _nan_velocity(m, odom):
    odom[7][1].twist.twist.linear.y = float("nan")


def _nan_covariance(m, odom):
    odom[3][1].twist.covariance[7] = float("nan")


def _not_positive_definite(m, odom):
    c = np.zeros((6, 6))
    c[:3, :3] = np.diag([0.01, 0.0, 0.01])  # no sigma along y
    odom[4][1].twist.covariance[:] = c.ravel()


def _repeated_stamp(m, odom):
    odom[6] = _odometry(m, 6, ns=odom[5][0])


@pytest.mark.parametrize("edit, fragments", [
    (_nan_velocity, ("topic /odom", "message 7", "field 'twist.twist.linear.y'", "nan is not finite")),
    (_nan_covariance, ("topic /odom", "message 3", "field 'twist.covariance'", "nan is not finite")),
    (_not_positive_definite, ("topic /odom", "message 4", "field 'twist.covariance'", "not positive definite")),
    (_repeated_stamp, ("topic /odom", "message 6", "field 'header.stamp'", "backwards or repeats")),
], ids=["nan velocity", "nan covariance", "not positive definite", "repeated stamp"])
def test_bad_twists_name_topic_message_and_field(tmp_path, edit, fragments):
    bag = _wheel_bag(tmp_path / "bad", 2, edit)
    with pytest.raises(DataError) as err:
        read_bag(bag, BagTopics(imu="/imu", wheel="/odom"), BagOptions(wheel_to_body=Q_WTOB))
    assert all(f in str(err.value) for f in fragments), str(err.value)
    assert "bad, topic /odom" in str(err.value)


@pytest.mark.parametrize("args, fragments", [
    (["--wheel", "/imu"], ["topic /imu", "is sensor_msgs/msg/Imu, expected nav_msgs/msg/Odometry for --wheel"]),
    (["--wheel", "/odom", "--wheel-to-body", "0,0,0.5,1"], ["wheel-to-body (0.0, 0.0, 0.5, 1.0): expected a unit quaternion"]),
    (["--wheel", "/odom", "--wheel-to-body", "0,0,1"], ["--wheel-to-body: expected 4 comma-separated numbers, got '0,0,1'"]),
], ids=["not odometry", "not a unit quaternion", "three numbers"])
def test_bad_wheel_options_are_one_line_exit_2_and_no_run(tmp_path, args, fragments):
    bag = _wheel_bag(tmp_path / "drive.bag", 1)
    out = tmp_path / "out" / "run"
    assert_one_line_error(mlla("import", "bag", str(bag), "--imu", "/imu", *args, "--out", str(out)), *fragments)
    assert not (tmp_path / "out").exists() or not any((tmp_path / "out").iterdir())
