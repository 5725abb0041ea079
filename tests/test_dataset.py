"""Run format: round trip, atomic writing, and validation errors naming file/line/field."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import yaml

from mlla_graph import DataError, MllaError
from mlla_graph.config import Config
from mlla_graph.data.dataset import Dataset, calibration_from_config, load_dataset, write_dataset
from mlla_graph.types import (
    Detection,
    Frame,
    ImuSeries,
    InitialState,
    LandmarkClass,
    Landmarks,
    NavState,
    PositionFix,
    Trajectory,
    VoMeasurement,
)


def small_dataset() -> Dataset:
    cfg = Config()
    camera, stereo, imu_cal = calibration_from_config(cfg)
    rng = np.random.default_rng(7)
    t = np.arange(0, 2.0, 0.005)
    imu = ImuSeries(t_s=t, accel_mps2=rng.normal(size=(len(t), 3)), gyro_radps=rng.normal(size=(len(t), 3)) * 1e-3)
    tg = np.arange(0, 2.0, 0.2)
    q = np.tile([0.0, 0.0, 0.0, 1.0], (len(tg), 1))
    gt = Trajectory(t_s=tg, p_BinG_m=np.column_stack([tg, 0 * tg, 0 * tg]), q_BtoG=q, v_BinG_mps=np.tile([1.0, 0, 0], (len(tg), 1)))
    x0 = NavState(t_s=0.0, q_BtoG=np.array([0, 0, 0, 1.0]), p_BinG_m=np.zeros(3), v_BinG_mps=np.array([1.0, 0, 0]))
    s3 = np.full(3, 0.01)
    initial = InitialState(x0, s3, s3, s3, s3 * 1e-3, s3 * 1e-2)
    det = Detection(LandmarkClass.ROCK, (10.0, 20.0, 30.5, 40.25), 0.9, 12.5, 1.2, False, 1001)
    det2 = Detection(LandmarkClass.CRATER_FLAT, (0.0, 100.0, 50.0, 120.0), 0.8, 30.0, 4.0, True, -1)
    frames = [Frame(0.2, (det, det2)), Frame(0.4, ())]
    vo = [VoMeasurement(0.0, 1.0, np.array([0, 0, 0, 1.0]), np.array([1.0, 0, 0]), np.diag([1e-6] * 3 + [1e-4] * 3))]
    fixes = [PositionFix(1.0, np.array([1.0, 2.0, 3.0]), np.diag([0.25, 0.25, 0.5]))]
    lm = Landmarks(
        id=np.array([0, 1, 1001]),
        cls=np.array([LandmarkClass.CRATER_RIMMED, LandmarkClass.CRATER_FLAT, LandmarkClass.ROCK], dtype=np.int8),
        position_m=np.array([[1.0, 2.0, 3.0], [4.0, 5.0, 6.0], [7.0, 8.0, 9.0]]),
        size_m=np.array([[5.0, 5.0, 0.0], [3.0, 3.0, 0.0], [1.0, 0.8, 0.5]]),
    )
    nav = np.column_stack([tg, np.ones((len(tg), 9))])
    return Dataset(
        seed=3, config=cfg, gravity_G=np.array(cfg.gravity_mps2), camera=camera, stereo=stereo, imu_calibration=imu_cal,
        initial=initial, imu=imu, groundtruth=gt, groundtruth_nav=nav, frames=frames, vo=vo, fixes=fixes,
        map_landmarks=lm, true_landmarks=lm,
    )


@pytest.fixture
def run_dir(tmp_path):
    return write_dataset(small_dataset(), tmp_path / "run")


def test_round_trip(run_dir):
    ds = small_dataset()
    back = load_dataset(run_dir)
    assert back.seed == 3
    np.testing.assert_allclose(back.imu.accel_mps2, ds.imu.accel_mps2, rtol=1e-11)
    np.testing.assert_allclose(back.imu.t_s, ds.imu.t_s, atol=1e-6)
    np.testing.assert_allclose(back.groundtruth.p_BinG_m, ds.groundtruth.p_BinG_m, atol=1e-9)
    np.testing.assert_allclose(back.camera.R_CtoB, ds.camera.R_CtoB, atol=1e-12)
    assert back.camera.focal_px == pytest.approx(ds.camera.focal_px)
    assert back.stereo == ds.stereo
    assert len(back.frames) == 2 and back.frames[0].detections[0].true_id == 1001
    assert back.frames[0].detections[1].partial and back.frames[0].detections[1].cls is LandmarkClass.CRATER_FLAT
    assert back.frames[0].detections[0].bbox_px == (10.0, 20.0, 30.5, 40.25)
    np.testing.assert_allclose(back.vo[0].cov, ds.vo[0].cov)
    np.testing.assert_allclose(back.fixes[0].cov_m2, ds.fixes[0].cov_m2)
    np.testing.assert_array_equal(np.sort(back.map_landmarks.id), [0, 1, 1001])
    rim = back.map_landmarks.cls[back.map_landmarks.id == 0][0]
    assert rim == LandmarkClass.CRATER_RIMMED
    np.testing.assert_allclose(back.groundtruth_nav, ds.groundtruth_nav)
    assert back.config == ds.config


def test_only_meta_and_imu_are_mandatory(run_dir):
    for name in ("groundtruth.tum", "frames.jsonl", "vo.csv", "fixes.csv", "map_craters.csv", "map_rocks.csv",
                 "true_craters.csv", "true_rocks.csv", "groundtruth_nav.csv"):
        (run_dir / name).unlink()
    ds = load_dataset(run_dir)
    assert ds.frames is None and ds.map_landmarks is None and ds.groundtruth is None and len(ds.imu) == 400


def test_same_dataset_same_bytes(tmp_path):
    a = write_dataset(small_dataset(), tmp_path / "a")
    b = write_dataset(small_dataset(), tmp_path / "b")
    for f in sorted(a.iterdir()):
        assert f.read_bytes() == (b / f.name).read_bytes(), f.name


def test_existing_directory_needs_force(run_dir):
    with pytest.raises(MllaError, match="already exists"):
        write_dataset(small_dataset(), run_dir)
    write_dataset(small_dataset(), run_dir, force=True)
    assert not [p for p in run_dir.parent.iterdir() if "partial" in p.name]


def test_failed_write_leaves_nothing(tmp_path, monkeypatch):
    import mlla_graph.data.dataset as mod

    def boom(*a, **k):
        raise RuntimeError("disk full")

    monkeypatch.setattr(mod, "write_craters", boom)
    with pytest.raises(RuntimeError):
        write_dataset(small_dataset(), tmp_path / "run")
    assert list(tmp_path.iterdir()) == []


def _rewrite_line(path, lineno, new):
    lines = path.read_text().splitlines()
    lines[lineno - 1] = new
    path.write_text("\n".join(lines) + "\n")


@pytest.mark.parametrize(
    "line, expect",
    [
        ("0.010000,nan,0,0,0,0,0", r"imu\.csv:3: field 'ax': value nan is not finite"),
        ("0.010000,abc,0,0,0,0,0", r"imu\.csv:3: field 'ax': 'abc' is not a number"),
        ("-0.001000,0,0,0,0,0,0", r"imu\.csv:3: field 't': time goes backwards"),
        ("0.010000,0,0,0,0,0", r"imu\.csv:3: expected 7 fields, found 6"),
    ],
)
def test_bad_imu(run_dir, line, expect):
    _rewrite_line(run_dir / "imu.csv", 3, line)
    with pytest.raises(DataError, match=expect):
        load_dataset(run_dir)


def test_imu_missing_column(run_dir):
    _rewrite_line(run_dir / "imu.csv", 1, "t,ax,ay,az,wx,wy")
    with pytest.raises(DataError, match=r"imu\.csv:1: missing column\(s\) wz"):
        load_dataset(run_dir)


def test_bad_catalog(run_dir):
    _rewrite_line(run_dir / "map_craters.csv", 2, "0,5.0,1.0,2.0,3.0,2")
    with pytest.raises(DataError, match=r"map_craters\.csv:2: field 'has_rim': has_rim must be 0 or 1"):
        load_dataset(run_dir)
    _rewrite_line(run_dir / "map_craters.csv", 2, "0,-5.0,1.0,2.0,3.0,1")
    with pytest.raises(DataError, match=r"map_craters\.csv:2: field 'size': size must be positive"):
        load_dataset(run_dir)


def test_bad_frames(run_dir):
    path = run_dir / "frames.jsonl"
    good = path.read_text().splitlines()
    _rewrite_line(path, 1, good[0].replace('"rock"', '"boulder"'))
    with pytest.raises(DataError, match=r"frames\.jsonl:1: field 'detections\[0\]\.class': unknown landmark class 'boulder'"):
        load_dataset(run_dir)
    _rewrite_line(path, 1, good[0].replace('"t":0.2', '"t":0.6'))
    with pytest.raises(DataError, match=r"frames\.jsonl:2: field 't': time goes backwards"):
        load_dataset(run_dir)
    _rewrite_line(path, 1, "{not json")
    with pytest.raises(DataError, match=r"frames\.jsonl:1: invalid JSON"):
        load_dataset(run_dir)


def test_bad_meta(run_dir):
    meta = run_dir / "meta.yaml"
    meta.write_text(meta.read_text().replace("format_version: 1", "format_version: 1\nflavour: x"))
    with pytest.raises(DataError, match=r"meta\.yaml: field 'flavour': unknown key"):
        load_dataset(run_dir)


def test_bad_config_inside_meta(run_dir):
    meta = run_dir / "meta.yaml"
    meta.write_text(meta.read_text().replace("  dem_spacing_m:", "  dem_spacin_m:"))
    with pytest.raises(MllaError, match=r"meta\.yaml: config: key 'scene\.dem_spacin_m': unknown key"):
        load_dataset(run_dir)


def test_missing_mandatory(run_dir):
    (run_dir / "imu.csv").unlink()
    with pytest.raises(DataError, match=r"imu\.csv: missing"):
        load_dataset(run_dir)


def test_imu_and_fixes_only(tmp_path):
    """An IMU + GNSS run: no camera, no stereo, no initial state; meta.yaml omits them."""
    ds = replace(small_dataset(), camera=None, stereo=None, initial=None, frames=None)
    run = write_dataset(ds, tmp_path / "run")
    meta = yaml.safe_load((run / "meta.yaml").read_text())
    assert set(meta["calibration"]) == {"imu"} and "initial_state" not in meta
    back = load_dataset(run)
    assert back.camera is None and back.stereo is None and back.initial is None and back.frames is None
    np.testing.assert_allclose(back.fixes[0].p_BinG_m, [1.0, 2.0, 3.0])


def test_frames_need_the_camera(tmp_path):
    run = write_dataset(replace(small_dataset(), camera=None, stereo=None), tmp_path / "run")
    with pytest.raises(DataError, match=r"meta\.yaml: field 'calibration\.camera': missing: the run has frames\.jsonl"):
        load_dataset(run)
    run = write_dataset(replace(small_dataset(), stereo=None), tmp_path / "run2")
    with pytest.raises(DataError, match=r"meta\.yaml: field 'calibration\.stereo': missing"):
        load_dataset(run)
    (run / "frames.jsonl").unlink()
    assert load_dataset(run).stereo is None


def test_stereo_needs_the_camera(tmp_path):
    run = write_dataset(replace(small_dataset(), frames=None), tmp_path / "run")
    meta = run / "meta.yaml"
    text = meta.read_text()
    start, end = text.index("  camera:"), text.index("  stereo:")
    meta.write_text(text[:start] + text[end:])
    with pytest.raises(DataError, match=r"meta\.yaml: field 'calibration\.stereo': needs calibration\.camera"):
        load_dataset(run)


def test_the_run_states_its_map_model(paper, tmp_path):
    """The matcher's map model comes from the run (a simulated run writes its map's), or
    from the estimator config when it names one; never from the simulator's sections."""
    from mlla_graph.config import MapModelConfig, config_from_dict
    from mlla_graph.mlla.matcher import Matcher
    from mlla_graph.world.orbital_map import stated_map_model

    back = load_dataset(write_dataset(paper.dataset, tmp_path / "run"))
    assert back.map_model == stated_map_model(Config()) == MapModelConfig()
    coarse = replace(back, map_model=MapModelConfig(sigma_m=(2.0, 2.0, 3.0), rho_xy=0.0))
    np.testing.assert_allclose(Matcher.for_run(coarse, Config()).cov_map, np.diag([4.0, 4.0, 9.0]))
    named = config_from_dict({"mlla": {"map_model": {"sigma_m": [1.0, 1.0, 1.0], "rho_xy": 0.0}}})
    np.testing.assert_allclose(Matcher.for_run(coarse, named).cov_map, np.eye(3))
    # a simulation config's orbital_map is the truth the run was drawn from, not the estimators' model
    sim_only = config_from_dict({"orbital_map": {"sigma_m": [9.0, 9.0, 9.0]}})
    np.testing.assert_allclose(Matcher.for_run(coarse, sim_only).cov_map, np.diag([4.0, 4.0, 9.0]))
    write_dataset(coarse, tmp_path / "coarse")
    assert load_dataset(tmp_path / "coarse").map_model.sigma_m == (2.0, 2.0, 3.0)
    bad = (tmp_path / "coarse" / "meta.yaml").read_text().replace("rho_xy: 0.0", "rho_xy: 1.5")
    (tmp_path / "coarse" / "meta.yaml").write_text(bad)
    with pytest.raises(DataError, match="map_model.rho_xy"):
        load_dataset(tmp_path / "coarse")
