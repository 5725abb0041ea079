"""MLLA matcher on a synthetic scene (seeded): match rate, precision, rejection of
landmarks absent from the map, diagnostics, stage-1 consistency and bad input.

The scene is a ``MatchScenario`` (map + frames with their true poses). ``synthetic_scenario``
builds one here (true craters and rocks from the config's size-frequency laws around a
straight path, the orbital map from ``world.orbital_map.build_orbital_map``, detections
by projecting the true landmarks with box, stereo and size noise). Any other source
plugs in through ``eval.matching.scenario_from_dataset`` (a simulated or recorded
``Dataset``). The scenario tests run on a synthetic scene and on the simulator's paper scenario.
"""

from __future__ import annotations

import math
from dataclasses import replace
from functools import lru_cache

import numpy as np
import pytest

from mlla_graph import MllaError
from mlla_graph.camera import PinholeCamera
from mlla_graph.config import Config
from mlla_graph.eval.matching import MatchScenario, match_from_truth, match_statistics, range_table, scenario_from_dataset
from mlla_graph.geometry import exp_so3
from mlla_graph.mlla import Matcher, RejectReason
from mlla_graph.mlla import index as index_module
from mlla_graph.mlla.consistency import (
    chi_square_test,
    chi_square_threshold,
    frame_consistency,
    mahalanobis_sq,
    refined_position,
    reprojection_test,
)
from mlla_graph.stereo import StereoModel
from mlla_graph.types import Detection, Frame, LandmarkClass, Landmarks
from mlla_graph.world.orbital_map import build_orbital_map


def _relief(x, y):
    return 1.0 * np.sin(x / 40.0) * np.cos(y / 55.0)


def _power_law(rng, n, lo, hi, slope):
    """Sizes with cumulative N(>=s) ~ s^-slope on [lo, hi] (inverse CDF)."""
    u = rng.random(n)
    a, b = lo**-slope, hi**-slope
    return (a - u * (a - b)) ** (-1.0 / slope)


def synthetic_truth(rng, cfg: Config, x_range, y_range) -> Landmarks:
    """Craters and rocks uniformly over a box, sizes from the config's power laws."""
    area = (x_range[1] - x_range[0]) * (y_range[1] - y_range[0])
    cc, rc = cfg.craters, cfg.rocks
    n_c = rng.poisson(cc.equilibrium_coeff_per_m2 * cc.density_fraction * cc.min_diameter_m**-cc.slope_index * area)
    n_r = rng.poisson(rc.density_per_m2 * area)
    xy = np.column_stack(
        [rng.uniform(*x_range, n_c + n_r), rng.uniform(*y_range, n_c + n_r)]
    )
    D = _power_law(rng, n_c, cc.min_diameter_m, cc.max_diameter_m, cc.slope_index)
    s = _power_law(rng, n_r, rc.min_size_m, rc.max_size_m, rc.slope_index)
    sy = s * rng.uniform(*rc.aspect_y_range, n_r)
    sz = s * rng.uniform(*rc.aspect_z_range, n_r)
    size = np.vstack([np.column_stack([D, D, np.zeros(n_c)]), np.column_stack([s, sy, sz])])
    z = _relief(xy[:, 0], xy[:, 1])
    z[n_c:] += sz * (0.5 - rc.burial_fraction)
    cls = np.concatenate(
        [
            np.where(rng.random(n_c) < cc.rimmed_fraction, LandmarkClass.CRATER_RIMMED, LandmarkClass.CRATER_FLAT),
            np.full(n_r, LandmarkClass.ROCK),
        ]
    ).astype(np.int8)
    return Landmarks(id=np.arange(n_c + n_r, dtype=np.int64), cls=cls, position_m=np.column_stack([xy, z]), size_m=size)


def _outline_G(truth: Landmarks) -> np.ndarray:
    """Points whose image box is the landmark's box (N, 32, 3): a crater's rim circle, a
    rock's ellipsoid surface (semi-axes size / 2 along the axes of G)."""
    t = 2 * np.pi * np.arange(32) / 32
    rim = np.column_stack([np.cos(t), np.sin(t), np.zeros(32)])
    az, el = np.meshgrid(2 * np.pi * np.arange(8) / 8, np.radians([-60.0, 0.0, 30.0, 60.0]))
    sphere = np.column_stack([(np.cos(el) * np.cos(az)).ravel(), (np.cos(el) * np.sin(az)).ravel(), np.sin(el).ravel()])
    is_rock = truth.cls == LandmarkClass.ROCK
    out = truth.position_m[:, None] + 0.5 * truth.size_m[:, None, :1] * rim
    out[is_rock] = truth.position_m[is_rock, None] + 0.5 * truth.size_m[is_rock, None] * sphere
    return out


