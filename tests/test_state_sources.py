"""State sources (``estimators.state_sources``): a run's ``streams/NAME.csv`` read and
refused as the run format says, the wheel odometer's model, and both estimators using it:
better with it, refusing slips, re-acquiring after a wrong start."""

from __future__ import annotations

from dataclasses import replace

import gtsam
import numpy as np
import pytest

from mlla_graph import DataError
from mlla_graph.config import Config, StateSourceConfig, config_from_dict
from mlla_graph.data.dataset import load_dataset, write_dataset
from mlla_graph.data.summary import summarize
from mlla_graph.estimators.ekf import run_ekf
from mlla_graph.estimators.graph import factors as F
from mlla_graph.estimators.graph.online import run_online
from mlla_graph.estimators.sources import FixJudge
from mlla_graph.estimators.state_sources import SOURCES, run_sources
from mlla_graph.eval.metrics import position_errors
from mlla_graph.geometry import exp_so3, quat_to_matrix
from mlla_graph.types import Stream
from tests.test_cli import assert_one_line_error, mlla

WHEEL_COLUMNS = ("t", "vx", "vy", "vz", "sx", "sy", "sz")


def wheel_stream(ds, rate_hz: float = 10.0, sigma: float = 0.02, seed: int = 0, slip: np.ndarray | None = None) -> Stream:
    """A wheel odometer from the truth: body velocity at ``rate_hz`` at most (the truth's
    samples; 5 Hz on the paper run) with white noise
    ``sigma`` [m/s] (stated as such), ``slip`` [m/s] added forward where given."""
    gt, nav = ds.groundtruth, ds.groundtruth_nav
    step = max(1, int(round(1.0 / (rate_hz * np.median(np.diff(gt.t_s))))))
    idx = np.arange(0, len(gt.t_s), step)
    R = quat_to_matrix(gt.q_BtoG[idx])
    v_B = np.einsum("nji,nj->ni", R, nav[idx, 1:4])
    v_B += np.random.default_rng(seed).normal(0.0, sigma, v_B.shape)
    if slip is not None:
        v_B[:, 0] += slip[: len(idx)]
    values = np.column_stack([gt.t_s[idx], v_B, np.full((len(idx), 3), sigma)])
    return Stream(WHEEL_COLUMNS, values)


def _cfg(**sources) -> Config:
    return config_from_dict({"sources": sources}) if sources else Config()


def _rmse(res, ds) -> float:
    return float(np.sqrt(np.mean(np.sum(position_errors(res, ds.groundtruth) ** 2, axis=1))))


# ---------------------------------------------------------------- the run format


def test_streams_round_trip_and_refuse_bad_files(paper, tmp_path):
    ds = replace(paper.dataset, streams={"wheel": wheel_stream(paper.dataset)})
    back = load_dataset(write_dataset(ds, tmp_path / "run"))
    assert back.streams["wheel"].columns == WHEEL_COLUMNS
    assert f"stream wheel      {len(ds.streams['wheel'].t_s)} samples" in summarize(back).format()
    np.testing.assert_allclose(back.streams["wheel"].values, ds.streams["wheel"].values, rtol=1e-11, atol=1e-12)
    path = tmp_path / "run" / "streams" / "wheel.csv"
    good = path.read_text().splitlines()
    for lines, fragment in (
        (["x,vx"] + good[1:], "the first column must be 't'"),
        (good[:3] + [good[2]] + good[3:], "time goes backwards or repeats"),
        (good[:2] + [good[2].replace(good[2].split(",")[1], "nan", 1)] + good[3:], "not finite"),
    ):
        path.write_text("\n".join(lines) + "\n")
        with pytest.raises(DataError, match=fragment) as err:
            load_dataset(tmp_path / "run")
        assert "streams/wheel.csv" in str(err.value)
    path.write_text("\n".join(good) + "\n")
    (tmp_path / "run" / "streams" / "Bad-Name.csv").write_text("t\n0\n")
    with pytest.raises(DataError, match="a stream's name"):
        load_dataset(tmp_path / "run")


def test_a_stream_no_source_reads_or_with_the_wrong_columns_is_refused(paper, tmp_path):
    ds = paper.dataset
    run = write_dataset(replace(ds, frames=None, streams={"odometer": wheel_stream(ds)}), tmp_path / "run")
    assert_one_line_error(mlla("ekf", str(run), "--mlla", "off", "--out", str(tmp_path / "out")),
                          "streams/odometer.csv", "no measurement source reads a stream named 'odometer'", "wheel")
    assert not (tmp_path / "out").exists()
    s = wheel_stream(ds)
    for stream, fragment, line in (
        (Stream(WHEEL_COLUMNS[:4], s.values[:, :4]), "expected the columns t,vx,vy,vz,sx,sy,sz", 1),
        (Stream(WHEEL_COLUMNS, np.where(np.arange(7) == 5, -1.0, s.values)), "field 'sy': a sigma must be positive", 2),
    ):
        with pytest.raises(DataError, match=fragment) as err:
            run_sources(replace(ds, streams={"wheel": stream}), Config())
        assert f"wheel.csv:{line}:" in str(err.value)


