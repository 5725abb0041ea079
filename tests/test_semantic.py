"""Semantic camera: visibility (terrain, rocks, crater rims), boxes, ranges, detector errors."""

from __future__ import annotations

import numpy as np
import pytest

from mlla_graph.camera import PinholeCamera
from mlla_graph.config import Config, DetectorConfig
from mlla_graph.random_streams import spawn_streams
from mlla_graph.sim import semantic
from mlla_graph.sim.semantic import simulate_frames
from mlla_graph.stereo import StereoModel
from mlla_graph.types import LandmarkClass, Landmarks
from mlla_graph.world.scene import Scene, generate_scene
from mlla_graph.world.terrain import Terrain, carve_craters

CFG = Config()
CAMERA = PinholeCamera.from_config(CFG.camera)
STEREO = StereoModel.from_config(CFG)
# Body pose that puts the camera at (0.5, 0, 0.875) looking east (+x), level.
P_BinG = np.array([0.0, -CFG.camera.p_CinB_m[1], 0.8])
P_CinG = P_BinG + np.array(CFG.camera.p_CinB_m)
NOISELESS = DetectorConfig(size_noise_rel=0.0, bbox_noise_px=0.0)


def _grid(heights_of_x=None) -> Terrain:
    x = np.arange(-60.0, 160.0 + 1e-9, 0.5)
    y = np.arange(-80.0, 80.0 + 1e-9, 0.5)
    h = np.zeros(len(x)) if heights_of_x is None else heights_of_x(x)
    return Terrain.from_heights(x, y, np.repeat(h[:, None], len(y), axis=1))


def _rocks(xy, size, terrain: Terrain, first_id: int = 100, burial: float = 0.3) -> Landmarks:
    xy = np.asarray(xy, dtype=float).reshape(-1, 2)
    size = np.broadcast_to(np.asarray(size, dtype=float), (len(xy), 3))
    z = terrain.height(xy[:, 0], xy[:, 1]) + (0.5 - burial) * size[:, 2]
    return Landmarks(
        id=first_id + np.arange(len(xy), dtype=np.int64),
        cls=np.full(len(xy), LandmarkClass.ROCK, dtype=np.int8),
        position_m=np.column_stack([xy, z]),
        size_m=np.array(size),
    )


def _craters(xy, diameter, rimmed, terrain: Terrain) -> tuple[Terrain, Landmarks]:
    """Craters carved into ``terrain``; returns the carved terrain and the craters."""
    xy = np.asarray(xy, dtype=float).reshape(-1, 2)
    d = np.broadcast_to(np.asarray(diameter, dtype=float), (len(xy),))
    cls = np.where(rimmed, LandmarkClass.CRATER_RIMMED, LandmarkClass.CRATER_FLAT)
    craters = Landmarks(
        id=np.arange(len(xy), dtype=np.int64),
        cls=np.broadcast_to(cls, (len(xy),)).astype(np.int8),
        position_m=np.column_stack([xy, terrain.height(xy[:, 0], xy[:, 1])]),
        size_m=np.column_stack([d, d, np.zeros(len(xy))]),
    )
    carved, dz = carve_craters(terrain, craters, CFG.craters)
    craters = Landmarks(
        id=craters.id, cls=craters.cls, position_m=craters.position_m + np.outer(dz, [0, 0, 1]), size_m=craters.size_m
    )
    return carved, craters


def _one_frame(scene: Scene, det_cfg: DetectorConfig = NOISELESS, seed: int = 0, p_BinG=P_BinG):
    rngs = spawn_streams(seed)
    frames = simulate_frames(
        scene, np.zeros(1), np.eye(3)[None], np.asarray(p_BinG)[None], CAMERA, STEREO, det_cfg, rngs["stereo"], rngs["detector"]
    )
    return frames[0].detections


def _ids(dets) -> set[int]:
    return {d.true_id for d in dets}


def test_rock_and_crater_hidden_behind_a_ridge():
    def ridge(x):
        return 1.5 * np.exp(-(((x - 15.0) / 1.5) ** 2))

    for heights in (None, ridge):
        terrain = _grid(heights)
        carved, craters = _craters([(40.0, 3.0)], 4.0, False, terrain)
        scene = Scene(carved, craters, _rocks([(30.0, 0.0)], (0.8, 0.6, 0.5), carved))
        seen = _ids(_one_frame(scene))
        assert seen == ({0, 100} if heights is None else set())


def test_nearer_rock_occludes_a_farther_one():
    terrain = _grid()
    far = _rocks([(30.0, 0.0)], (0.4, 0.4, 0.3), terrain, first_id=100)
    big_in_line = _rocks([(10.0, 0.0)], (1.5, 1.5, 1.5), terrain, first_id=200)
    big_aside = _rocks([(10.0, 4.0)], (1.5, 1.5, 1.5), terrain, first_id=200)
    assert _ids(_one_frame(Scene(terrain, Landmarks.empty(), Landmarks.concat(far, big_in_line)))) == {200}
    assert _ids(_one_frame(Scene(terrain, Landmarks.empty(), Landmarks.concat(far, big_aside)))) == {100, 200}
    # A small rock in front of a large one does not hide it.
    small_in_front = _rocks([(10.0, 0.0)], (0.2, 0.2, 0.15), terrain, first_id=300)
    large_behind = _rocks([(30.0, 0.0)], (2.0, 2.0, 1.6), terrain, first_id=400)
    assert _ids(_one_frame(Scene(terrain, Landmarks.empty(), Landmarks.concat(small_in_front, large_behind)))) == {300, 400}