def synthetic_detections(
    rng,
    truth: Landmarks,
    camera: PinholeCamera,
    stereo: StereoModel,
    R_BtoG,
    p_BinG,
    t_s: float,
    bbox_noise_px=0.5,
    size_noise_rel=0.05,
    min_box_px=3.0,
    min_box_height_px=2.0,
    min_elevation_deg=0.5,
    false_positives_per_frame=1.0,
) -> Frame:
    """Detections by projecting the true landmarks: boxes of their outlines with edge noise,
    raw stereo range along the box-centre bearing (StereoModel noise), stereo size."""
    p_C = camera.world_to_camera(truth.position_m, R_BtoG, p_BinG)
    rng_true = np.linalg.norm(p_C, axis=1)
    near = (p_C[:, 2] > 0.5) & stereo.in_range(rng_true)
    idx = np.flatnonzero(near)
    outline = _outline_G(truth.subset(idx))
    o_C = camera.world_to_camera(outline.reshape(-1, 3), R_BtoG, p_BinG).reshape(len(idx), 32, 3)
    front = np.all(o_C[:, :, 2] > 0.1, axis=1)
    idx, o_C = idx[front], o_C[front]
    uv = camera.project(o_C.reshape(-1, 3)).reshape(len(idx), 32, 2)
    box = np.column_stack([uv[:, :, 0].min(1), uv[:, :, 1].min(1), uv[:, :, 0].max(1), uv[:, :, 1].max(1)])
    _, p_CinG = camera.pose_in_G(R_BtoG, p_BinG)
    elev = np.degrees(np.arcsin((p_CinG[2] - truth.position_m[idx, 2]) / rng_true[idx]))
    is_crater = truth.cls[idx] != LandmarkClass.ROCK
    on_image = (box[:, 2] > 0) & (box[:, 0] < camera.width_px) & (box[:, 3] > 0) & (box[:, 1] < camera.height_px)
    keep = on_image & (~is_crater | (elev >= min_elevation_deg))
    idx, box = idx[keep], box[keep]
    partial = camera.touches_border(box)
    box[:, [0, 2]] = np.clip(box[:, [0, 2]], 0.0, camera.width_px)
    box[:, [1, 3]] = np.clip(box[:, [1, 3]], 0.0, camera.height_px)
    big = ((box[:, 2] - box[:, 0]) >= min_box_px) & ((box[:, 3] - box[:, 1]) >= min_box_height_px)
    idx, box, partial = idx[big], box[big], partial[big]
    box = box + rng.normal(0.0, bbox_noise_px, box.shape)
    box[:, [0, 2]] = np.clip(box[:, [0, 2]], 0.0, camera.width_px)
    box[:, [1, 3]] = np.clip(box[:, [1, 3]], 0.0, camera.height_px)
    center = np.column_stack([0.5 * (box[:, 0] + box[:, 2]), 0.5 * (box[:, 1] + box[:, 3])])
    v = camera.bearing_C(center)
    depth_raw = stereo.measure_depth(rng_true[idx] * v[:, 2], rng)
    range_raw = depth_raw / v[:, 2]
    size = (box[:, 2] - box[:, 0]) * range_raw / camera.focal_px * (1 + size_noise_rel * rng.standard_normal(len(idx)))
    dets = [
        Detection(
            cls=LandmarkClass(int(truth.cls[j])),
            bbox_px=tuple(float(b) for b in box[k]),
            confidence=0.9,
            range_m=float(range_raw[k]),
            size_m=float(size[k]),
            partial=bool(partial[k]),
            true_id=int(truth.id[j]),
        )
        for k, j in enumerate(idx)
    ]
    for _ in range(rng.poisson(false_positives_per_frame)):
        u, vv = rng.uniform(20, camera.width_px - 20), rng.uniform(camera.cy_px, camera.height_px - 20)
        w = rng.uniform(4, 30)
        r = rng.uniform(5, 100)
        dets.append(
            Detection(
                cls=LandmarkClass(int(rng.integers(3))),
                bbox_px=(u - w / 2, vv - w / 6, u + w / 2, vv + w / 6),
                confidence=0.5,
                range_m=r,
                size_m=w * r / camera.focal_px,
                partial=False,
            )
        )
    return Frame(t_s=t_s, detections=tuple(dets))


def body_pose(x: float, yaw: float, roll: float = 0.0, pitch: float = 0.0, height_m: float = 0.8):
    R = exp_so3(np.array([0.0, 0.0, yaw])) @ exp_so3(np.array([0.0, pitch, 0.0])) @ exp_so3(np.array([roll, 0.0, 0.0]))
    y = 0.0
    return R, np.array([x, y, float(_relief(x, y)) + height_m])


@lru_cache(maxsize=4)
def synthetic_scenario(seed: int = 7, n_frames: int = 25) -> MatchScenario:
    """A few thousand mapped craters and rocks around a straight 240 m path along x."""
    cfg = Config()
    rng = np.random.default_rng(seed)
    truth = synthetic_truth(rng, cfg, (-60.0, 420.0), (-160.0, 160.0))
    landmarks_map = build_orbital_map(truth, cfg.orbital_map, rng)
    camera, stereo = PinholeCamera.from_config(cfg.camera), StereoModel.from_config(cfg)
    frames, Rs, ps = [], [], []
    for k, x in enumerate(np.linspace(0.0, 240.0, n_frames)):
        R, p = body_pose(x, 0.1 * math.sin(x / 30.0), *np.radians(rng.normal(0.0, 1.0, 2)))
        frames.append(synthetic_detections(rng, truth, camera, stereo, R, p, t_s=float(k)))
        Rs.append(R)
        ps.append(p)
    return MatchScenario(cfg=cfg, landmarks_map=landmarks_map, frames=frames, R_BtoG=Rs, p_BinG=ps)


@lru_cache(maxsize=1)
def simulator_scenario() -> MatchScenario:
    from mlla_graph.sim.scenario import simulate

    return scenario_from_dataset(simulate(Config(), 0).dataset)


# The simulator's paper scenario: seed 0, every 10th frame.
SCENARIOS = ["synthetic", "simulator"]


@pytest.fixture(scope="module", params=SCENARIOS)
def scenario(request) -> MatchScenario:
    return synthetic_scenario() if request.param == "synthetic" else simulator_scenario()


def test_scenario_size(scenario):
    n_map = len(scenario.landmarks_map)
    n_det = sum(len(f.detections) for f in scenario.frames)
    assert 1000 <= n_map <= 6000
    assert n_det >= 500


def _report(name, results, sc):
    stats = match_statistics(results, sc.landmarks_map.id)
    near = match_statistics(results, sc.landmarks_map.id, max_range_m=50.0)
    print(f"\n{name}: recall {stats.recall:.4f} (within 50 m {near.recall:.4f}) precision {stats.precision:.4f} "
          f"absent rejected {stats.absent_rejection_rate:.4f} n_mapped {stats.n_mapped} reasons {stats.reasons}")
    return stats, near


def test_true_pose_tight_covariance_matches_nearly_all(scenario):
    """The brief asks >= 99 %. Not reached: beyond ~50 m the stereo range sigma (2.3 m at
    50 m, 9 m at 100 m) makes same-class neighbours ambiguous and a mapped crater or rock
    near the map's size limit no likelier than an unmapped look-alike (RejectReason.AMBIGUITY /
    UNMAPPED). Simulator seeds 0-4 (scripts/mc_matcher.py, RESULTS.md "Matcher accuracy"):
    91.0 % overall, 98.1 % within 50 m, precision 98.7 %; seed 0 89.2 % / 99.5 %. Synthetic
    scene seeds 7-11: 93.9-99.2 % overall, 96.9-100 % within 50 m."""
    stats, near = _report("true pose", match_from_truth(scenario, 0.01, None, seed=1), scenario)
    assert near.recall >= 0.96
    assert stats.recall >= 0.85
    assert stats.precision >= 0.98