def test_every_source_has_its_config_block():
    for name, cls in SOURCES.items():
        assert cls.name == name
        assert isinstance(getattr(Config().sources, name), StateSourceConfig)
    off = run_sources(replace_streams(), _cfg(wheel={"enabled": False}))
    assert off == []


def replace_streams():
    from tests.test_dataset import small_dataset

    ds = small_dataset()
    return replace(ds, streams={"wheel": Stream(WHEEL_COLUMNS, np.array([[0.0, 1, 0, 0, 0.1, 0.1, 0.1]]))})


# ---------------------------------------------------------------- the model


def test_wheel_jacobian_matches_numerical_and_the_graph_factor_agrees():
    rng = np.random.default_rng(3)
    R, p, v = exp_so3(rng.normal(size=3)), rng.normal(size=3), np.array([0.9, -0.2, 0.05])
    z = R.T @ v + 0.01 * rng.normal(size=3)
    src = SOURCES["wheel"](Stream(WHEEL_COLUMNS, np.array([[0.0, *z, 0.02, 0.03, 0.04]])), StateSourceConfig(), "w.csv")
    obs = src.observe(0, R, p, v)
    np.testing.assert_allclose(obs.r, z - R.T @ v)
    np.testing.assert_allclose(obs.cov, np.diag([0.02, 0.03, 0.04]) ** 2)
    num = np.zeros((3, 9))
    for k in range(9):
        d = np.zeros(9)
        d[k] = 1e-6
        hi = src.observe(0, exp_so3(d[:3]) @ R, p + d[3:6], v + d[6:]).r
        lo = src.observe(0, exp_so3(-d[:3]) @ R, p - d[3:6], v - d[6:]).r
        num[:, k] = -(hi - lo) / 2e-6  # r = z - h: dr/dx = -J
    np.testing.assert_allclose(obs.J, num, atol=1e-7)
    factor = F.state_factor(lambda R_, p_, v_: src.observe(0, R_, p_, v_), obs.cov, None, 1, 2)
    values = gtsam.Values()
    values.insert(1, gtsam.Pose3(gtsam.Rot3(R), p))
    values.insert(2, v)
    np.testing.assert_allclose(factor.unwhitenedError(values), -obs.r)
    lin = factor.linearize(values)
    A, _ = lin.jacobian()
    xi = np.concatenate([rng.normal(size=6) * 1e-6, rng.normal(size=3) * 1e-6])
    moved = gtsam.Values()
    moved.insert(1, values.atPose3(1).retract(xi[:6]))
    moved.insert(2, v + xi[6:])
    whitened_step = np.linalg.cholesky(np.linalg.inv(obs.cov)).T  # GTSAM whitens with R^-T
    predicted = factor.unwhitenedError(values) + np.linalg.solve(whitened_step, A @ xi)
    np.testing.assert_allclose(factor.unwhitenedError(moved), predicted, atol=1e-10)


def test_judge_reacquires_a_velocity_with_offset_and_drift_terms():
    judge = FixJudge(StateSourceConfig(gate_probability=0.99, reacquire_after=4), terms=2)
    cov, S = np.eye(3) * 0.01, np.eye(3) * 0.011
    verdicts = [judge.judge(t, np.array([0.5 + 0.01 * t, 0.0, 0.0]), cov, S) for t in range(4)]
    assert [v.accepted for v in verdicts] == [False, False, False, True] and verdicts[-1].reacquired == (0, 1, 2)
    scattered = FixJudge(StateSourceConfig(gate_probability=0.99, reacquire_after=4), terms=2)
    outs = [scattered.judge(t, np.array([0.5 * (-1) ** t, 0.3 * t % 0.7, 0.0]), cov, S) for t in range(8)]
    assert not any(v.accepted for v in outs) and scattered.n_reacquisitions == 0


# ---------------------------------------------------------------- in the estimators


@pytest.fixture(scope="module")
def vins_run(paper):
    """The paper run without frames (IMU + VO: the VINS baseline) and its wheel stream."""
    ds = replace(paper.dataset, frames=None)
    return ds, wheel_stream(ds)


