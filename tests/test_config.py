"""Configuration: the paper file matches the defaults, every key documented, bad keys fail."""

from __future__ import annotations

from pathlib import Path

import pytest
from pydantic import BaseModel

from mlla_graph import ConfigError
from mlla_graph.config import Config, config_from_dict, dump_config, load_config

PAPER = Path(__file__).resolve().parent.parent / "configs" / "paper.yaml"


def test_paper_yaml_is_the_documented_defaults():
    assert load_config(PAPER) == Config()
    assert PAPER.read_text() == dump_config(Config()), "regenerate: mlla config show > configs/paper.yaml"


def _leaves(model: BaseModel, prefix=""):
    for name, info in type(model).model_fields.items():
        value = getattr(model, name)
        if isinstance(value, BaseModel):
            yield from _leaves(value, f"{prefix}{name}.")
        else:
            yield f"{prefix}{name}", info


def test_every_key_has_a_description():
    missing = [key for key, info in _leaves(Config()) if not info.description]
    assert missing == []


def test_paper_values():
    cfg = Config()
    assert cfg.gravity_mps2 == (0.0, 0.0, -1.62)
    assert cfg.camera.p_CinB_m == (0.5, 1.25, 0.075)
    assert cfg.camera.focal_px == pytest.approx(554.256, abs=1e-3)
    assert (cfg.stereo.min_range_m, cfg.stereo.max_range_m) == (1.6, 150.0)
    assert cfg.orbital_map.sigma_m == (0.5, 0.5, 0.5) and cfg.orbital_map.rho_xy == 0.7
    assert cfg.imu.rate_hz == 200.0
    assert cfg.imu.accel_bias_repeatability_mps2 == pytest.approx(9.80665e-3)
    assert cfg.imu.gyro_bias_repeatability_radps == pytest.approx(4.8481e-6, rel=1e-4)
    assert cfg.trajectory.length_m == 241.0


@pytest.mark.parametrize(
    "data, match",
    [
        ({"imu": {"rate_hzz": 1}}, "key 'imu.rate_hzz': unknown key"),
        ({"bogus": 1}, "key 'bogus': unknown key"),
        ({"stereo": {"min_range_m": 10, "max_range_m": 5}}, "key 'stereo'"),
        ({"camera": {"width_px": "wide"}}, "key 'camera.width_px'"),
        ([1, 2], "expected a mapping"),
    ],
)
def test_bad_config(data, match):
    with pytest.raises(ConfigError, match=match):
        config_from_dict(data, "x.yaml")


def test_invalid_yaml_names_the_line(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("imu:\n  rate_hz: [1,\n")
    with pytest.raises(ConfigError, match=r"bad\.yaml:\d+: invalid YAML"):
        load_config(bad)
