"""Optical measurement and position fix (paper eq. 2-12): geometry, covariance, honesty."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import chi2

from mlla_graph.camera import PinholeCamera
from mlla_graph.config import Config
from mlla_graph.geometry import exp_so3
from mlla_graph.mlla import Matcher
from mlla_graph.mlla.measurement import (
    LeverArms,
    across_axes,
    landmark_in_B,
    landmark_measurements,
    measurement_cov_G,
    position_fixes,
    ray_covariance,
    state_cov_at_landmark,
    stereo_observations,
    with_box_noise,
)
from mlla_graph.stereo import StereoModel
from mlla_graph.types import Detection, Frame, LandmarkClass, Landmarks
from mlla_graph.world.orbital_map import map_covariance
from tests.test_matcher import synthetic_scenario

CHI2_3SIGMA_3DOF = chi2.ppf(0.9973, 3)


def _detection_at(uv, range_m, cls=LandmarkClass.CRATER_FLAT, half_px=5.0, true_id=-1):
    u, v = uv
    return Detection(
        cls=cls, bbox_px=(u - half_px, v - half_px, u + half_px, v + half_px), confidence=1.0,
        range_m=float(range_m), size_m=1.0, partial=False, true_id=true_id,
    )


def _observations(dets, cam, st):
    """Observations with the bearing through each box's pixel midpoint (the tests place
    the landmark there; the matcher reads the edge-ray bisector, box_centre_px)."""
    cols = Frame(0.0, tuple(dets)).columns
    box = cols.bbox_px
    return stereo_observations(0.5 * (box[:, :2] + box[:, 2:]), cols.range_m, cam, st)


def test_frame_columns_read_every_field_once_and_read_only():
    dets = (
        Detection(LandmarkClass.ROCK, (1.0, 2.0, 3.0, 5.0), 0.9, 12.5, 0.7, True, 7),
        Detection(LandmarkClass.CRATER_RIMMED, (10.0, 20.0, 30.0, 40.0), 0.5, np.nan, 3.0, False),
    )
    frame = Frame(1.0, dets)
    cols = frame.columns
    assert frame.columns is cols  # read once, shared by every estimator of the run
    np.testing.assert_array_equal(cols.bbox_px, [d.bbox_px for d in dets])
    np.testing.assert_array_equal(cols.range_m, [12.5, np.nan])
    np.testing.assert_array_equal(cols.size_m, [0.7, 3.0])
    np.testing.assert_array_equal(cols.partial, [True, False])
    np.testing.assert_array_equal(cols.cls, [LandmarkClass.ROCK, LandmarkClass.CRATER_RIMMED])
    np.testing.assert_array_equal(cols.confidence, [0.9, 0.5])
    np.testing.assert_array_equal(cols.true_id, [7, -1])
    with pytest.raises(ValueError, match="read-only"):
        cols.range_m[0] = 1.0
    assert [a.shape for a in Frame(0.0, ()).columns] == [(0, 4), (0,), (0,), (0,), (0,), (0,), (0,)]


def test_matcher_map_covariance_is_eq9():
    """Sigma_map (eq. 9) with the paper's footnote values: 0.5 m per axis, rho 0.7."""
    one = Landmarks(id=np.array([1]), cls=np.array([0], np.int8), position_m=np.zeros((1, 3)), size_m=np.ones((1, 3)))
    S = Matcher(one, Config()).cov_map
    np.testing.assert_allclose(S, [[0.25, 0.7 * 0.25, 0.0], [0.7 * 0.25, 0.25, 0.0], [0.0, 0.0, 0.25]])


def test_on_axis_covariance_is_the_papers_diagonal():
    cfg = Config()
    cam, st = PinholeCamera.from_config(cfg.camera), StereoModel.from_config(cfg)
    obs = _observations([_detection_at((cam.cx_px, cam.cy_px), 40.0)], cam, st)
    z_hat = st.correct_depth(40.0)
    assert obs.range_m[0] == pytest.approx(z_hat)
    s_lat, s_z = st.sigma_lateral(z_hat), st.sigma_depth(z_hat)
    np.testing.assert_allclose(obs.cov_C_m2[0], np.diag([s_lat**2, s_lat**2, s_z**2]), atol=1e-15)
    # eq. 8 with the paper's 1 deg cone: Z tan(0.5 deg) / 3.
    assert s_lat == pytest.approx(z_hat * np.tan(np.radians(0.5)) / 3)


