"""The paper scenario end to end: determinism, stream independence, the CLI, and dead
reckoning over the real simulated traverse."""

from __future__ import annotations

import numpy as np
import pytest

from mlla_graph.config import Config
from mlla_graph.data.dataset import load_dataset, write_dataset
from mlla_graph.data.summary import summarize
from mlla_graph.sim.imu import simulate_imu
from mlla_graph.sim.scenario import simulate
from mlla_graph.strapdown import dead_reckon
from tests.test_cli import mlla


@pytest.fixture(scope="module")
def paper_run(tmp_path_factory):
    """The paper scenario, seed 0, written by the real CLI."""
    out = tmp_path_factory.mktemp("paper") / "run"
    res = mlla("simulate", "--seed", "0", "--out", str(out))
    assert res.returncode == 0, res.stderr
    return out, res.stdout


def test_cli_summary_of_the_paper_scenario(paper_run):
    out, stdout = paper_run
    assert f"run written to {out}" in stdout
    s = summarize(load_dataset(out))
    assert s.path_length_m == pytest.approx(243.07, abs=0.5)  # 241 m horizontal, plus the climb
    assert s.imu_samples == 48801
    # Seed 0's world and map (the crater law's 0.0794 D^-2 over 250 m x 250 m from 1 m: about 4960 craters).
    assert (s.true_craters, s.true_rocks, s.map_craters, s.map_rocks) == (4993, 1290, 1226, 26)
    assert s.frames == 1221 and s.detections_per_frame == pytest.approx(113.19, abs=0.05)
    assert s.vo_measurements == 244


def test_same_seed_gives_byte_identical_run(paper_run, tmp_path):
    out, _ = paper_run
    again = write_dataset(simulate(Config(), 0).dataset, tmp_path / "again")
    names = sorted(p.name for p in out.iterdir())
    assert names == sorted(p.name for p in again.iterdir())
    assert {"meta.yaml", "imu.csv", "groundtruth.tum", "frames.jsonl", "vo.csv", "map_craters.csv"} <= set(names)
    for name in names:
        assert (out / name).read_bytes() == (again / name).read_bytes(), name


def test_detector_errors_leave_imu_untouched(paper_run, tmp_path):
    out, _ = paper_run
    cfg = Config.model_validate({"detector": {"omission_rate": 0.2, "commission_rate": 2.0, "class_confusion": 0.1}})
    other = write_dataset(simulate(cfg, 0).dataset, tmp_path / "errors")
    for name in ("imu.csv", "groundtruth.tum", "vo.csv", "map_craters.csv", "map_rocks.csv"):
        assert (out / name).read_bytes() == (other / name).read_bytes(), name
    assert (out / "frames.jsonl").read_bytes() != (other / "frames.jsonl").read_bytes()
    frames = load_dataset(other).frames
    false_pos = sum(d.true_id == -1 for f in frames for d in f.detections)
    assert false_pos == pytest.approx(2.0 * len(frames), rel=0.1)


def test_other_seed_differs(paper_run, tmp_path):
    out, _ = paper_run
    other = write_dataset(simulate(Config(), 1).dataset, tmp_path / "seed1")
    assert (out / "imu.csv").read_bytes() != (other / "imu.csv").read_bytes()


def test_dead_reckoning_noise_free_imu_over_the_paper_traverse():
    cfg = Config()
    sim = simulate(cfg, 0)
    motion = sim.motion
    gravity = np.asarray(cfg.gravity_mps2)
    imu, _ = simulate_imu(motion, cfg.imu, gravity, np.random.default_rng(0), noise=False)
    traj = dead_reckon(imu, motion.nav_state(motion.t_start), gravity)
    end_error = np.linalg.norm(traj.p_BinG_m[-1] - motion.position(np.array([motion.t_end]))[0])
    horizontal = np.linalg.norm(np.diff(traj.p_BinG_m[:, :2], axis=0), axis=1).sum()
    assert horizontal == pytest.approx(241.0, abs=0.05)
    assert end_error < 0.01  # dead reckoning on noise-free samples over the 241 m: 5.3 mm
