"""Shared fixtures. Tools that write into $HOME (ultralytics, matplotlib) are pointed at a
temporary folder before anything imports them."""

from __future__ import annotations

import os
import tempfile

_HOME = tempfile.mkdtemp(prefix="mlla-test-home-")
for _var, _sub in (("HOME", ""), ("YOLO_CONFIG_DIR", "yolo"), ("MPLCONFIGDIR", "mpl")):
    os.environ[_var] = os.path.join(_HOME, _sub)
    os.makedirs(os.environ[_var], exist_ok=True)
os.environ["MPLBACKEND"] = "Agg"
os.environ["YOLO_OFFLINE"] = "1"

import pytest  # noqa: E402

from mlla_graph.config import Config  # noqa: E402


@pytest.fixture
def paper_config() -> Config:
    return Config()