def test_the_ekf_with_a_wheel_odometer_drifts_less_and_refuses_slips(vins_run):
    """Seed 0, IMU + VO: RMSE 1.14 m without, 0.32 m with the wheel (1216 of 1221 samples
    accepted); with 76 slips of 0.4 m/s 81 refused, 0.35 m."""
    ds, wheel = vins_run
    base = run_ekf(ds, Config(), use_mlla=False)
    with_wheel = run_ekf(replace(ds, streams={"wheel": wheel}), Config(), use_mlla=False)
    n = len(wheel.t_s)
    assert with_wheel.health["wheel_accepted"] >= 0.97 * n
    assert _rmse(with_wheel, ds) < 0.6 * _rmse(base, ds)
    slip = np.zeros(n)
    slipping = np.random.default_rng(5).random(n) < 0.05
    slip[slipping] = 0.4  # 20 sigma: the wheels spin
    slipped = run_ekf(replace(ds, streams={"wheel": wheel_stream(ds, slip=slip)}), Config(), use_mlla=False)
    assert slipped.health["wheel_refused"] >= 0.95 * slipping.sum()
    assert slipped.health["wheel_refused"] <= slipping.sum() + 0.03 * n
    assert _rmse(slipped, ds) < 1.2 * _rmse(with_wheel, ds)


def test_the_ekf_re_acquires_the_wheel_after_a_wrong_start(vins_run):
    """A start 0.5 m/s off with a stated sigma of 1 mm/s, no VO: the wheel's samples are
    refused, agree with one another, and the filter re-acquires (2 re-acquisitions, the
    last velocity 6 mm/s off); never re-acquiring, it accepts 24 of 1221 (224 m RMSE)."""
    ds, wheel = vins_run
    s = ds.initial.state
    wrong = replace(ds.initial, state=replace(s, v_BinG_mps=s.v_BinG_mps + np.array([0.4, -0.3, 0.0])),
                    sigma_vel_mps=np.full(3, 1e-3))
    cfg = config_from_dict({"ekf": {"use_vo": False}})
    res = run_ekf(replace(ds, initial=wrong, streams={"wheel": wheel}), cfg, use_mlla=False)
    assert res.health["wheel_n_reacquisitions"] == 2
    assert res.health["wheel_refusing_at_end"] == 0
    v_err = np.linalg.norm(res.trajectory.v_BinG_mps[-1] - ds.groundtruth_nav[-1, 1:4])
    assert v_err < 0.015
    never = config_from_dict({"ekf": {"use_vo": False}, "sources": {"wheel": {"reacquire_after": 0}}})
    stuck = run_ekf(replace(ds, initial=wrong, streams={"wheel": wheel}), never, use_mlla=False)
    assert stuck.health["wheel_accepted"] < 50 and len(wheel.t_s) > 1000


def test_the_graph_with_a_wheel_odometer_drifts_less(vins_run):
    """The online graph, IMU + VO: RMSE 1.28 m without, 0.33 m with one wheel sample per
    keyframe (245 accepted)."""
    ds, wheel = vins_run
    base = run_online(ds, Config(), mlla_mode="off")
    with_wheel = run_online(replace(ds, streams={"wheel": wheel}), Config(), mlla_mode="off")
    judged = with_wheel.health["wheel_accepted"] + with_wheel.health["wheel_refused"]
    assert judged >= 200 and with_wheel.health["wheel_accepted"] >= 0.97 * judged  # one sample per keyframe
    assert _rmse(with_wheel, ds) < 0.6 * _rmse(base, ds)


# ---------------------------------------------------------------- the simulated odometer


def test_the_simulated_wheel_is_the_truth_plus_its_stated_noise_and_slips(paper):
    from mlla_graph.sim.scenario import simulate

    sim = simulate(config_from_dict({"wheel": {"enabled": True, "slip_fraction": 0.1}}), 0)
    w = sim.dataset.streams["wheel"]
    assert w.columns == WHEEL_COLUMNS and len(w.t_s) == int(round((sim.motion.t_end - sim.motion.t_start) * 10)) + 1
    truth = sim.motion.rotation(w.t_s).inv().apply(sim.motion.velocity(w.t_s))
    err = w.values[:, 1:4] - truth
    slipped = err[:, 0] > 0.1  # slips are >= 0.1 m/s, white errors 5 sigma below that
    assert 0.08 < slipped.mean() < 0.12
    assert np.all(err[slipped, 0] < 0.5 + 0.1)
    np.testing.assert_allclose(err[~slipped].std(axis=0), 0.02, rtol=0.1)
    np.testing.assert_array_equal(w.values[:, 4:], 0.02)
    assert paper.dataset.streams is None  # off by default, and its own random stream:
    np.testing.assert_array_equal(paper.dataset.imu.accel_mps2, sim.dataset.imu.accel_mps2)
    assert [len(f.detections) for f in paper.dataset.frames] == [len(f.detections) for f in sim.dataset.frames]