def test_rimmed_crater_needs_a_view_over_its_rim():
    terrain = _grid()
    # Same 4 m crater at 8 m (looking down into it) and at 40 m (grazing over the rim).
    for x, rimmed, seen in ((8.5, True, True), (40.5, True, False), (40.5, False, True)):
        carved, craters = _craters([(x, 0.0)], 4.0, rimmed, terrain)
        dets = _one_frame(Scene(carved, craters, Landmarks.empty()))
        assert (len(dets) == 1) is seen, (x, rimmed)
        if seen:
            assert dets[0].cls == (LandmarkClass.CRATER_RIMMED if rimmed else LandmarkClass.CRATER_FLAT)


def test_crater_at_grazing_elevation_is_invisible():
    terrain = _grid()
    # Camera 0.875 m up: a crater at 120 m is seen 0.42 deg over its rim plane.
    carved, craters = _craters([(120.5, 0.0)], 6.0, False, terrain)
    scene = Scene(carved, craters, Landmarks.empty())
    assert _one_frame(scene) == ()
    assert len(_one_frame(scene, NOISELESS.model_copy(update={"min_crater_view_elevation_deg": 0.3}))) == 1


def test_box_touching_the_image_border_is_partial():
    terrain = _grid()
    # Bearings 29.6 deg right (box crosses the right edge) and straight ahead.
    y_edge = -20.0 * np.tan(np.radians(29.6))
    rocks = _rocks([(20.5, y_edge), (20.5, 0.0)], (0.8, 0.8, 0.6), terrain)
    dets = {d.true_id: d for d in _one_frame(Scene(terrain, Landmarks.empty(), rocks))}
    assert set(dets) == {100, 101}
    edge, centre = dets[100], dets[101]
    assert edge.partial and edge.bbox_px[2] == CAMERA.width_px
    assert not centre.partial
    u0, v0, u1, v1 = centre.bbox_px
    assert 0 < u0 < CAMERA.cx_px < u1 < CAMERA.width_px and 0 < v0 < v1 < CAMERA.height_px
    # Detections are ordered by box centre u.
    assert [d.true_id for d in _one_frame(Scene(terrain, Landmarks.empty(), rocks))] == [101, 100]


def test_box_size_range_and_min_box():
    terrain = _grid()
    # A 1 m wide rock 20 m ahead: ~27.7 px box; a 0.2 m rock at 60 m: under 3 px, dropped.
    rocks = _rocks([(20.5, 0.0), (60.5, 2.0)], [(1.0, 1.0, 0.8), (0.2, 0.2, 0.15)], terrain)
    dets = _one_frame(Scene(terrain, Landmarks.empty(), rocks), NOISELESS.model_copy(update={"size_noise_rel": 0.0}))
    assert _ids(dets) == {100}
    d = dets[0]
    width = d.bbox_px[2] - d.bbox_px[0]
    assert width == pytest.approx(CAMERA.focal_px * 1.0 / 20.0, rel=0.03)
    true_range = np.linalg.norm(rocks.position_m[0] - P_CinG)
    assert d.range_m == pytest.approx(true_range, abs=4 * STEREO.sigma_depth(true_range))
    assert d.size_m == pytest.approx(1.0, rel=0.05)
    assert d.confidence > 0.85 and not d.partial


def test_range_statistics_follow_the_stereo_model():
    terrain = _grid()
    rocks = _rocks([(50.5, 0.0)], (2.0, 2.0, 1.5), terrain)
    scene = Scene(terrain, Landmarks.empty(), rocks)
    n = 400
    rngs = spawn_streams(4)
    frames = simulate_frames(
        scene, np.arange(n) * 0.2, np.repeat(np.eye(3)[None], n, 0), np.repeat(P_BinG[None], n, 0),
        CAMERA, STEREO, NOISELESS, rngs["stereo"], rngs["detector"],
    )
    ranges = np.array([f.detections[0].range_m for f in frames])
    d_C = rocks.position_m[0] - P_CinG
    true_range = np.linalg.norm(d_C)
    scale = true_range / d_C[0]  # Euclidean range over depth along the bearing
    sigma = STEREO.sigma_depth(d_C[0]) * scale
    assert ranges.std() == pytest.approx(sigma, rel=0.12)
    # Raw (not bias-corrected): the mean sits above the truth by about Z sigma_d^2 / d^2.
    bias = true_range * (STEREO.disparity_sigma_px / (STEREO.bf / d_C[0])) ** 2
    assert ranges.mean() - true_range == pytest.approx(bias, abs=3 * sigma / np.sqrt(n) + 0.3 * bias)