def test_off_axis_range_correction_and_ray_aligned_covariance():
    cfg = Config()
    cam, st = PinholeCamera.from_config(cfg.camera), StereoModel.from_config(cfg)
    uv = (600.0, 400.0)
    obs = _observations([_detection_at(uv, 80.0)], cam, st)
    v = cam.bearing_C(np.array([uv]))[0]
    z_hat = st.correct_depth(80.0 * v[2])
    assert obs.range_m[0] == pytest.approx(z_hat / v[2])
    np.testing.assert_allclose(obs.p_LinC_m[0], obs.range_m[0] * v)
    # Along the ray: sigma_Z / v_z; across it: the cone.
    assert v @ obs.cov_C_m2[0] @ v == pytest.approx((st.sigma_depth(z_hat) / v[2]) ** 2)
    e = np.cross(v, [0.0, 1.0, 0.0])
    e /= np.linalg.norm(e)
    assert e @ obs.cov_C_m2[0] @ e == pytest.approx(st.sigma_lateral(obs.range_m[0]) ** 2)


def test_box_noise_across_the_ray_horizontally_and_vertically():
    """A detector's box that scatters more across the ray horizontally than vertically
    (``with_box_noise`` with a vertical sigma): on the optical axis the covariance is
    diag(h^2, v^2, r^2) in C; off axis the horizontal axis stays level in the image (normal
    to C's y) and the vertical one is normal to it and the ray; equal sigmas are the
    one-sigma covariance, and the covariance turns with the frame it is taken in."""
    cfg = Config()
    cam, st = PinholeCamera.from_config(cfg.camera), StereoModel.from_config(cfg)
    obs = _observations([_detection_at((cam.cx_px, cam.cy_px), 40.0), _detection_at((600.0, 400.0), 30.0)], cam, st)
    wide = with_box_noise(obs, np.zeros(2), np.zeros(2), np.array([0.4, 0.4]), st.min_range_m, np.array([0.05, 0.05]))
    s_lat, s_r = obs.sigma_lateral_m[0], obs.sigma_range_m[0]
    np.testing.assert_allclose(wide.cov_C_m2[0], np.diag([s_lat**2 + 0.16, s_lat**2 + 0.0025, s_r**2]), atol=1e-15)
    (h, u), v = (a[1] for a in across_axes(obs.bearing_C)), obs.bearing_C[1]
    np.testing.assert_allclose([h @ v, u @ v, h @ u, h[1]], 0.0, atol=1e-15)
    assert u[1] > 0.9  # mostly down the image
    c = wide.cov_C_m2[1]
    assert h @ c @ h == pytest.approx(obs.sigma_lateral_m[1] ** 2 + 0.16)
    assert u @ c @ u == pytest.approx(obs.sigma_lateral_m[1] ** 2 + 0.0025)
    assert v @ c @ v == pytest.approx(obs.sigma_range_m[1] ** 2)
    one = ray_covariance(obs.bearing_C, obs.sigma_range_m, obs.sigma_lateral_m, obs.sigma_lateral_m)
    np.testing.assert_allclose(one, obs.cov_C_m2, atol=1e-15)
    R = exp_so3(np.array([0.3, -0.5, 1.1]))  # the same covariance taken in a turned frame, C's y axis turned with it
    turned = ray_covariance(obs.bearing_C @ R.T, wide.sigma_range_m, wide.sigma_lateral_m, wide.sigma_vertical_m, R[:, 1])
    np.testing.assert_allclose(turned, R @ wide.cov_C_m2 @ R.T, atol=1e-14)


