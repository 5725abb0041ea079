"""Monte Carlo campaigns at scale: the results database, resuming after SIGKILL, the Dask
executor, the report, the sweep, the Cramer-Rao bound, and bad input at the CLI.

A short scenario (30 m traverse, ~1 s to simulate) keeps the campaigns small."""

from __future__ import annotations

import json
import os
import signal
import sqlite3
import subprocess
import sys
import time

import gtsam
import numpy as np
import pytest
import yaml

from mlla_graph import ConfigError, DataError
from mlla_graph.config import Config, config_from_dict
from mlla_graph.eval.crb import marginal_covariances
from mlla_graph.eval.experiments import CRB, TIMING_KEYS, canonical_json, config_hash, run_campaign, with_value
from mlla_graph.eval.report import write_report
from mlla_graph.eval.store import CampaignMeta, open_campaign, open_results
from tests.test_cli import assert_one_line_error, mlla

SHORT = {"trajectory": {"length_m": 30.0}}
ESTIMATORS = ["ekf-nocal", "ekf+mlla", "graph+mlla-absolute"]
SEEDS = [0, 1, 2]


@pytest.fixture(scope="module")
def short_yaml(tmp_path_factory):
    path = tmp_path_factory.mktemp("cfg") / "short.yaml"
    path.write_text(yaml.safe_dump(SHORT))
    return path


@pytest.fixture(scope="module")
def campaign(tmp_path_factory):
    """An uninterrupted campaign of 3 seeds (local executor, in this process) and its report."""
    out = tmp_path_factory.mktemp("mc") / "full"
    res = run_campaign(config_from_dict(SHORT), out, SEEDS, ESTIMATORS, workers=1)
    assert (res.tasks_run, res.tasks_skipped) == (3, 0)
    return out, write_report(out)


def _count(db) -> int:
    try:
        with sqlite3.connect(db, timeout=5) as conn:
            return conn.execute("SELECT count(*) FROM runs").fetchone()[0]
    except sqlite3.OperationalError:  # not created yet
        return 0


def _stored(out) -> dict:
    with open_results(out) as store:
        return {r.key: r for r in store.records()}


def test_database_holds_every_run_with_its_series(campaign):
    out, _ = campaign
    runs = _stored(out)
    assert set(runs) == {(s, e, None) for s in SEEDS for e in ESTIMATORS + [CRB]}
    cfg = config_from_dict(SHORT)
    r = runs[(1, "ekf+mlla", None)]
    assert r.config_hash == config_hash(cfg) and r.version == "0.1.0" and r.metrics["rmse_pos_m"] > 0
    n = len(r.series["t_s"])
    assert r.series["err_pos_m"].shape == (n, 3) and r.series["cov_pos_m2"].shape == (n, 3, 3)
    assert r.series["err_bias_accel_mps2"].shape == (n, 3) and r.series["nees_ori"].shape == (n,)
    rmse = np.sqrt(np.mean(np.sum(r.series["err_pos_m"] ** 2, axis=1)))
    assert rmse == pytest.approx(r.metrics["rmse_pos_m"], rel=1e-12)
    bound = runs[(1, CRB, None)]
    assert bound.series["cov_pos_m2"].shape == (len(bound.series["t_s"]), 3, 3)
    assert 0 < bound.metrics["crb_pos_rms_m"] < r.metrics["rmse_pos_m"]
    with open_results(out) as store:
        assert store.meta.config_json == canonical_json(cfg) and store.meta.sweep_param is None
        assert store.meta.inputs_json == "{}"  # the semantic camera reads no file beside the config


