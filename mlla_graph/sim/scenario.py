"""The simulated scenario end to end: config + seed -> Dataset (in memory).

Stream order and use are fixed (random_streams.STREAMS), so a run is reproducible and
toggling one error source leaves the other streams' draws unchanged.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from mlla_graph.camera import PinholeCamera
from mlla_graph.config import Config
from mlla_graph.data.dataset import calibration_from_config
from mlla_graph.random_streams import spawn_streams
from mlla_graph.sim.gnss import simulate_gnss
from mlla_graph.sim.imu import imu_times, simulate_imu
from mlla_graph.sim.initial import perturb_initial
from mlla_graph.sim.semantic import simulate_frames
from mlla_graph.sim.trajectory import TruthMotion, build_motion
from mlla_graph.sim.vehicle import vehicle_motion
from mlla_graph.sim.vo import keyframe_times, simulate_vo
from mlla_graph.sim.wheel import simulate_wheel
from mlla_graph.stereo import StereoModel
from mlla_graph.types import Dataset, Frame, Landmarks, VoMeasurement
from mlla_graph.world.orbital_map import build_orbital_map, stated_map_model
from mlla_graph.world.scene import Scene, generate_scene


@dataclass(frozen=True, eq=False)
class Simulation:
    """A dataset together with the continuous truth it was drawn from (no scene without a camera)."""

    dataset: Dataset
    scene: Scene | None
    motion: TruthMotion


def frame_times(motion: TruthMotion, rate_hz: float) -> np.ndarray:
    """Processed-frame times from the start of the motion at ``rate_hz``."""
    n = int(np.floor((motion.t_end - motion.t_start) * rate_hz + 1e-9)) + 1
    return motion.t_start + np.arange(n) / rate_hz


def truth_times(motion: TruthMotion, rate_hz: float) -> np.ndarray:
    """Ground-truth times at ``rate_hz`` from the start, and the end of the motion (so the
    truth spans every IMU sample)."""
    t = imu_times(motion.t_start, motion.t_end, rate_hz)
    return t if motion.t_end - t[-1] <= 1e-9 else np.r_[t, motion.t_end]


@dataclass(frozen=True, eq=False)
class _CameraStreams:
    t_truth: np.ndarray
    frames: list[Frame]
    vo: list[VoMeasurement]
    map_landmarks: Landmarks


def _camera_streams(
    cfg: Config, scene: Scene, motion: TruthMotion, camera: PinholeCamera, stereo: StereoModel,
    rngs: dict[str, np.random.Generator],
) -> _CameraStreams:
    """The orbital map, frames (detections at the processed-frame times) and visual odometry."""
    map_landmarks = build_orbital_map(scene.landmarks, cfg.orbital_map, rngs["map_error"])
    t_frames = frame_times(motion, cfg.camera.frame_rate_hz)
    R_BtoG = motion.rotation(t_frames).as_matrix()
    p_BinG = motion.position(t_frames)
    frames = simulate_frames(scene, t_frames, R_BtoG, p_BinG, camera, stereo, cfg.detector, rngs["stereo"], rngs["detector"])
    if cfg.detector.source != "semantic":
        from mlla_graph.sim.rendered import detect_rendered  # the renderer (and YOLO's runtime) only for these sources

        frames = detect_rendered(scene, frames, R_BtoG, p_BinG, camera, stereo, cfg, rngs["render"], rngs["stereo"])
    vo = simulate_vo(motion, keyframe_times(motion.t_start, motion.t_end, cfg.vo), cfg.vo, rngs["vo"])
    return _CameraStreams(t_frames, frames, vo, map_landmarks)


def simulate(cfg: Config, seed: int) -> Simulation:
    """Config + seed -> Dataset. With ``camera.enabled`` false there is no scene, map,
    frames or VO, and the truth is sampled at ``trajectory.truth_rate_hz``."""
    rngs = spawn_streams(seed)
    scene = generate_scene(cfg, rngs) if cfg.camera.enabled else None
    if cfg.trajectory.source == "vehicle":
        motion = vehicle_motion(cfg.trajectory, rngs["trajectory"])
    else:
        motion = build_motion(cfg.trajectory, None if scene is None else scene.terrain)
    gravity_G = np.asarray(cfg.gravity_mps2, dtype=float)
    imu, imu_truth = simulate_imu(motion, cfg.imu, gravity_G, rngs["imu"], timing_rng=rngs["imu_timing"])

    camera, stereo, imu_cal = calibration_from_config(cfg)
    cam = _camera_streams(cfg, scene, motion, camera, stereo, rngs) if scene is not None else None
    t_truth = cam.t_truth if cam is not None else truth_times(motion, cfg.trajectory.truth_rate_hz)
    truth = motion.trajectory(t_truth)
    fixes = simulate_gnss(motion, cfg.gnss, rngs["gnss"]) if cfg.gnss.enabled else None
    streams = {"wheel": simulate_wheel(motion, cfg.wheel, rngs["wheel"])} if cfg.wheel.enabled else None

    x0 = motion.nav_state(motion.t_start)
    true_x0 = replace(x0, bias_gyro_radps=imu_truth.bias_gyro_radps[0], bias_accel_mps2=imu_truth.bias_accel_mps2[0])
    initial = perturb_initial(true_x0, cfg.initial, cfg.imu, rngs["initial"])

    # True biases at the first IMU sample at or after each truth time (the last one past the end).
    idx = np.minimum(np.searchsorted(imu.t_s, t_truth - 1e-9), len(imu.t_s) - 1)
    if truth.v_BinG_mps is None:  # TruthMotion.trajectory samples the velocity
        raise ValueError("simulate: the truth trajectory has no velocity")
    nav = np.column_stack([t_truth, truth.v_BinG_mps, imu_truth.bias_gyro_radps[idx], imu_truth.bias_accel_mps2[idx]])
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
        frames=None if cam is None else cam.frames,
        vo=None if cam is None else cam.vo,
        fixes=fixes,
        streams=streams,
        map_landmarks=None if cam is None else cam.map_landmarks,
        true_landmarks=None if scene is None else scene.landmarks,
        map_model=None if cam is None else stated_map_model(cfg),
    )
    return Simulation(dataset=ds, scene=scene, motion=motion)
