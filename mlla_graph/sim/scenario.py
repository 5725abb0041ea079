"""The simulated scenario end to end: config + seed -> Dataset (in memory).

Stream order and use are fixed (random_streams.STREAMS), so a run is reproducible and
toggling one error source leaves the other streams' draws unchanged.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from mlla_graph.config import Config
from mlla_graph.data.dataset import Dataset, calibration_from_config
from mlla_graph.random_streams import spawn_streams
from mlla_graph.sim.imu import simulate_imu
from mlla_graph.sim.initial import perturb_initial
from mlla_graph.sim.semantic import simulate_frames
from mlla_graph.sim.trajectory import TruthMotion, build_motion
from mlla_graph.sim.vo import keyframe_times, simulate_vo
from mlla_graph.world.orbital_map import build_orbital_map
from mlla_graph.world.scene import Scene, generate_scene


@dataclass(frozen=True, eq=False)
class Simulation:
    """A dataset together with the continuous truth it was drawn from."""

    dataset: Dataset
    scene: Scene
    motion: TruthMotion


def frame_times(motion: TruthMotion, rate_hz: float) -> np.ndarray:
    """Processed-frame times from the start of the motion at ``rate_hz``."""
    n = int(np.floor((motion.t_end - motion.t_start) * rate_hz + 1e-9)) + 1
    return motion.t_start + np.arange(n) / rate_hz


def simulate(cfg: Config, seed: int) -> Simulation:
    rngs = spawn_streams(seed)
    scene = generate_scene(cfg, rngs)
    map_landmarks = build_orbital_map(scene.landmarks, cfg.orbital_map, rngs["map_error"])
    motion = build_motion(cfg.trajectory, scene.terrain)
    gravity_G = np.asarray(cfg.gravity_mps2, dtype=float)
    imu, imu_truth = simulate_imu(motion, cfg.imu, gravity_G, rngs["imu"])

    t_frames = frame_times(motion, cfg.camera.frame_rate_hz)
    truth = motion.trajectory(t_frames)
    R_BtoG = motion.rotation(t_frames).as_matrix()
    camera, stereo, imu_cal = calibration_from_config(cfg)
    frames = simulate_frames(
        scene, t_frames, R_BtoG, truth.p_BinG_m, camera, stereo, cfg.detector, rngs["stereo"], rngs["detector"]
    )
    if cfg.detector.source == "yolo":
        from mlla_graph.detect.images import detect_rendered  # torch and ultralytics only for this source

        frames = detect_rendered(scene, frames, R_BtoG, truth.p_BinG_m, camera, stereo, cfg, rngs["render"], rngs["stereo"])
    vo = simulate_vo(motion, keyframe_times(motion.t_start, motion.t_end, cfg.vo), cfg.vo, rngs["vo"])

    x0 = motion.nav_state(motion.t_start)
    true_x0 = replace(x0, bias_gyro_radps=imu_truth.bias_gyro_radps[0], bias_accel_mps2=imu_truth.bias_accel_mps2[0])
    initial = perturb_initial(true_x0, cfg.initial, cfg.imu, rngs["initial"])

    idx = np.searchsorted(imu.t_s, t_frames - 1e-9)
    nav = np.column_stack([t_frames, truth.v_BinG_mps, imu_truth.bias_gyro_radps[idx], imu_truth.bias_accel_mps2[idx]])
    ds = Dataset(
        seed=seed,
        config=cfg,
        gravity_G=gravity_G,
        camera=camera,
        stereo=stereo,
        imu_calibration=imu_cal,
        initial=initial,
        imu=imu,
        groundtruth=truth,
        groundtruth_nav=nav,
        frames=frames,
        vo=vo,
        fixes=None,
        map_landmarks=map_landmarks,
        true_landmarks=scene.landmarks,
    )
    return Simulation(dataset=ds, scene=scene, motion=motion)