def test_sigkill_midway_then_rerun_keeps_finished_rows(campaign, short_yaml, tmp_path):
    out = tmp_path / "killed"
    db = out / "results.sqlite"
    cmd = ["montecarlo", "--config", str(short_yaml), "--runs", "3", "--estimators", *ESTIMATORS,
           "--workers", "1", "--out", str(out)]
    proc = subprocess.Popen([sys.executable, "-m", "mlla_graph.cli.main", *cmd], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, env=os.environ.copy())
    deadline = time.monotonic() + 600  # a wait, not a speed goal: the first task takes 14-34 s beside another worker
    while _count(db) == 0 and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    before = _stored(out)
    assert 0 < len(before) < 3 * (len(ESTIMATORS) + 1)  # whole tasks only, not all of them
    assert len(before) % (len(ESTIMATORS) + 1) == 0
    res = mlla(*cmd)
    assert res.returncode == 0, res.stderr
    assert f"{3 - len(before) // (len(ESTIMATORS) + 1)} task(s) run" in res.stdout
    after = _stored(out)
    assert set(after) == set(_stored(campaign[0]))
    for key, r in before.items():  # kept, not recomputed: the same wall-clock runtime
        assert after[key].metrics == r.metrics
    rep = mlla("report", str(out))
    assert rep.returncode == 0, rep.stderr
    assert (out / "table.md").read_bytes() == campaign[1].table.read_bytes()


def test_dask_cluster_gives_the_local_results_bit_for_bit(campaign, tmp_path):
    distributed = pytest.importorskip("dask.distributed")
    out = tmp_path / "dask"
    with distributed.LocalCluster(n_workers=1, processes=True, host="127.0.0.1", threads_per_worker=1,
                                  dashboard_address=None) as cluster:
        res = run_campaign(config_from_dict(SHORT), out, [2], ESTIMATORS[1:], scheduler=cluster.scheduler_address)
    assert res.tasks_run == 1
    local = _stored(campaign[0])
    for key, r in _stored(out).items():
        ref = local[key]
        strip = lambda m: {k: v for k, v in m.items() if k not in TIMING_KEYS}  # noqa: E731
        assert strip(r.metrics) == strip(ref.metrics)
        assert sorted(r.series) == sorted(ref.series)
        for name, a in r.series.items():
            assert a.tobytes() == ref.series[name].tobytes(), (key, name)


def test_report_writes_table_and_figures(campaign):
    out, files = campaign
    assert {p.name for p in files.figures} == {
        "trajectories.png", "position_error.png", "velocity_attitude_error.png", "bias_error.png", "nees.png"}
    for p in files.figures:
        assert p.parent == out and p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    table = files.table.read_text()
    assert "| ekf+mlla | 3 |" in table and "| ekf-nocal |" in table and "realtime" not in table.lower()
    row = next(line for line in table.splitlines() if line.startswith("| ekf+mlla |"))
    assert "| ekf-nocal |" in row and "| 0.41 | 96.6 % |" in row  # baseline and the paper's values
    assert "real-time factor" in files.timing.read_text()


def test_sweep_and_its_report(tmp_path):
    out = tmp_path / "sweep"
    cfg = config_from_dict(SHORT)
    run_campaign(cfg, out, [0], ["ekf+mlla"], sweep=("orbital_map.sigma_m", [0.2, 1.0]), crb=False)
    runs = _stored(out)
    assert set(runs) == {(0, "ekf+mlla", 0.2), (0, "ekf+mlla", 1.0)}
    assert runs[(0, "ekf+mlla", 1.0)].config_hash == config_hash(with_value(cfg, "orbital_map.sigma_m", 1.0))
    files = write_report(out)
    assert [p.name for p in files.figures] == ["rmse_vs_value.png"]
    assert "| orbital_map.sigma_m | ekf+mlla RMSE [m] |" in files.table.read_text()
    with pytest.raises(ConfigError, match="a sweep of 'orbital_map.sigma_m'"):
        run_campaign(cfg, out, [0], ["ekf+mlla"])


def test_with_value_sets_scalars_and_every_axis_of_vectors():
    cfg = Config()
    assert with_value(cfg, "orbital_map.sigma_m", 2.0).orbital_map.sigma_m == (2.0, 2.0, 2.0)
    assert with_value(cfg, "orbital_map.rho_xy", 0.0).orbital_map.rho_xy == 0.0
    with pytest.raises(ConfigError, match="unknown config key 'orbital_map.nope'"):
        with_value(cfg, "orbital_map.nope", 1.0)
    with pytest.raises(ConfigError, match="not numeric"):
        with_value(cfg, "trajectory.source", 1.0)