def test_unusable_ranges_are_invalid():
    cfg = Config()
    cam, st = PinholeCamera.from_config(cfg.camera), StereoModel.from_config(cfg)
    dets = [_detection_at((320.0, 300.0), r) for r in (np.nan, -3.0, 0.0, 1.0, 20.0, 5000.0)]
    obs = _observations(dets, cam, st)
    np.testing.assert_array_equal(obs.valid, [False, False, False, False, True, False])
    assert np.isnan(obs.range_m[~obs.valid]).all()
    assert len(_observations([], cam, st)) == 0


def test_stereo_depth_map_is_one_draw_a_pixel():
    """``StereoModel.measure_depth_map``: the sky (NaN) and non-positive depths stay NaN, and
    each pixel reads the draw ``measure_depth`` gives the whole map at once, so a pixel's
    noise does not depend on which pixels a detector reads; the disparity error has the
    model's sigma."""
    stereo = StereoModel.from_config(Config())
    depth = np.full((200, 300), 20.0)
    depth[0, :3] = (np.nan, 0.0, -1.0)
    measured = stereo.measure_depth_map(depth, np.random.default_rng(5))
    assert np.isnan(measured[0, :3]).all() and np.isfinite(measured[1:]).all()
    same = stereo.measure_depth(np.where(depth > 0, depth, np.nan), np.random.default_rng(5))
    np.testing.assert_array_equal(measured, same)
    d_err = stereo.bf / measured[1:] - stereo.bf / 20.0
    assert np.std(d_err) == pytest.approx(stereo.disparity_sigma_px, rel=0.02)


def test_fix_recovers_the_rover_position_exactly():
    """No stereo bias (tiny disparity noise), exact box centre and range: eq. 6 is exact."""
    cfg = Config(stereo={"disparity_sigma_px": 1e-9})
    cam, st = PinholeCamera.from_config(cfg.camera), StereoModel.from_config(cfg)
    R = exp_so3(np.array([0.02, -0.03, 1.1]))
    p = np.array([10.0, -4.0, 0.9])
    x_map = p + R @ np.array([35.0, 6.0, -1.0])
    p_C = cam.world_to_camera(x_map[None], R, p)
    obs = _observations([_detection_at(cam.project(p_C)[0], np.linalg.norm(p_C))], cam, st)
    w_B = landmark_in_B(cam, obs.p_LinC_m)
    cov_G = measurement_cov_G(cam, R, obs.cov_C_m2)
    m = landmark_measurements(3.0, x_map[None], w_B, R, cov_G, map_covariance(cfg.orbital_map), np.array([42]))[0]
    fix = position_fixes([m])[0]
    np.testing.assert_allclose(fix.p_BinG_m, p, atol=1e-9)
    np.testing.assert_allclose(fix.p_BinG_m, x_map - R @ fix.p_LinB_m)
    assert (fix.source, fix.landmark_id, fix.t_s) == ("mlla", 42, 3.0)
    np.testing.assert_allclose(fix.cov_m2, fix.cov_m2.T)
    assert np.all(np.linalg.eigvalsh(fix.cov_m2) > 0)


