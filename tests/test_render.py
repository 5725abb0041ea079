"""Rendered images (sim/render.py): geometry against the terrain and the camera model,
shadows under the low sun, rocks, determinism; boxes' IoU and true ids (sim/rendered.py)."""

from __future__ import annotations

import numpy as np
import pytest

from mlla_graph.config import Config
from mlla_graph.sim.render import _ray_ellipsoid, sun_direction
from mlla_graph.types import Detection, Frame, LandmarkClass


@pytest.fixture(scope="module")
def rendered(rendered_frame_100):
    return rendered_frame_100


def test_sun_direction():
    s = sun_direction(Config().render.model_copy(update={"sun_azimuth_deg": 90.0}))
    np.testing.assert_allclose(s, [np.cos(np.radians(7.5)), 0.0, np.sin(np.radians(7.5))], atol=1e-12)  # east


def test_render_config_checks_its_ranges():
    from mlla_graph.config import ConfigError, config_from_dict

    with pytest.raises(ConfigError, match="min_distance_m"):
        config_from_dict({"render": {"min_distance_m": 200.0}}, "test")
    with pytest.raises(ConfigError, match="shadow_step_m"):
        config_from_dict({"render": {"shadow_step_m": 100.0}}, "test")


def test_ray_ellipsoid():
    t = _ray_ellipsoid(np.array([[-5.0, 0.0, 0.0], [-5.0, 3.0, 0.0]]), np.array([[1.0, 0.0, 0.0]] * 2),
                       np.zeros(3), np.array([2.0, 1.0, 0.5]))
    assert t[0] == pytest.approx(3.0) and np.isinf(t[1])
    assert _ray_ellipsoid(np.zeros((1, 3)), np.array([[0.0, 0.0, 1.0]]), np.zeros(3), np.ones(3))[0] == pytest.approx(1.0)


def test_render_sees_the_terrain_where_the_camera_model_projects_it(paper, rendered):
    """Ground points in view: where the terrain's own line-of-sight test calls them visible,
    the rendered depth at their projection is theirs (within 5 %) for most; the sky is black."""
    _, R, p, fr = rendered
    ds, terrain = paper.dataset, paper.scene.terrain
    R_CtoG, p_C = ds.camera.pose_in_G(R, p)
    rng = np.random.default_rng(0)
    yaw = np.arctan2(R_CtoG[1, 2], R_CtoG[0, 2])
    ang, dist = rng.uniform(-0.45, 0.45, 3000), rng.uniform(3.0, 60.0, 3000)
    x, y = p_C[0] + dist * np.cos(yaw + ang), p_C[1] + dist * np.sin(yaw + ang)
    pts = np.column_stack([x, y, terrain.height(x, y)])
    pc = (pts - p_C) @ R_CtoG
    uv = ds.camera.project(pc)
    ok = (uv[:, 0] > 1) & (uv[:, 0] < 639) & (uv[:, 1] > 1) & (uv[:, 1] < 479)
    depth = fr.depth_m[uv[ok, 1].astype(int), uv[ok, 0].astype(int)]
    seen = np.abs(depth - pc[ok, 2]) < 0.05 * pc[ok, 2]
    clear = terrain.line_of_sight_clear(p_C, pts[ok], step_m=0.25, end_skip_m=np.full(ok.sum(), 0.3))
    assert ok.sum() > 1000
    assert np.mean(seen == clear) > 0.8
    assert np.mean(seen[clear]) > 0.8
    assert fr.image.dtype == np.uint8 and fr.image.shape == (480, 640)
    sky = np.isnan(fr.depth_m)
    assert 0.1 < sky.mean() < 0.6 and fr.image[sky].mean() < 10 and fr.image[~sky].mean() > 30