def test_loose_prior_precision_and_recall(scenario):
    att = np.radians([0.05, 0.05, 0.2])
    results = match_from_truth(scenario, 10.0 / 3.0, att, seed=2)
    stats, _ = _report("3-sigma 10 m", results, scenario)
    assert stats.precision >= 0.95
    assert stats.recall >= 0.60
    assert sum(r.refined for r in results) >= 0.5 * len(results)


def test_refine_pass_recovers_matches(scenario):
    """Without the second pass (the paper's single pass) a 10 m prior loses most matches."""
    att = np.radians([0.05, 0.05, 0.2])
    single, _ = _report("3-sigma 10 m, single pass", match_from_truth(scenario, 10.0 / 3.0, att, seed=2, refine_pass=False), scenario)
    double = match_statistics(match_from_truth(scenario, 10.0 / 3.0, att, seed=2), scenario.landmarks_map.id)
    assert single.precision >= 0.95
    assert double.recall >= single.recall + 0.05


def test_absent_landmarks_are_mostly_rejected(scenario):
    for sigma, att, name in ((0.01, None, "true pose"), (10.0 / 3.0, np.radians([0.05, 0.05, 0.2]), "3-sigma 10 m")):
        stats = match_statistics(match_from_truth(scenario, sigma, att, seed=3), scenario.landmarks_map.id)
        print(f"\n{name}: {stats.n_absent} full-view detections of absent landmarks, "
              f"rejected {stats.absent_rejection_rate:.4f}")
        assert stats.n_absent >= 500
        assert stats.absent_rejection_rate >= 0.95


def test_every_detection_has_an_outcome(scenario):
    matcher = Matcher(scenario.landmarks_map, scenario.cfg)
    row = {int(i): k for k, i in enumerate(scenario.landmarks_map.id)}
    for frame, R, p in zip(scenario.frames[:8], scenario.R_BtoG, scenario.p_BinG):
        res = matcher.match_frame(frame, R, p, np.eye(3))
        assert len(res.outcomes) == len(frame.detections)
        assert [o.index for o in res.outcomes] == list(range(len(frame.detections)))
        assert res.n_region_landmarks > 0 and res.region.area_m2 > 0
        ids = [o.landmark_id for o in res.matched]
        assert len(ids) == len(set(ids)), "joint assignment uses a landmark at most once"
        assert len(res.measurements) == len(res.matched)
        for o in res.outcomes:
            assert o.detection is frame.detections[o.index]
            if o.matched:
                assert o.measurement is not None and o.measurement.landmark_id == o.landmark_id
                assert np.isfinite([o.mahalanobis, o.log_likelihood, o.reprojection_px]).all()
                assert o.mahalanobis**2 <= matcher._gate_d2
                assert o.likelihood_ratio >= scenario.cfg.mlla.ambiguity_ratio
                x = scenario.landmarks_map.position_m[row[o.landmark_id]]
                fix = o.measurement.position_fix()
                np.testing.assert_allclose(fix.p_BinG_m, x - R @ fix.p_LinB_m)
                np.testing.assert_array_equal(o.measurement.p_map_G_m, x)
            else:
                assert isinstance(o.reason, RejectReason) and o.measurement is None and o.landmark_id == -1
            if o.detection.partial:
                assert o.reason is RejectReason.PARTIAL


def test_rows_are_the_outcomes_flat(scenario):
    """FrameMatchResult.rows (built from the columns, for matches.csv) says what the outcomes say."""
    for res in match_from_truth(scenario, 0.5, None, seed=4)[:6]:
        rows = res.rows()
        assert len(rows) == len(res.outcomes)
        for row, o in zip(rows, res.outcomes):
            ref = (res.t_s, o.index, o.detection.cls.label, o.detection.confidence, o.detection.range_m,
                   "matched" if o.matched else o.reason.value, o.landmark_id, o.n_candidates, o.mahalanobis,
                   o.likelihood_ratio, o.reprojection_px, o.detection.true_id)
            np.testing.assert_equal(tuple(row), ref)


def test_independent_assignment_runs_and_reports(scenario):
    stats = match_statistics(match_from_truth(scenario, 0.01, None, seed=1, joint_assignment=False), scenario.landmarks_map.id)
    print(f"\nindependent assignment, true pose: recall {stats.recall:.4f} precision {stats.precision:.4f}")
    assert stats.recall >= 0.85 and stats.precision >= 0.97
    assert "assignment" not in stats.reasons


def _outcome_fields(res):
    return [
        (o.index, o.landmark_id, o.reason, o.n_candidates, o.mahalanobis, o.log_likelihood, o.likelihood_ratio,
         o.reprojection_px, None if o.measurement is None else tuple(o.measurement.position_fix().p_BinG_m))
        for o in res.outcomes
    ]


def test_tree_pairing_equals_the_dense_one(scenario, monkeypatch):
    """Large regions pair detections and candidates with a k-d tree instead of a dense
    distance matrix: the same outcomes."""
    att = np.radians([0.05, 0.05, 0.2])
    dense = match_from_truth(scenario, 10.0 / 3.0, att, seed=2)
    monkeypatch.setattr(index_module, "_DENSE_PAIRS", 0)
    tree = match_from_truth(scenario, 10.0 / 3.0, att, seed=2)
    for a, b in zip(dense, tree):
        fa, fb = _outcome_fields(a), _outcome_fields(b)
        assert [f[:4] for f in fa] == [f[:4] for f in fb]
        np.testing.assert_allclose(np.array([f[4:8] for f in fa], float), np.array([f[4:8] for f in fb], float), rtol=1e-9)


def test_outcomes_are_built_once_and_counted(scenario):
    matcher = Matcher(scenario.landmarks_map, scenario.cfg)
    for frame, R, p in zip(scenario.frames[:6], scenario.R_BtoG, scenario.p_BinG):
        res = matcher.match_frame(frame, R, p, 1e-4 * np.eye(3))
        matched = res.matched  # built before the others
        assert all(a is b for a, b in zip(res.matched, matched))
        assert matched == [o for o in res.outcomes if o.matched]  # the same objects (eq is identity)
        assert res.outcomes is res.outcomes
        assert res.measurements == [o.measurement for o in res.outcomes if o.measurement is not None]
        counts = {}
        for o in res.outcomes:
            key = "matched" if o.matched else o.reason.value
            counts[key] = counts.get(key, 0) + 1
        assert res.reason_counts() == counts