def _rts_position_covariances(F, Q, H, R, P0, n):
    """Kalman filter + RTS smoother covariances (the means play no part)."""
    P, Pf, Pp = P0, [], []
    for k in range(n):
        if k:
            P = F @ P @ F.T + Q
        Pp.append(P)
        S = H @ P @ H.T + R
        K = P @ H.T @ np.linalg.inv(S)
        P = (np.eye(len(P)) - K @ H) @ P
        Pf.append(P)
    Ps = [Pf[-1]]
    for k in range(n - 2, -1, -1):
        G = Pf[k] @ F.T @ np.linalg.inv(Pp[k + 1])
        Ps.insert(0, Pf[k] + G @ (Ps[0] - Pp[k + 1]) @ G.T)
    return [p[:3, :3] for p in Ps]


def test_crb_of_a_linear_gaussian_chain_is_the_rts_smoother_covariance():
    """3-D constant velocity with a static landmark: the rover's positions p_k, velocities
    v_k; measured: the landmark relative to the rover (l - p_k) and, by the map, l itself."""
    from gtsam.symbol_shorthand import L, P, V

    n, dt, q, r, s_map = 12, 0.5, 0.04, 0.09, 0.25
    I3, Z3 = np.eye(3), np.zeros((3, 3))
    Fcv = np.block([[I3, dt * I3, Z3], [Z3, I3, Z3], [Z3, Z3, I3]])
    Qcv = q * np.block([[dt**3 / 3 * I3, dt**2 / 2 * I3], [dt**2 / 2 * I3, dt * I3]])
    Q = np.block([[Qcv, np.zeros((6, 3))], [np.zeros((3, 6)), Z3]])  # the landmark is static
    H = np.hstack([-I3, Z3, I3])
    P0 = np.diag([0.01] * 3 + [0.04] * 3 + [s_map] * 3)
    rng = np.random.default_rng(3)
    p = np.cumsum(rng.normal(size=(n, 3)), axis=0)
    v, lm = rng.normal(size=(n, 3)), rng.normal(size=3) * 10
    graph, truth = gtsam.NonlinearFactorGraph(), gtsam.Values()
    graph.add(gtsam.PriorFactorPoint3(P(0), p[0], gtsam.noiseModel.Gaussian.Covariance(P0[:3, :3])))
    graph.add(gtsam.PriorFactorVector(V(0), v[0], gtsam.noiseModel.Gaussian.Covariance(P0[3:6, 3:6])))
    graph.add(gtsam.PriorFactorPoint3(L(0), lm, gtsam.noiseModel.Gaussian.Covariance(s_map * I3)))
    truth.insert(L(0), lm)
    for k in range(n):
        truth.insert(P(k), p[k])
        truth.insert(V(k), v[k])
        graph.add(gtsam.BetweenFactorPoint3(P(k), L(0), lm - p[k], gtsam.noiseModel.Gaussian.Covariance(r * I3)))
        if k:  # [p_k - p_k-1 - v_k-1 dt; v_k - v_k-1] ~ N(0, Qcv), a linear factor
            A = [np.vstack([-I3, Z3]), np.vstack([-dt * I3, -I3]), np.vstack([I3, Z3]), np.vstack([Z3, I3])]
            graph.add(_cv_factor([P(k - 1), V(k - 1), P(k), V(k)], A, Qcv))
    got = marginal_covariances(graph, truth, [P(k) for k in range(n)])
    want = _rts_position_covariances(Fcv, Q, H, r * I3, P0, n)
    for g, w in zip(got, want):
        np.testing.assert_allclose(g, w, rtol=1e-6, atol=1e-10)