def test_crater_interiors_are_shadowed(paper, rendered):
    """Under the 7.5 deg sun a crater's wall on the sun's side is in shadow (bowl walls are
    steeper than 7.5 deg): the shading raster's shadow share inside craters of D >= 3 m is
    several times the scene's; in the image, near crater boxes hold pixels darker than
    most of the sunlit ground."""
    renderer, _, _, fr = rendered
    cr = paper.scene.craters
    X, Y = np.meshgrid(renderer._x, renderer._y, indexing="ij")
    big = cr.size_m[:, 0] >= 3.0
    inside = np.zeros(X.shape, dtype=bool)
    for c, d in zip(cr.position_m[big], cr.size_m[big, 0]):
        i0, i1 = np.searchsorted(renderer._x, [c[0] - d, c[0] + d])
        j0, j1 = np.searchsorted(renderer._y, [c[1] - d, c[1] + d])
        inside[i0:i1, j0:j1] |= np.hypot(X[i0:i1, j0:j1] - c[0], Y[i0:i1, j0:j1] - c[1]) < 0.4 * d
    shadow = renderer._mu0 == 0.0
    assert shadow[inside].mean() > 3.0 * shadow.mean()
    ds = paper.dataset
    frame = min(ds.frames, key=lambda f: abs(f.t_s - ds.groundtruth.t_s[100]))
    near = [d for d in frame.detections if d.cls != LandmarkClass.ROCK and not d.partial and d.range_m < 40
            and d.bbox_px[2] - d.bbox_px[0] > 40]
    ground = np.median(fr.image[np.isfinite(fr.depth_m)])
    dark = [np.percentile(fr.image[round(d.bbox_px[1]):round(d.bbox_px[3]) + 1, round(d.bbox_px[0]):round(d.bbox_px[2]) + 1], 10)
            / ground for d in near]
    print(f"\n{len(near)} near crater boxes, darkest tenth / ground median: {np.round(dark, 2)}")
    assert len(near) >= 3 and np.median(dark) < 0.5


def test_render_is_deterministic_and_noise_is_its_own(rendered):
    renderer, R, p, fr = rendered
    again = renderer.render(R, p, np.random.default_rng(2))
    np.testing.assert_array_equal(again.image, fr.image)
    other = renderer.render(R, p, np.random.default_rng(3))
    np.testing.assert_array_equal(np.isnan(other.depth_m), np.isnan(fr.depth_m))
    assert 0.5 < np.abs(other.image.astype(float) - fr.image).mean() < 4.0  # sensor noise only (2 DN)


def test_box_iou_and_true_ids():
    from mlla_graph.sim.rendered import box_iou, with_true_ids

    iou = box_iou(np.array([[0.0, 0.0, 10.0, 10.0]]), np.array([[5.0, 0.0, 15.0, 10.0], [20.0, 20.0, 30.0, 30.0]]))
    np.testing.assert_allclose(iou, [[50.0 / 150.0, 0.0]])

    def det(box, true_id):
        return Detection(cls=LandmarkClass.ROCK, bbox_px=box, confidence=0.5, range_m=10.0, size_m=1.0, partial=False,
                         true_id=true_id)

    truth_id, truth_box = np.array([7, 8]), np.array([[0.0, 0.0, 10.0, 10.0], [50.0, 50.0, 60.0, 60.0]])
    yolo = Frame(t_s=1.0, detections=(det((1.0, 0.0, 10.0, 10.0), -1), det((0.0, 0.0, 10.0, 8.5), -1),
                                      det((100.0, 100.0, 110.0, 110.0), -1)))
    named = with_true_ids(yolo, truth_id, truth_box, 0.5)
    # Both boxes on landmark 7 name it (IoU 0.9 and 0.85), whichever else the frame holds; the far one none.
    assert [d.true_id for d in named.detections] == [7, 7, -1]
    assert [d.true_id for d in with_true_ids(Frame(1.0, yolo.detections[1:]), truth_id, truth_box, 0.5).detections] == [7, -1]
    assert [d.true_id for d in with_true_ids(yolo, truth_id, truth_box, 0.86).detections] == [7, -1, -1]
    assert named.detections[0].bbox_px == yolo.detections[0].bbox_px