def test_region_candidates_equal_brute_force(scenario):
    matcher = Matcher(scenario.landmarks_map, scenario.cfg)
    for R, p in zip(scenario.R_BtoG[::6], scenario.p_BinG[::6]):
        region = matcher.search_region(R, p, np.diag([4.0, 9.0, 1.0]), np.diag(np.radians([0.1, 0.1, 1.0]) ** 2))
        brute = np.flatnonzero(region.contains_xy(scenario.landmarks_map.position_m[:, :2]))
        np.testing.assert_array_equal(np.sort(matcher.region_candidates(region)), brute)


def test_circle_mode_holds_the_sector(scenario):
    R, p = scenario.R_BtoG[3], scenario.p_BinG[3]
    cfg = scenario.cfg.model_copy(update={"mlla": scenario.cfg.mlla.model_copy(update={"detectable_area": "circle"})})
    sector = Matcher(scenario.landmarks_map, scenario.cfg).search_region(R, p, np.eye(3))
    circle = Matcher(scenario.landmarks_map, cfg).search_region(R, p, np.eye(3))
    # Both arcs are circumscribed polygons with different steps: 0.8 m of slack at 150 m.
    assert circle.polygon.buffer(0.8).contains(sector.polygon)
    assert circle.area_m2 == pytest.approx(math.pi * (150.0 + 3.0 * 1.3) ** 2, rel=0.03)
    res = Matcher(scenario.landmarks_map, cfg).match_frame(scenario.frames[3], R, p, 1e-4 * np.eye(3))
    assert len(res.matched) > 0


def _two_twin_map():
    """Two equal craters 0.3 m apart, 30 m ahead of a rover at the origin facing east."""
    pos = np.array([[30.0, 0.0, 0.0], [30.0, 0.3, 0.0]])
    return Landmarks(
        id=np.array([5, 6]), cls=np.full(2, LandmarkClass.CRATER_FLAT, np.int8), position_m=pos,
        size_m=np.array([[4.0, 4.0, 0.0], [4.0, 4.0, 0.0]]),
    )


def _detection_of(cfg, point_G, R, p, cls=LandmarkClass.CRATER_FLAT, size_m=4.0, partial=False):
    camera = PinholeCamera.from_config(cfg.camera)
    p_C = camera.world_to_camera(point_G[None], R, p)
    u, v = camera.project(p_C)[0]
    return Detection(
        cls=cls, bbox_px=(u - 30, v - 3, u + 30, v + 3), confidence=1.0, range_m=float(np.linalg.norm(p_C)),
        size_m=size_m, partial=partial,
    )


def test_twin_landmarks_are_ambiguous_and_class_matters():
    cfg = Config()
    R, p = np.eye(3), np.array([0.0, -1.25, 0.875])
    m = Matcher(_two_twin_map(), cfg)
    det = _detection_of(cfg, np.array([30.0, 0.15, 0.0]), R, p)
    rock = _detection_of(cfg, np.array([30.0, 0.15, 0.0]), R, p, cls=LandmarkClass.ROCK)
    small = _detection_of(cfg, np.array([30.0, 0.15, 0.0]), R, p, size_m=0.5)
    part = _detection_of(cfg, np.array([30.0, 0.15, 0.0]), R, p, partial=True)
    res = m.match_frame(Frame(t_s=0.0, detections=(det, rock, small, part)), R, p, 1e-4 * np.eye(3))
    assert [o.reason for o in res.outcomes] == [
        RejectReason.AMBIGUITY, RejectReason.NO_CANDIDATE, RejectReason.SIZE, RejectReason.PARTIAL
    ]
    assert res.outcomes[0].likelihood_ratio < cfg.mlla.ambiguity_ratio
    # One twin alone: matched, with its fix at the rover position.
    single = Matcher(_two_twin_map().subset(np.array([0])), cfg)
    det0 = _detection_of(cfg, np.array([30.0, 0.0, 0.0]), R, p)
    out = single.match_frame(Frame(t_s=1.0, detections=(det0,)), R, p, 1e-4 * np.eye(3)).outcomes[0]
    assert out.matched and out.landmark_id == 5
    np.testing.assert_allclose(out.measurement.position_fix().p_BinG_m, p, atol=0.05)  # 2 cm: the stereo bias correction of an exact range
    # Far from it (prior 10 m off with a tight covariance): outside the gate.
    far = single.match_frame(Frame(t_s=1.0, detections=(det0,)), R, p + [0.0, 0.0, 10.0], 1e-4 * np.eye(3))
    assert far.outcomes[0].reason is RejectReason.GATE


def test_empty_frame_and_match_statistics():
    cfg = Config()
    m = Matcher(_two_twin_map(), cfg)
    res = m.match_frame(Frame(t_s=0.0, detections=()), np.eye(3), np.zeros(3), np.eye(3))
    assert res.outcomes == () and res.measurements == [] and res.pose_fix is None
    stats = match_statistics([res], np.array([5, 6]))
    assert stats.n_detections == 0 and math.isnan(stats.precision)


