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

from mlla_graph import one_blas_thread  # noqa: E402

one_blas_thread()

from dataclasses import replace  # noqa: E402

import numpy as np  # noqa: E402
import pytest  # noqa: E402

from mlla_graph.config import Config  # noqa: E402
from mlla_graph.sim.imu import simulate_imu  # noqa: E402
from mlla_graph.sim.scenario import simulate  # noqa: E402
from mlla_graph.sim.vo import keyframe_times, simulate_vo  # noqa: E402


@pytest.fixture(scope="session")
def paper():
    """The paper scenario, seed 0 (a Simulation: dataset, scene, motion), shared by the suite."""
    return simulate(Config(), 0)


@pytest.fixture(scope="session")
def noise_free(paper):
    """The paper traverse with exact IMU and VO (no noise, no VO biases), started from the truth."""
    ds, motion, cfg = paper.dataset, paper.motion, Config()
    imu, _ = simulate_imu(motion, cfg.imu, ds.gravity_G, np.random.default_rng(0), noise=False)
    vo = simulate_vo(motion, keyframe_times(motion.t_start, motion.t_end, cfg.vo), cfg.vo, np.random.default_rng(0), noise=False)
    nav = ds.groundtruth_nav.copy()
    nav[:, 4:] = 0.0
    init = replace(ds.initial, state=motion.nav_state(motion.t_start))
    return replace(ds, imu=imu, vo=vo, initial=init, groundtruth_nav=nav, frames=None)


@pytest.fixture(scope="session")
def rendered_frame_100(paper):
    """The paper scenario's frame at truth sample 100, rendered: (renderer, R_BtoG, p_BinG, frame)."""
    from mlla_graph.geometry import quat_to_matrix
    from mlla_graph.sim.render import Renderer

    ds = paper.dataset
    renderer = Renderer(paper.scene, ds.camera, Config().render, np.random.default_rng(1))
    R, p = quat_to_matrix(ds.groundtruth.q_BtoG[100]), ds.groundtruth.p_BinG_m[100]
    return renderer, R, p, renderer.render(R, p, np.random.default_rng(2))