def test_crb_takes_the_box_noise_and_its_shared_part(paper, tmp_path):
    """A detector calibration (by path: any run's detections) with box noise weakens the
    bound against exact boxes. Shared for the most part by a landmark's sightings (0.9, in
    the landmark's prior), the same noise bounds less than taken as white: an offset that
    repeats cancels between the sightings, so the rover's motion between them is better
    known, while the landmark's position carries the offset once."""
    from dataclasses import replace as dc_replace

    from mlla_graph.detect.box_noise import BoxNoise
    from mlla_graph.detect.calibration import DetectorCalibration
    from mlla_graph.eval.crb import position_crb

    noise = BoxNoise(range_bias=np.zeros(3), range_sigma=np.full(3, 0.1), lateral=np.full(3, 0.1),
                     size_sigma_rel=np.zeros(3), n_boxes=np.full(3, 50))
    rms = {}
    for name, boxes in (("exact", None), ("white", noise),
                        ("shared", dc_replace(noise, shared_range=np.full(3, 0.9), shared_lateral=np.full(3, 0.9)))):
        path = tmp_path / f"{name}.calibration.json"
        path.write_text(DetectorCalibration(np.tile([0.0, 1.0, 0.0], (3, 1)), np.zeros(3, int), boxes).to_json("x"))
        cfg = config_from_dict({"mlla": {"detector_calibration": str(path)}})
        rms[name] = position_crb(paper, cfg).metrics()["crb_pos_rms_m"]
    assert rms["exact"] < rms["shared"] < rms["white"]
    assert rms["white"] > 1.1 * rms["exact"] and rms["shared"] < 0.99 * rms["white"]


def _cv_factor(keys, A, cov) -> gtsam.NonlinearFactor:
    """The linear process factor as a CustomFactor (its Jacobians are the constant blocks A)."""
    def error(this, values, H):
        x = [values.atVector(k) if i % 2 else values.atPoint3(k) for i, k in enumerate(this.keys())]
        if H is not None:
            for i, a in enumerate(A):
                H[i] = a
        return sum(a @ xi for a, xi in zip(A, x))

    return gtsam.CustomFactor(gtsam.noiseModel.Gaussian.Covariance(cov), keys, error)


# ---------------------------------------------------------------- bad input


def test_unknown_estimator(short_yaml, tmp_path):
    res = mlla("montecarlo", "--config", str(short_yaml), "--runs", "1", "--estimators", "ekf", "ekf-magic",
               "--out", str(tmp_path / "x"))
    assert_one_line_error(res, "--estimators", "ekf-magic")
    assert not (tmp_path / "x").exists()


def test_unknown_sweep_key(short_yaml, tmp_path):
    res = mlla("sweep", "--config", str(short_yaml), "--runs", "1", "--param", "orbital_map.sigma_q",
               "--values", "1,2", "--out", str(tmp_path / "x"))
    assert_one_line_error(res, "orbital_map.sigma_q", "unknown config key")


def test_different_config_in_an_existing_directory(short_yaml, tmp_path):
    other = Config()
    open_campaign(tmp_path, CampaignMeta(canonical_json(other), config_hash(other), None, "{}")).close()
    res = mlla("montecarlo", "--config", str(short_yaml), "--runs", "1", "--out", str(tmp_path))
    assert_one_line_error(res, "results.sqlite", "another config")