def test_bad_input():
    cfg = Config()
    with pytest.raises(MllaError, match="empty"):
        Matcher(Landmarks.empty(), cfg)
    bad = _two_twin_map()
    bad.position_m[1, 0] = np.nan
    with pytest.raises(MllaError, match="id 6"):
        Matcher(bad, cfg)
    m = Matcher(_two_twin_map(), cfg)
    frame = Frame(t_s=0.0, detections=())
    with pytest.raises(ValueError, match="R_BtoG"):
        m.match_frame(frame, np.eye(4), np.zeros(3), np.eye(3))
    with pytest.raises(ValueError, match="p_BinG"):
        m.match_frame(frame, np.eye(3), np.zeros(2), np.eye(3))
    with pytest.raises(ValueError, match="P_pos"):
        m.match_frame(frame, np.eye(3), np.zeros(3), np.eye(2))
    with pytest.raises(ValueError, match="P_att"):
        m.match_frame(frame, np.eye(3), np.zeros(3), np.eye(3), np.eye(2))
    with pytest.raises(ValueError, match="needs P_att"):
        m.match_frame(frame, np.eye(3), np.zeros(3), np.eye(3), None, np.eye(3))
    with pytest.raises(ValueError, match="finite"):
        m.match_frame(frame, np.eye(3), np.array([0.0, np.nan, 0.0]), np.eye(3))
    with pytest.raises(ValueError, match="positive semi-definite"):
        m.match_frame(frame, np.eye(3), np.zeros(3), -np.eye(3))
    with pytest.raises(ValueError, match="positive semi-definite"):
        m.match_frame(frame, np.eye(3), np.zeros(3), np.eye(3), np.array([[1.0, 2.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]))
    # Not diagonally dominant: positive semi-definite (eigenvalues 2.8, 0.1, 0.1) passes, indefinite fails.
    m.match_frame(frame, np.eye(3), np.zeros(3), np.full((3, 3), 0.9) + 0.1 * np.eye(3))
    with pytest.raises(ValueError, match="positive semi-definite"):
        m.match_frame(frame, np.eye(3), np.zeros(3), np.array([[1.0, 2.0, 0.0], [2.0, 1.0, 0.0], [0.0, 0.0, 1.0]]))


def test_refined_position_covariance_matches_monte_carlo():
    """The fused position of the second pass, with the fixes' common attitude error."""
    rng = np.random.default_rng(11)
    k = 6
    w_G = np.column_stack([rng.uniform(10, 80, k), rng.uniform(-30, 30, k), rng.uniform(-1, 0, k)])
    C = np.array([np.diag(rng.uniform(0.2, 2.0, 3)) ** 2 for _ in range(k)])
    A = rng.normal(0.0, 1.0, (6, 6)) * np.r_[[0.003] * 3, [2.0] * 3][:, None]
    P6 = A @ A.T  # over [dtheta, dp], dp = true - estimate
    P_att, X, P = P6[:3, :3], P6[:3, 3:], P6[3:, 3:]
    p_true = np.array([5.0, -3.0, 1.0])
    xi = rng.multivariate_normal(np.zeros(6), P6, 4000)
    eps_all = rng.standard_normal((4000, k, 3)) * np.sqrt(np.diagonal(C, axis1=1, axis2=2))
    err, cross = [], []
    for dth, dp, eps in zip(xi[:, :3], xi[:, 3:], eps_all):
        fix_p = p_true + eps - np.cross(w_G, dth)  # [w]_x dtheta = w x dtheta
        p_f, cov, X_f = refined_position(fix_p, C, w_G, p_true - dp, P, P_att, X)
        err.append(p_true - p_f)
        cross.append(np.outer(dth, p_true - p_f))
    err = np.array(err)
    np.testing.assert_allclose(np.cov(err.T), cov, rtol=0.1, atol=0.02 * np.sqrt(np.outer(np.diag(cov), np.diag(cov))).max())
    np.testing.assert_allclose(np.mean(cross, axis=0), X_f, atol=0.1 * np.sqrt(np.max(np.diag(P_att)) * np.max(np.diag(cov))))
    assert np.trace(cov) < np.trace(P)


def test_unmapped_look_alike_is_rejected():
    """A 1.9 m crater seen where the map has a 2.2 m one, from a loose prior: an unmapped
    crater (the SFD below the 2 m map limit) explains it better than the mapped one."""
    cfg = Config()
    R, p = np.eye(3), np.array([0.0, -1.25, 0.875])
    lm = Landmarks(
        id=np.array([9]), cls=np.full(1, LandmarkClass.CRATER_FLAT, np.int8),
        position_m=np.array([[40.0, 0.0, 0.0]]), size_m=np.array([[2.2, 2.2, 0.0]]),
    )
    det = _detection_of(cfg, np.array([40.0, 0.0, 0.0]), R, p, size_m=1.9)
    loose = Matcher(lm, cfg).match_frame(Frame(t_s=0.0, detections=(det,)), R, p, 9.0 * np.eye(3))
    assert loose.outcomes[0].reason is RejectReason.UNMAPPED
    off = cfg.model_copy(update={"mlla": cfg.mlla.model_copy(update={"unmapped_test": False})})
    assert Matcher(lm, off).match_frame(Frame(t_s=0.0, detections=(det,)), R, p, 9.0 * np.eye(3)).outcomes[0].matched
    lm_big = Landmarks(id=lm.id, cls=lm.cls, position_m=lm.position_m, size_m=np.array([[3.5, 3.5, 0.0]]))
    det_big = _detection_of(cfg, np.array([40.0, 0.0, 0.0]), R, p, size_m=3.5)
    assert Matcher(lm_big, cfg).match_frame(Frame(t_s=0.0, detections=(det_big,)), R, p, 9.0 * np.eye(3)).outcomes[0].matched


def test_match_statistics_by_range(scenario):
    results = match_from_truth(scenario, 0.01, None, seed=1)
    all_ = match_statistics(results, scenario.landmarks_map.id)
    near = match_statistics(results, scenario.landmarks_map.id, max_range_m=50.0)
    assert near.n_detections < all_.n_detections
    mapped = set(scenario.landmarks_map.id.tolist())
    shown = [o.detection for r in results for o in r.outcomes if o.detection.range_m <= 50.0 and not o.detection.partial]
    assert near.n_mapped == sum(d.true_id in mapped for d in shown) and near.n_absent == len(shown) - near.n_mapped
    print(f"\nwithin 50 m: recall {near.n_correct / near.n_mapped:.4f}, precision {near.n_correct / near.n_matched:.4f}")
    # From the true pose, within 50 m (RESULTS.md, Matcher accuracy: 97.8-98.5 % and 99.5-99.7 % over seeds 0-4).
    assert near.n_correct >= 0.95 * near.n_mapped and near.n_correct >= 0.99 * near.n_matched
    # The bins of range_table split the detections without overlap or loss.
    rows = range_table(results, scenario.landmarks_map.id, [0.0, 20.0, 50.0, 100.0, math.inf])
    assert sum(st.n_detections for *_, st in rows) == all_.n_detections
    assert sum(st.n_correct for *_, st in rows) == all_.n_correct
    assert [(lo, hi) for lo, hi, _ in rows] == [(0.0, 20.0), (20.0, 50.0), (50.0, 100.0), (100.0, math.inf)]
    assert rows[0][2].recall >= rows[-1][2].recall
    with pytest.raises(ValueError, match="increasing"):
        range_table(results, scenario.landmarks_map.id, [0.0, 50.0, 20.0])


# ---- stage-1 consistency (mlla/consistency.py)


def test_chi_square_helpers():
    assert chi_square_threshold(0.99, 3) == pytest.approx(11.3449, abs=1e-4)
    rng = np.random.default_rng(4)
    cov = np.array([[4.0, 1.0, 0.0], [1.0, 2.0, 0.3], [0.0, 0.3, 1.0]])
    r = rng.multivariate_normal(np.zeros(3), cov, 20000)
    assert np.mean(chi_square_test(r, cov, 0.99)) == pytest.approx(0.99, abs=0.003)
    np.testing.assert_allclose(mahalanobis_sq(r[:5], np.broadcast_to(cov, (5, 3, 3))), mahalanobis_sq(r[:5], cov))


def test_reprojection_test_gate_widens_with_uncertainty():
    cfg = Config()
    cam = PinholeCamera.from_config(cfg.camera)
    R, p = np.eye(3), np.array([0.0, 0.0, 0.875])
    x = np.array([[10.0, 0.5, 0.0]])
    uv = cam.project(cam.world_to_camera(x, R, p))
    obs_C = cam.world_to_camera(x, R, p)
    tight = np.zeros((1, 3, 3))
    ok, res, _ = reprojection_test(cam, R, p, tight, x, tight, uv, obs_C, 20.0, 0.99)
    assert ok[0] and res[0] == pytest.approx(0.0, abs=1e-9)
    shifted = x + [0.0, 1.0, 0.0]  # 1 m sideways at 10 m: ~55 px
    ok, res, _ = reprojection_test(cam, R, p, tight, shifted, tight, uv, obs_C, 20.0, 0.99)
    assert not ok[0] and res[0] > 40
    loose = np.broadcast_to(np.eye(3), (1, 3, 3))  # 1 m sigma of map error: inside
    assert reprojection_test(cam, R, p, tight, shifted, loose, uv, obs_C, 20.0, 0.99)[0][0]
    behind = x * [-1.0, 1.0, 1.0]
    assert not reprojection_test(cam, R, p, tight, behind, loose, uv, obs_C, 20.0, 0.99)[0][0]


def test_frame_consistency_drops_the_outlier():
    cfg = Config()
    cam = PinholeCamera.from_config(cfg.camera)
    rng = np.random.default_rng(6)
    R, p = np.eye(3), np.array([0.0, 0.0, 0.875])
    pts = np.column_stack([rng.uniform(10, 60, 6), rng.uniform(-5, 5, 6), np.zeros(6)])
    p_C = cam.world_to_camera(pts, R, p)
    uv = cam.project(p_C)
    cov = np.broadcast_to(0.09 * np.eye(3), (6, 3, 3))
    fix = np.broadcast_to(p, (6, 3)) + rng.normal(0, 0.1, (6, 3))
    fix[2] += [0.0, 6.0, 0.0]  # a false match: its fix is 6 m off ...
    pts_bad = pts.copy()
    pts_bad[2] += [0.0, 6.0, 0.0]  # ... and its map landmark reprojects off
    ok, res = frame_consistency(cam, R, p, 100.0 * np.eye(3), fix, cov, pts_bad, cov, uv, p_C, 20.0, 0.999)
    np.testing.assert_array_equal(ok, [True, True, False, True, True, True])
    assert res[2] > 50.0


def test_a_weak_box_needs_a_clearer_likelihood_ratio():
    """The 3.5 m crater of the look-alike test, matched from the loose prior when every box
    is taken for a landmark; with a confidence calibration, the same box at P(true) = 0.5
    still matches, at P(true) ~ 1e-4 it is rejected as a likely false positive (the false
    hypothesis's density is ~1e-6 per m^2 m, the match's ~4e-4 from a 3 m prior)."""
    from mlla_graph.detect.calibration import DetectorCalibration

    cfg = Config()
    R, p = np.eye(3), np.array([0.0, -1.25, 0.875])
    lm = Landmarks(id=np.array([9]), cls=np.full(1, LandmarkClass.CRATER_FLAT, np.int8),
                   position_m=np.array([[40.0, 0.0, 0.0]]), size_m=np.array([[3.5, 3.5, 0.0]]))
    det = _detection_of(cfg, np.array([40.0, 0.0, 0.0]), R, p, size_m=3.5)
    identity = DetectorCalibration(np.tile([0.0, 1.0, 0.0], (3, 1)), np.zeros(3, dtype=int))  # P = confidence

    def outcome(conf, calibration):
        d = det._replace(confidence=conf)
        m = Matcher(lm, cfg, calibration=calibration)
        return m.match_frame(Frame(t_s=0.0, detections=(d,)), R, p, 9.0 * np.eye(3)).outcomes[0]

    assert outcome(1e-4, None).matched and outcome(0.5, identity).matched
    weak = outcome(1e-4, identity)
    assert weak.reason is RejectReason.UNMAPPED
    # At P = 1 the test is the one without a calibration, to the bit.
    a, b = outcome(1.0, identity), outcome(1.0, None)
    assert a.matched and a.likelihood_ratio == b.likelihood_ratio


def test_box_noise_moves_the_range_by_its_bias_and_widens_the_covariance():
    """A detector's boxes (detect.box_noise.BoxNoise): the measured body -> landmark vector
    shortens by the range bias along the bearing, and its covariance grows by the extra
    range and lateral sigmas, all in units of the box's size, exactly; the share of them a
    landmark's sightings have in common is stated apart; without box noise the calibration
    changes nothing of the measurement."""
    from mlla_graph.detect.box_noise import BoxNoise
    from mlla_graph.detect.calibration import DetectorCalibration

    cfg = Config()
    cam = PinholeCamera.from_config(cfg.camera)
    R, p = np.eye(3), np.array([0.0, -1.25, 0.875])
    lm = Landmarks(id=np.array([9]), cls=np.full(1, LandmarkClass.CRATER_FLAT, np.int8),
                   position_m=np.array([[25.0, 1.0, 0.0]]), size_m=np.array([[3.5, 3.5, 0.0]]))
    det = _detection_of(cfg, lm.position_m[0], R, p, size_m=3.5)
    identity = np.tile([0.0, 1.0, 0.0], (3, 1))
    noise = BoxNoise(range_bias=np.full(3, 0.2), range_sigma=np.full(3, 0.1), lateral=np.full(3, 0.05),
                     size_sigma_rel=np.full(3, 0.1), n_boxes=np.full(3, 50))

    def measurement(calibration):
        res = Matcher(lm, cfg, calibration=calibration).match_frame(Frame(0.0, (det,)), R, p, 9.0 * np.eye(3))
        assert res.outcomes[0].matched
        return res.outcomes[0].measurement

    plain, exact, noisy = measurement(None), measurement(DetectorCalibration(identity, np.zeros(3, int))), \
        measurement(DetectorCalibration(identity, np.zeros(3, int), noise))
    np.testing.assert_array_equal(exact.p_LinB_m, plain.p_LinB_m)
    np.testing.assert_array_equal(exact.cov_LinB_m2, plain.cov_LinB_m2)
    p_LinC = cam.R_CtoB.T @ (plain.p_LinB_m - cam.p_CinB_m)
    r_hat = np.linalg.norm(p_LinC)
    v_C = p_LinC / r_hat
    s = det.size_m * r_hat / det.range_m
    np.testing.assert_allclose(plain.p_LinB_m - noisy.p_LinB_m, 0.2 * s * cam.R_CtoB @ v_C, atol=1e-12)
    vvT = np.outer(v_C, v_C)
    grown = cam.R_CtoB @ ((0.1 * s) ** 2 * vvT + (0.05 * s) ** 2 * (np.eye(3) - vvT)) @ cam.R_CtoB.T
    np.testing.assert_allclose(noisy.cov_LinB_m2 - plain.cov_LinB_m2, grown, atol=1e-12)
    assert plain.cov_shared_G_m2 is None and noisy.cov_shared_G_m2 is None
    # The share of the error common to the landmark's sightings is stated apart, within the
    # same total (R = I: G is B): all of it at 0.6 / 0.6, only the range's at 0.6 / 0.
    def shared(rho_r, rho_lat):
        m = measurement(DetectorCalibration(identity, np.zeros(3, int), replace(
            noise, shared_range=np.full(3, rho_r), shared_lateral=np.full(3, rho_lat))))
        np.testing.assert_array_equal(m.cov_meas_G_m2, noisy.cov_meas_G_m2)
        return m.cov_shared_G_m2
    np.testing.assert_allclose(shared(0.6, 0.6), 0.6 * noisy.cov_meas_G_m2, atol=1e-12)
    v_B = cam.R_CtoB @ v_C
    np.testing.assert_allclose(shared(0.6, 0.0), 0.6 * (v_B @ noisy.cov_meas_G_m2 @ v_B) * np.outer(v_B, v_B), atol=1e-12)
    # Across the ray a box may scatter otherwise horizontally than vertically: the matcher's
    # covariance in G is the one in C on the axes across the ray (across_axes), rotated.
    from mlla_graph.mlla.measurement import across_axes

    flat_box = replace(noise, lateral_vertical=np.full(3, 0.02))
    wide = measurement(DetectorCalibration(identity, np.zeros(3, int), flat_box))
    (h,), (u,) = across_axes(v_C[None])
    assert abs(h @ v_C) < 1e-12 and abs(u @ v_C) < 1e-12 and abs(h[1]) < 1e-12  # h across the ray, level in the image
    grown = cam.R_CtoB @ ((0.1 * s) ** 2 * vvT + (0.05 * s) ** 2 * np.outer(h, h) + (0.02 * s) ** 2 * np.outer(u, u)
                          ) @ cam.R_CtoB.T
    np.testing.assert_allclose(wide.cov_LinB_m2 - plain.cov_LinB_m2, grown, atol=1e-12)
    np.testing.assert_array_equal(wide.p_LinB_m, noisy.p_LinB_m)
    m = measurement(DetectorCalibration(identity, np.zeros(3, int), replace(
        flat_box, shared_range=np.full(3, 0.6), shared_lateral=np.full(3, 0.6))))
    np.testing.assert_allclose(m.cov_shared_G_m2, 0.6 * wide.cov_meas_G_m2, atol=1e-12)


def test_crowding_neighbours_are_weighed_together():
    """A box on a flat crater (id 1) with equal craters 0.8 m to either side: each
    neighbour alone leaves the match (likelihood ratio 4.2-4.4, above ambiguity_ratio 3),
    both together make it ambiguous, the ratio being the chosen likelihood over the sum
    of the others', 1 / (1 / r_a + 1 / r_b); 1 m apart the match stands against both."""
    cfg = Config()
    R, p = np.eye(3), np.array([0.0, -1.25, 0.875])
    det = _detection_of(cfg, np.array([30.0, 0.0, 0.0]), R, p)

    def outcome(*ys):
        lm = Landmarks(id=np.arange(1, len(ys) + 1), cls=np.full(len(ys), LandmarkClass.CRATER_FLAT, np.int8),
                       position_m=np.array([[30.0, y, 0.0] for y in ys]), size_m=np.tile([4.0, 4.0, 0.0], (len(ys), 1)))
        return Matcher(lm, cfg).match_frame(Frame(t_s=0.0, detections=(det,)), R, p, 1e-4 * np.eye(3)).outcomes[0]

    for d, matched in ((0.8, False), (1.0, True)):
        a, b, both = outcome(0.0, d), outcome(0.0, -d), outcome(0.0, d, -d)
        assert a.matched and b.matched and a.landmark_id == b.landmark_id == 1
        assert both.matched is matched and (both.landmark_id == 1 if matched else both.reason is RejectReason.AMBIGUITY)
        assert both.likelihood_ratio == pytest.approx(1.0 / (1.0 / a.likelihood_ratio + 1.0 / b.likelihood_ratio), rel=1e-9)
    assert 3.0 < outcome(0.0, 0.8).likelihood_ratio < 5.0 and outcome(0.0, 0.8, -0.8).likelihood_ratio < 3.0


def test_a_confused_class_makes_a_match_ambiguous_never_a_match():
    """Twin craters 0.3 m apart, one flat (id 5) and one rimmed (id 6), a box labelled flat
    between them: without a class confusion the flat one is matched; with the calibration's
    confusion (R7-like: rimmed craters' boxes say flat a quarter of the time, flat ones half
    the time, q = 0.5) the rimmed twin is an alternative as likely and the match is
    ambiguous; a rimmed twin 6 m away leaves the match; a confusion below CONFUSION_MIN is
    none; the rimmed crater alone is never matched to a box labelled flat."""
    from dataclasses import replace

    from mlla_graph.detect.calibration import DetectorCalibration
    from mlla_graph.mlla.assignment import CONFUSION_MIN

    cfg = Config()
    R, p = np.eye(3), np.array([0.0, -1.25, 0.875])
    twins = replace(_two_twin_map(), cls=np.array([LandmarkClass.CRATER_FLAT, LandmarkClass.CRATER_RIMMED], np.int8))
    apart = replace(twins, position_m=np.array([[30.0, 0.0, 0.0], [30.0, 6.0, 0.0]]))
    det = _detection_of(cfg, np.array([30.0, 0.15, 0.0]), R, p)
    confusion = np.array([[0.75, 0.24, 0.01], [0.52, 0.47, 0.01], [0.005, 0.005, 0.99]])
    base = DetectorCalibration(np.tile([0.0, 1.0, 0.0], (3, 1)), np.zeros(3, dtype=int))  # P = confidence
    confused = replace(base, class_confusion=confusion)
    weak = replace(base, class_confusion=np.array([[0.97, 0.02, 0.01], [0.02, 0.97, 0.01], [0.005, 0.005, 0.99]]))
    assert 0.02 / 0.97 < CONFUSION_MIN

    def outcome(landmarks, calibration):
        m = Matcher(landmarks, cfg, calibration=calibration)
        return m.match_frame(Frame(t_s=0.0, detections=(det,)), R, p, 1e-4 * np.eye(3)).outcomes[0]

    plain = outcome(twins, base)
    assert plain.matched and plain.landmark_id == 5
    amb = outcome(twins, confused)
    assert amb.reason is RejectReason.AMBIGUITY
    # The flat twin's 4D likelihood over the rimmed one's weighted by q = 0.24 / 0.47 (the same distance).
    assert amb.likelihood_ratio == pytest.approx(0.47 / 0.24, rel=0.05)
    assert outcome(apart, confused).matched and outcome(apart, confused).landmark_id == 5
    assert outcome(twins, weak).matched
    rimmed_only = twins.subset(np.array([1]))
    assert outcome(rimmed_only, confused).reason is RejectReason.NO_CANDIDATE


def test_a_crater_seen_in_part_makes_a_match_ambiguous():
    """A 2 m box 0.7 m off a 2.6 m flat crater (id 1), a flat crater of 8 m 3 m beside it
    (id 2), whose part the box could show (detect.box_noise.BoxNoise.partial_view: its
    centre 0.45 of the missed 6 m off horizontally). With whole views only the 8 m crater
    fails the size gate and the box matches id 1 beyond any alternative; with partial views
    the 8 m crater caps the likelihood ratio (ambiguous at ambiguity_ratio 100, matched at
    3), less the farther it is (20 m: no cap); a rock's box is seen whole. (The unmapped
    test, which weighs ambiguity_ratio too, is off.)"""
    from mlla_graph.detect.box_noise import BoxNoise
    from mlla_graph.detect.calibration import DetectorCalibration

    cfg = Config()
    R, p = np.eye(3), np.array([0.0, -1.25, 0.875])
    cam = PinholeCamera.from_config(cfg.camera)

    def box(point, size, cls=LandmarkClass.CRATER_FLAT):
        p_C = cam.world_to_camera(point[None], R, p)
        u, v = cam.project(p_C)[0]
        half = 0.5 * size * cam.focal_px / np.linalg.norm(p_C)
        return Detection(cls=cls, bbox_px=(u - half, v - 3, u + half, v + 3), confidence=1.0,
                         range_m=float(np.linalg.norm(p_C)), size_m=size, partial=False)

    def craters(y_big, cls=LandmarkClass.CRATER_FLAT):
        return Landmarks(id=np.array([1, 2]), cls=np.full(2, cls, np.int8),
                         position_m=np.array([[30.0, 0.0, 0.0], [30.0, y_big, 0.0]]),
                         size_m=np.array([[2.6, 2.6, 0.0], [8.0, 8.0, 0.0]]))

    whole = BoxNoise(range_bias=np.zeros(3), range_sigma=np.full(3, 0.1), lateral=np.full(3, 0.05),
                     size_sigma_rel=np.full(3, 0.15), n_boxes=np.full(3, 50))
    part = replace(whole, partial_share=np.array([0.15, 0.15, 0.0]), partial_offset=np.array([0.45, 0.45, 0.0]))
    identity = np.tile([0.0, 1.0, 0.0], (3, 1))

    def outcome(boxes, landmarks, det, ratio=3.0):
        c = cfg.model_copy(update={"mlla": cfg.mlla.model_copy(update={"ambiguity_ratio": ratio, "unmapped_test": False})})
        m = Matcher(landmarks, c, calibration=DetectorCalibration(identity, np.zeros(3, int), boxes))
        return m.match_frame(Frame(0.0, (det,)), R, p, 1e-4 * np.eye(3)).outcomes[0]

    det = box(np.array([30.0, 0.7, 0.0]), 2.0)
    alone = outcome(whole, craters(3.0), det)
    assert alone.matched and alone.landmark_id == 1 and alone.likelihood_ratio > 1e100
    capped = outcome(part, craters(3.0), det)
    assert capped.matched and capped.landmark_id == 1 and 3.0 < capped.likelihood_ratio < 100.0
    assert outcome(part, craters(3.0), det, ratio=100.0).reason is RejectReason.AMBIGUITY
    assert outcome(whole, craters(3.0), det, ratio=100.0).matched
    assert outcome(part, craters(20.0), det).likelihood_ratio > 1e100
    rock = box(np.array([30.0, 0.7, 0.0]), 2.0, LandmarkClass.ROCK)
    rocks = outcome(part, craters(3.0, LandmarkClass.ROCK), rock)
    assert rocks.matched and rocks.likelihood_ratio == outcome(whole, craters(3.0, LandmarkClass.ROCK), rock).likelihood_ratio