@pytest.fixture(scope="module")
def default_run():
    """The paper scene with a straight 24 m drive east at 1 m/s, 5 Hz frames."""
    rngs = spawn_streams(21)
    scene = generate_scene(CFG, rngs)
    t = np.arange(120) * 0.2
    x = -100.0 + t
    y = np.zeros_like(t)
    p = np.column_stack([x, y, scene.terrain.height(x, y) + 0.8])
    R = np.repeat(np.eye(3)[None], len(t), 0)
    return scene, t, R, p


def _run(default_run, det_cfg: DetectorConfig, seed: int = 5, n_frames: int | None = None):
    scene, t, R, p = (a[:n_frames] if isinstance(a, np.ndarray) else a for a in default_run)
    rngs = spawn_streams(seed)
    return simulate_frames(scene, t, R, p, CAMERA, STEREO, det_cfg, rngs["stereo"], rngs["detector"])


def _fields(frame):
    return [(d.cls, d.bbox_px, d.confidence, d.range_m, d.size_m, d.partial, d.true_id) for d in frame.detections]


def test_same_seed_gives_identical_frames(default_run):
    a = _run(default_run, CFG.detector)
    b = _run(default_run, CFG.detector)
    assert len(a) == len(b) == 120
    assert [f.t_s for f in a] == list(default_run[1])
    assert all(_fields(fa) == _fields(fb) for fa, fb in zip(a, b))
    n_det = np.array([len(f.detections) for f in a])
    assert n_det.mean() > 20  # the scene is busy: many craters and rocks in view
    c = _run(default_run, CFG.detector, seed=6, n_frames=5)
    assert all(_fields(fa) != _fields(fc) for fa, fc in zip(a, c))


def test_detector_settings_leave_stereo_ranges_unchanged(default_run):
    clean = _run(default_run, CFG.detector)
    noisy_cfg = DetectorConfig(
        omission_rate=0.3, commission_rate=2.0, class_confusion=0.2, bbox_noise_px=2.0, size_noise_rel=0.2, min_box_px=5.0
    )
    noisy = _run(default_run, noisy_cfg)
    n_common = n_fp = n_confused = 0
    n_clean = sum(len(f.detections) for f in clean)
    for fc, fn in zip(clean, noisy):
        ranges = {d.true_id: d.range_m for d in fc.detections}
        classes = {d.true_id: d.cls for d in fc.detections}
        for d in fn.detections:
            if d.true_id < 0:
                n_fp += 1
                assert d.confidence < 0.9
                continue
            assert d.true_id in ranges  # the noisy detector sees no landmark the clean one misses
            assert d.range_m == ranges[d.true_id]  # bit-identical stereo range
            n_common += 1
            n_confused += d.cls != classes[d.true_id]
    assert 0.5 * n_clean < n_common < 0.75 * n_clean  # omission 0.3 (and larger min box)
    assert n_fp == pytest.approx(2.0 * len(clean), rel=0.15)
    assert n_confused == pytest.approx(0.2 * n_common, rel=0.15)


def test_bad_input_raises(default_run):
    scene, t, R, p = default_run
    rngs = spawn_streams(0)
    args = (CAMERA, STEREO, CFG.detector, rngs["stereo"], rngs["detector"])
    with pytest.raises(ValueError, match="R_BtoG"):
        simulate_frames(scene, t, R[:-1], p, *args)
    with pytest.raises(ValueError, match="p_BinG"):
        simulate_frames(scene, t, R, p[:, :2], *args)
    with pytest.raises(ValueError, match="times_s"):
        simulate_frames(scene, t[:, None], R, p, *args)
    with pytest.raises(ValueError, match="no landmarks"):
        simulate_frames(Scene(scene.terrain, Landmarks.empty(), Landmarks.empty()), t, R, p, *args)
    with pytest.raises(ValueError, match="Scene"):
        simulate_frames(scene.landmarks, t, R, p, *args)


def test_crater_reaching_behind_the_camera_is_partial():
    # A 20 m crater centred 5.5 m ahead: the camera stands over its bowl and the rim
    # circle passes behind it, so the box comes from the rim points in front.
    terrain = _grid()
    carved, craters = _craters([(6.0, 0.0)], 20.0, False, terrain)
    dets = _one_frame(Scene(carved, craters, Landmarks.empty()))
    assert len(dets) == 1
    d = dets[0]
    assert d.partial
    assert d.bbox_px[0] == 0.0 and d.bbox_px[2] == CAMERA.width_px


def test_grid_prefilter_loses_no_landmark(default_run, monkeypatch):
    """The cell prefilter gives the same frames as testing every landmark of the scene."""
    fast = _run(default_run, CFG.detector, n_frames=20)
    monkeypatch.setattr(semantic, "_near_landmarks", lambda geo, *args: np.arange(len(geo.id)))
    brute = _run(default_run, CFG.detector, n_frames=20)
    assert sum(len(f.detections) for f in fast) > 0
    assert all(_fields(a) == _fields(b) for a, b in zip(fast, brute))