def test_a_campaign_names_the_files_its_runs_read(tmp_path):
    """The same YOLO config with other weights, or another calibration, in the same files is
    another campaign; a database of before the files were recorded takes only a campaign that
    reads none; the semantic camera's reads none."""
    import shutil

    from mlla_graph.detect.calibration import calibration_path, detector_files
    from mlla_graph.detect.yolo import WEIGHTS, sha256_of
    from mlla_graph.eval.experiments import inputs_json

    for f in (WEIGHTS, WEIGHTS.with_suffix(".onnx"), WEIGHTS.with_suffix(".onnx.json"), calibration_path(WEIGHTS)):
        shutil.copyfile(f, tmp_path / f.name)
    w = tmp_path / WEIGHTS.name
    cfg = config_from_dict({"detector": {"source": "yolo", "yolo_weights": str(w)}})
    assert detector_files(cfg) == {"detector_weights": sha256_of(WEIGHTS), "detector_model": sha256_of(w.with_suffix(".onnx")),
                                   "detector_calibration": sha256_of(calibration_path(WEIGHTS))}
    assert detector_files(Config()) == {}
    assert detector_files(config_from_dict({"detector": {"source": "yolo"}, "camera": {"enabled": False},
                                            "trajectory": {"source": "vehicle"}})) == {}
    at = [(float(px), config_from_dict({"detector": {"source": "yolo", "yolo_weights": str(w), "yolo_imgsz": px}}))
          for px in (640, 768)]  # a sweep of the width: the export is of 768 px only
    assert json.loads(inputs_json(at)) == {"640": {k: v for k, v in detector_files(at[1][1]).items() if k != "detector_model"},
                                           "768": detector_files(at[1][1])}
    meta = CampaignMeta(canonical_json(cfg), config_hash(cfg), None, inputs_json([(None, cfg)]))
    open_campaign(tmp_path / "c", meta).close()
    open_campaign(tmp_path / "c", meta).close()  # the same files: resumed
    with open_results(tmp_path / "c") as store:
        assert store.meta.inputs_json == inputs_json([(None, cfg)])
    calibration_path(w).write_text(calibration_path(w).read_text().replace('"imgsz": 768', '"imgsz": 640'))
    moved = CampaignMeta(canonical_json(cfg), config_hash(cfg), None, inputs_json([(None, cfg)]))
    with pytest.raises(ConfigError, match="c/results.sqlite: holds runs of other detector_calibration; use another"):
        open_campaign(tmp_path / "c", moved)
    legacy = tmp_path / "legacy"
    open_campaign(legacy, moved).close()
    with sqlite3.connect(legacy / "results.sqlite") as conn:
        conn.execute("DELETE FROM meta WHERE key = 'inputs_json'")
    with pytest.raises(ConfigError, match="legacy/results.sqlite: was written before campaigns recorded the files"):
        open_campaign(legacy, moved)
    semantic = Config()
    old = CampaignMeta(canonical_json(semantic), config_hash(semantic), None, inputs_json([(None, semantic)]))
    open_campaign(tmp_path / "old", old).close()
    with sqlite3.connect(tmp_path / "old" / "results.sqlite") as conn:
        conn.execute("DELETE FROM meta WHERE key = 'inputs_json'")
    open_campaign(tmp_path / "old", old).close()
    with open_results(tmp_path / "old") as store:
        assert store.meta.inputs_json is None


def test_corrupt_database(short_yaml, tmp_path):
    (tmp_path / "results.sqlite").write_bytes(b"not a database at all, " * 64)
    assert_one_line_error(mlla("montecarlo", "--config", str(short_yaml), "--runs", "1", "--out", str(tmp_path)),
                          "results.sqlite", "not a readable results database")
    assert_one_line_error(mlla("report", str(tmp_path)), "results.sqlite", "not a readable results database")
    with pytest.raises(DataError, match="no results database"):
        write_report(tmp_path / "missing")


def test_the_report_names_the_files_the_runs_read(tmp_path):
    """table.md's header lists a campaign's recorded files (one line; per sweep value where
    they differ) and says nothing for a campaign that reads none."""
    from mlla_graph.eval.report import _header
    from mlla_graph.eval.store import RunRecord

    cfg = Config()
    runs = [RunRecord(3, "ekf+mlla", None, "h", "0.1.0", {})]
    for name, files, line in (
        ("a", {"detector_weights": "ab" * 32}, f"Files the runs read beside the config (SHA-256, `eval/store.py`): "
                                               f"detector_weights `{'ab' * 32}`."),
        ("b", {"640": {"detector_weights": "cd"}, "768": {"detector_model": "ef", "detector_weights": "cd"}},
         "Files the runs read beside the config (SHA-256, `eval/store.py`): at 640: detector_weights `cd`; at 768: "
         "detector_model `ef`, detector_weights `cd`."),
    ):
        meta = CampaignMeta(canonical_json(cfg), config_hash(cfg), None, json.dumps(files))
        with open_campaign(tmp_path / name, meta) as store:
            assert _header(store, runs)[4] == line
    with open_campaign(tmp_path / "c", CampaignMeta(canonical_json(cfg), config_hash(cfg), None, "{}")) as store:
        assert not any(h.startswith("Files the runs read") for h in _header(store, runs))
