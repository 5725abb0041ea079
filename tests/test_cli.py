"""The real CLI as a subprocess: bad input gives one line on stderr and exit status 2."""

from __future__ import annotations

import os
import subprocess
import sys

import yaml

from tests.test_dataset import small_dataset
from mlla_graph.data.dataset import write_dataset


def mlla(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "mlla_graph.cli.main", *args], capture_output=True, text=True, env=os.environ.copy()
    )


def assert_one_line_error(res: subprocess.CompletedProcess, *fragments: str) -> None:
    assert res.returncode == 2, res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1, res.stderr
    assert "Traceback" not in res.stderr
    for frag in fragments:
        assert frag in lines[0], lines[0]


def test_config_show_prints_full_config():
    res = mlla("config", "show")
    assert res.returncode == 0
    cfg = yaml.safe_load(res.stdout)
    assert cfg["gravity_mps2"] == [0.0, 0.0, -1.62]
    assert cfg["camera"]["p_CinB_m"] == [0.5, 1.25, 0.075]
    assert cfg["orbital_map"]["rho_xy"] == 0.7


def test_unknown_config_key(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("imu:\n  rate_hz: 200\n  rate_hzz: 100\n")
    assert_one_line_error(mlla("config", "show", "--config", str(bad)), "bad.yaml", "imu.rate_hzz", "unknown key")


def test_missing_config_file(tmp_path):
    assert_one_line_error(mlla("config", "show", "--config", str(tmp_path / "nope.yaml")), "nope.yaml", "cannot read")


def test_info_on_nan_imu(tmp_path):
    run = write_dataset(small_dataset(), tmp_path / "run")
    lines = (run / "imu.csv").read_text().splitlines()
    lines[5] = lines[5].split(",")[0] + ",0,0,NaN,0,0,0"
    (run / "imu.csv").write_text("\n".join(lines) + "\n")
    assert_one_line_error(mlla("info", str(run)), "imu.csv:6", "field 'az'", "not finite")


def test_info_on_malformed_catalog(tmp_path):
    run = write_dataset(small_dataset(), tmp_path / "run")
    (run / "map_rocks.csv").write_text("id,size_x,size_y,size_z,position_x,position_y\n1,1,1,1,0,0\n")
    assert_one_line_error(mlla("info", str(run)), "map_rocks.csv:1", "missing column(s) position_z")


def test_info_ok(tmp_path):
    run = write_dataset(small_dataset(), tmp_path / "run")
    res = mlla("info", str(run))
    assert res.returncode == 0, res.stderr
    assert "400 IMU samples" in res.stdout


def test_info_not_a_run(tmp_path):
    assert_one_line_error(mlla("info", str(tmp_path / "missing")), "not a run directory")