def test_landmark_measurement_holds_the_parts_of_the_fix():
    """A match's measurement: the map point and Sigma_map as they are, w_B with its
    covariance in B and in G; the fixes are built from it, a frame's in one batch."""
    cfg = Config()
    cam, st = PinholeCamera.from_config(cfg.camera), StereoModel.from_config(cfg)
    R = exp_so3(np.array([0.01, 0.02, -0.4]))
    x_map = np.array([[40.0, 10.0, 0.5], [25.0, -3.0, -0.2], [60.0, 2.0, 1.0]])
    p_C = cam.world_to_camera(x_map, R, np.zeros(3))
    obs = _observations([_detection_at(uv, r) for uv, r in zip(cam.project(p_C), np.linalg.norm(p_C, axis=1))], cam, st)
    w_B = landmark_in_B(cam, obs.p_LinC_m)
    cov_map = map_covariance(cfg.orbital_map)
    ms = landmark_measurements(2.0, x_map, w_B, R, measurement_cov_G(cam, R, obs.cov_C_m2), cov_map, np.array([4, 5, 6]))
    assert [m.landmark_id for m in ms] == [4, 5, 6] and all(m.t_s == 2.0 for m in ms)
    for k, m in enumerate(ms):
        np.testing.assert_array_equal(m.p_map_G_m, x_map[k])
        np.testing.assert_array_equal(m.p_LinB_m, w_B[k])
        assert m.cov_map_m2 is cov_map
        np.testing.assert_allclose(m.cov_LinB_m2, cam.R_CtoB @ obs.cov_C_m2[k] @ cam.R_CtoB.T, atol=1e-15)
    fixes = position_fixes(ms)
    for k, (m, f) in enumerate(zip(ms, fixes)):
        np.testing.assert_allclose(f.p_BinG_m, x_map[k] - R @ w_B[k], atol=1e-12)
        np.testing.assert_array_equal(f.cov_m2, m.cov_meas_G_m2 + cov_map)
        assert (f.source, f.landmark_id, f.t_s) == ("mlla", m.landmark_id, 2.0) and f.p_LinB_m is m.p_LinB_m
        np.testing.assert_allclose(m.position_fix().p_BinG_m, f.p_BinG_m, atol=1e-12)
    assert position_fixes([]) == []
    other = landmark_measurements(2.0, x_map[:1], w_B[:1], exp_so3(np.array([0.0, 0.0, 0.3])), ms[0].cov_meas_G_m2[None],
                                  cov_map, np.array([7]))
    with pytest.raises(ValueError, match="one attitude"):
        position_fixes(ms + other)


def test_state_cov_at_landmark_matches_monte_carlo():
    rng = np.random.default_rng(3)
    R = exp_so3(np.array([0.01, 0.02, 0.7]))
    w_B = np.array([[30.0, -5.0, -0.8]])
    A = rng.normal(0.0, 1.0, (6, 6)) * np.r_[[0.01] * 3, [0.5] * 3][:, None]
    P6 = A @ A.T  # [dtheta_G, dp]
    pred = state_cov_at_landmark(w_B @ R.T, P6[3:, 3:], P6[:3, :3], P6[:3, 3:])[0]
    xi = rng.multivariate_normal(np.zeros(6), P6, 20000)
    pts = np.array([x[3:] + exp_so3(x[:3]) @ R @ w_B[0] for x in xi])
    np.testing.assert_allclose(np.cov(pts.T), pred, rtol=0.05, atol=1e-3)


def test_lever_arms_rows_are_the_bits_of_each_row_alone():
    """The matcher forms a frame's lever-arm terms once for all detections and takes the
    matches' rows: each row must be the bits of ``lever_arm_cov`` / ``state_cov_at_landmark``
    of that row alone (the matcher's output is bit-reproducible); rows beside NaN arms too
    (a NaN arm's row is NaN, its sign bit not reproducible, and the matcher never reads it)."""
    rng = np.random.default_rng(5)
    w_G = rng.normal(0.0, 30.0, (40, 3))
    w_G[::7] = np.nan  # detections without a range
    A = rng.normal(0.0, 1.0, (6, 6)) * np.r_[[0.01] * 3, [0.5] * 3][:, None]
    P6 = A @ A.T
    arms = LeverArms(w_G, P6[:3, :3])
    full = arms.state_cov(P6[3:, 3:], P6[:3, 3:])
    assert np.isnan(full[0]).all()
    for i in (1, 6, 8, 39):
        alone = state_cov_at_landmark(w_G[i:i + 1], P6[3:, 3:], P6[:3, :3], P6[:3, 3:])
        assert full[i:i + 1].tobytes() == alone.tobytes()
        assert arms.att[i:i + 1].tobytes() == LeverArms(w_G[i:i + 1], P6[:3, :3]).att.tobytes()


