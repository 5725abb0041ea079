"""Truth motion: the commanded traverse (length, duration, smoothness, terrain following)
and TUM input/output."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import simpson
from scipy.spatial.transform import Rotation

from mlla_graph import ConfigError, DataError
from mlla_graph.config import TrajectoryConfig
from mlla_graph.sim.trajectory import (
    TruthMotion,
    arc_length_profile,
    commanded_motion,
    footprint_terrain,
    tum_motion,
)
from mlla_graph.data.tum import read_tum, write_tum
from mlla_graph.types import Trajectory
from tests.analytic import SineTerrain


class FlatTerrain:
    def height(self, x, y):
        return np.zeros(np.shape(x))

    def gradient(self, x, y):
        return np.zeros(np.shape(x)), np.zeros(np.shape(x))


@pytest.fixture(scope="module")
def motion() -> TruthMotion:
    return commanded_motion(TrajectoryConfig(), SineTerrain())


def _dense(motion, n=100_001):
    return np.linspace(motion.t_start, motion.t_end, n)


def test_commanded_length_and_duration(motion):
    cfg = TrajectoryConfig()
    t = _dense(motion)
    length = simpson(np.linalg.norm(motion.velocity(t)[:, :2], axis=1), x=t)
    assert abs(length - 241.0) < 0.5
    assert motion.t_start == 0.0
    assert motion.t_end == pytest.approx(cfg.length_m / cfg.speed_mps + cfg.ramp_s)  # 244 s
    np.testing.assert_allclose(motion.position(0.0)[0, :2], cfg.waypoints_m[0], atol=1e-9)


def test_commanded_speed_profile(motion):
    speed = np.linalg.norm(motion.velocity(np.array([0.0, 1.5, 3.0, 120.0, 241.0, 244.0])), axis=1)
    np.testing.assert_allclose(speed[[0, 5]], 0.0, atol=1e-9)  # starts and stops at rest
    # Mid-ramp the quintic smoothstep gives half the commanded 1 m/s horizontally; the sine terrain's slope adds 1 %.
    assert np.linalg.norm(motion.velocity(np.array([1.5]))[0, :2]) == pytest.approx(0.5, abs=1e-6)
    assert speed[1] == pytest.approx(0.5066, abs=1e-3)
    np.testing.assert_allclose(speed[[2, 3, 4]], 1.0, atol=0.03)  # cruise (plus the climb)
    np.testing.assert_allclose(motion.acceleration(np.array([0.0, 244.0])), 0.0, atol=1e-8)
    np.testing.assert_allclose(motion.angular_rate_B(np.array([0.0, 244.0])), 0.0, atol=1e-5)


def test_arc_length_profile_is_smooth_and_reaches_the_length():
    t = np.linspace(0, 244, 244_001)
    s = arc_length_profile(t, 241.0, 1.0, 3.0)
    assert s[0] == 0.0 and s[-1] == pytest.approx(241.0, abs=1e-12)
    v = np.gradient(s, t)
    assert np.all(np.diff(s) >= 0) and v.max() == pytest.approx(1.0, abs=1e-6)
    a = np.gradient(v, t)
    # acceleration continuous at the ramp joints: steps of 1 ms change it by at most
    # jerk * 1 ms (peak jerk 5.77 v / ramp^2 = 0.64 m/s^3); a jump would be ~0.3 m/s^2
    assert np.abs(np.diff(a)).max() < 1e-3


def test_velocity_and_acceleration_match_finite_differences(motion):
    t = np.random.default_rng(3).uniform(1.0, 243.0, 200)
    h = 1e-4
    np.testing.assert_allclose(
        motion.velocity(t), (motion.position(t + h) - motion.position(t - h)) / (2 * h), atol=1e-6
    )
    np.testing.assert_allclose(
        motion.acceleration(t), (motion.velocity(t + h) - motion.velocity(t - h)) / (2 * h), atol=1e-6
    )


def test_angular_rate_is_body_frame_and_matches_finite_differences(motion):
    t = np.random.default_rng(4).uniform(1.0, 243.0, 200)
    h = 1e-4
    R_minus, R_plus = motion.rotation(t - h), motion.rotation(t + h)
    omega_B_fd = (R_minus.inv() * R_plus).as_rotvec() / (2 * h)  # R^T dR/dt
    omega_G_fd = (R_plus * R_minus.inv()).as_rotvec() / (2 * h)
    w = motion.angular_rate_B(t)
    np.testing.assert_allclose(w, omega_B_fd, atol=1e-7)
    np.testing.assert_allclose(motion.rotation(t).apply(w), omega_G_fd, atol=1e-7)
    assert np.abs(w).max() > 1e-2  # the check is not vacuous


def test_c2_continuity_across_knots(motion):
    knots = motion.knot_times[1:-1]
    eps = 1e-7
    for f, tol in ((motion.acceleration, 1e-6), (motion.angular_rate_B, 1e-7)):
        jump = np.abs(f(knots + eps) - f(knots - eps)).max()
        assert jump < tol
    # one-sided finite differences of the velocity agree on both sides of every knot
    h = 1e-5
    v_knot = motion.velocity(knots)
    a_left = (v_knot - motion.velocity(knots - h)) / h
    a_right = (motion.velocity(knots + h) - v_knot) / h
    assert np.abs(a_right - a_left).max() < 1e-4


def test_body_follows_terrain_and_heading(motion):
    cfg = TrajectoryConfig()
    t = motion.knot_times
    p = motion.position(t)
    h, grad = footprint_terrain(SineTerrain(), p[:, :2], cfg.terrain_filter_m, cfg.terrain_filter_samples)
    np.testing.assert_allclose(p[:, 2], h + cfg.body_height_m, atol=1e-9)
    R = motion.rotation(t).as_matrix()
    normal = np.column_stack([-grad, np.ones(len(t))])
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    np.testing.assert_allclose(R[:, :, 2], normal, atol=1e-9)
    # the rover drives along body x: lateral and vertical body velocity are tiny
    cruise = (t > 3) & (t < 241)
    v_B = np.einsum("nji,nj->ni", R[cruise], motion.velocity(t[cruise]))
    assert np.abs(v_B[:, 1:]).max() < 1e-3
    assert v_B[:, 0].min() > 0.99
    # the terrain is not flat along the path: pitch and roll really change
    assert np.degrees(np.arccos(normal[:, 2])).max() > 3.0


def test_flat_terrain_sits_at_body_height():
    m = commanded_motion(TrajectoryConfig(), FlatTerrain())
    t = _dense(m, 2001)
    np.testing.assert_allclose(m.position(t)[:, 2], 0.8, atol=1e-9)
    np.testing.assert_allclose(m.rotation(t).as_matrix()[:, :, 2], np.tile([0, 0, 1.0], (len(t), 1)), atol=1e-9)


def test_ramps_longer_than_the_path_are_a_config_error():
    with pytest.raises(ConfigError, match="ramp_s"):
        commanded_motion(TrajectoryConfig(length_m=2.0, ramp_s=3.0), FlatTerrain())


def test_times_outside_the_motion_are_rejected(motion):
    with pytest.raises(ValueError, match="outside"):
        motion.position(np.array([244.5]))


def test_trajectory_sampling(motion):
    tr = motion.trajectory(np.array([0.0, 10.0, 20.0]))
    assert isinstance(tr, Trajectory) and len(tr) == 3
    assert np.all(tr.q_BtoG[:, 3] >= 0)
    np.testing.assert_allclose(np.linalg.norm(tr.q_BtoG, axis=1), 1.0)
    np.testing.assert_allclose(tr.v_BinG_mps, motion.velocity(tr.t_s))
    x = motion.nav_state(10.0)
    np.testing.assert_allclose(x.p_BinG_m, tr.p_BinG_m[1])


# --- TUM -------------------------------------------------------------------------------


def _tum_traj(n=50):
    t = np.linspace(0.0, 4.9, n)
    p = np.column_stack([np.cos(0.5 * t), np.sin(0.5 * t), 0.1 * t])
    q = Rotation.from_euler("zyx", np.column_stack([0.5 * t, 0.02 * np.sin(t), 0.01 * t])).as_quat()
    return Trajectory(t_s=t, p_BinG_m=p, q_BtoG=q)


def test_write_read_round_trip_and_deterministic_bytes(tmp_path):
    traj = _tum_traj()
    a, b = tmp_path / "a.tum", tmp_path / "b.tum"
    write_tum(a, traj)
    write_tum(b, traj)
    assert a.read_bytes() == b.read_bytes()
    lines = a.read_text().splitlines()
    assert lines[0].startswith("#") and len(lines) == 51
    assert lines[1] == "0.000000000 1.000000 0.000000 0.000000 0.000000000 0.000000000 0.000000000 1.000000000"
    back = read_tum(a)
    np.testing.assert_allclose(back.t_s, traj.t_s, atol=1e-9)
    np.testing.assert_allclose(back.p_BinG_m, traj.p_BinG_m, atol=1e-6)
    angle = (Rotation.from_quat(back.q_BtoG).inv() * Rotation.from_quat(traj.q_BtoG)).magnitude()
    assert angle.max() < 1e-8


def test_tum_motion_passes_through_the_poses(tmp_path):
    traj = _tum_traj()
    path = tmp_path / "run.tum"
    text = "# recorded run\n\n" + "\n".join(
        " ".join(f"{v:.12f}" for v in (t, *p, *q)) + ("  # comment" if i == 3 else "")
        for i, (t, p, q) in enumerate(zip(traj.t_s, traj.p_BinG_m, traj.q_BtoG))
    )
    path.write_text(text + "\n")
    m = tum_motion(path)
    assert (m.t_start, m.t_end) == (0.0, 4.9)
    np.testing.assert_allclose(m.position(traj.t_s), traj.p_BinG_m, atol=1e-9)
    angle = (m.rotation(traj.t_s).inv() * Rotation.from_quat(traj.q_BtoG)).magnitude()
    assert angle.max() < 1e-9


GOOD = "0.0 0 0 0 0 0 0 1\n0.1 0.1 0 0 0 0 0 1\n"


@pytest.mark.parametrize(
    "bad_line, line_no, fragment",
    [
        ("0.2 0.2 0 nan 0 0 0 1", 3, "field 'z'"),
        ("0.05 0.2 0 0 0 0 0 1", 3, "field 't'"),
        ("0.2 0.2 0 0 0 0 1", 3, "8 columns"),
        ("0.2 0.2 0 0 0 0 0 1 7", 3, "8 columns"),
        ("0.2 abc 0 0 0 0 0 1", 3, "field 'x'"),
        ("0.2 0.2 0 0 0 0 0 0.5", 3, "quaternion norm"),
        ("0.1 0.2 0 0 0 0 0 1", 3, "does not increase"),
    ],
)
def test_tum_errors_name_file_line_and_field(tmp_path, bad_line, line_no, fragment):
    path = tmp_path / "broken_run.tum"
    path.write_text(GOOD + bad_line + "\n")
    with pytest.raises(DataError) as err:
        read_tum(path)
    msg = str(err.value)
    assert f"broken_run.tum:{line_no}:" in msg and fragment in msg


def test_tum_too_short_or_missing(tmp_path):
    path = tmp_path / "short.tum"
    path.write_text(GOOD)
    with pytest.raises(DataError, match="short.tum.*at least 6 poses"):
        tum_motion(path)
    with pytest.raises(DataError, match="missing.tum"):
        read_tum(tmp_path / "missing.tum")