def _fix_mahalanobis_sq(sc, noise_free: bool, seed: int) -> np.ndarray:
    """Squared Mahalanobis distances of eq.-6 fixes from the true positions, over every
    full-view detection of a mapped landmark in the scenario (true association).
    noise_free: box centre = projection of the true landmark, raw range = true range."""
    cam, st = PinholeCamera.from_config(sc.cfg.camera), StereoModel.from_config(sc.cfg)
    cov_map = map_covariance(sc.cfg.orbital_map)
    row = {int(i): k for k, i in enumerate(sc.landmarks_map.id)}
    rng = np.random.default_rng(seed)
    out = []
    for frame, R, p in zip(sc.frames, sc.R_BtoG, sc.p_BinG):
        dets = [d for d in frame.detections if d.true_id in row and not d.partial]
        rows = np.array([row[d.true_id] for d in dets], dtype=int)
        if noise_free:
            # The true landmark = map position minus its map error, which the scenario
            # does not keep; draw the map error afresh around the true points instead.
            true_pts = sc.landmarks_map.position_m[rows]
            p_C = cam.world_to_camera(true_pts, R, p)
            dets = [_detection_at(uv, r) for uv, r in zip(cam.project(p_C), np.linalg.norm(p_C, axis=1))]
            x_map = true_pts + rng.multivariate_normal(np.zeros(3), cov_map, len(rows))
        else:
            x_map = sc.landmarks_map.position_m[rows]
        obs = _observations(dets, cam, st)
        ok = obs.valid
        w_B = landmark_in_B(cam, obs.p_LinC_m[ok])
        fixes = position_fixes(
            landmark_measurements(0.0, x_map[ok], w_B, R, measurement_cov_G(cam, R, obs.cov_C_m2[ok]), cov_map, rows[ok])
        )
        for f in fixes:
            e = f.p_BinG_m - p
            out.append(e @ np.linalg.solve(f.cov_m2, e))
    return np.array(out)


@pytest.mark.parametrize("noise_free", [True, False])
def test_fix_covariance_is_honest(noise_free):
    m2 = _fix_mahalanobis_sq(synthetic_scenario(), noise_free, seed=5)
    inside = np.mean(m2 <= CHI2_3SIGMA_3DOF)
    print(f"\nfix honesty ({'noise-free + map error' if noise_free else 'stereo/box noise + map error'}): "
          f"{inside:.4f} of {len(m2)} within 3 sigma, mean NEES {m2.mean():.2f}")
    assert len(m2) > 300
    assert inside >= 0.99
    # Not grossly pessimistic either: with map error alone the NEES is still a good part of 3.
    assert m2.mean() > 0.5


def test_box_centre_is_the_bisector_of_the_edge_rays():
    """The box of a sphere (or of a level circle, in azimuth) off the optical axis: the
    bisector of its edge rays is exactly the centre's pixel; the box's pixel midpoint is
    pulled outward by ~f delta^2 tan(alpha) / cos^2(alpha)."""
    cam = PinholeCamera.from_config(Config().camera)
    centre = np.array([4.0, -1.5, 6.0])  # in C: 34 deg right of the axis, 14 deg up
    radius = 1.2
    # The sphere's box from a dense sampling of its silhouette directions.
    k = np.linspace(0.0, 2.0 * np.pi, 20001)
    d = np.linalg.norm(centre)
    axis = centre / d
    e1 = np.cross(axis, [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(axis, e1)
    tangent = (d - radius**2 / d) * axis + radius * np.sqrt(1.0 - (radius / d) ** 2) * (np.cos(k)[:, None] * e1 + np.sin(k)[:, None] * e2)
    uv = cam.project(tangent)
    box = np.array([[uv[:, 0].min(), uv[:, 1].min(), uv[:, 0].max(), uv[:, 1].max()]])
    truth = cam.project(centre)[0]
    np.testing.assert_allclose(cam.box_centre_px(box)[0], truth, atol=1e-3)
    midpoint = 0.5 * (box[0, :2] + box[0, 2:])
    assert abs(midpoint[0] - truth[0]) > 5.0  # px, outward (right of the centre)
    assert midpoint[0] > truth[0]
    # On the axis both agree.
    np.testing.assert_allclose(cam.box_centre_px(np.array([[300.0, 220.0, 340.0, 260.0]]))[0], [320.0, 240.0])
