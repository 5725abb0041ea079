"""The YOLO detector's plumbing (detect/yolo.py, sim/rendered.py): weights checks, boxes
turned into Detections with stereo range and size, and the render + detect pipeline inside
``simulate``, with YOLO and with the rendered labels as boxes (``detector.source: labels``).
An untrained 3-class YOLO26n (saved here) stands in for trained weights: it proposes boxes
at a tiny confidence, which is all the plumbing needs."""

from __future__ import annotations

import numpy as np
import pytest

from mlla_graph import MllaError
from mlla_graph.config import Config, config_from_dict
from mlla_graph.geometry import quat_to_matrix
from mlla_graph.sim.render import Renderer
from mlla_graph.sim.rendered import box_iou
from mlla_graph.sim.scenario import simulate
from mlla_graph.types import LandmarkClass


def _untrained(path, names):
    import torch
    from ultralytics.nn.tasks import DetectionModel

    model = DetectionModel("yolo26n.yaml", nc=len(names), verbose=False)
    model.names = dict(enumerate(names))
    torch.save({"model": model.half(), "train_args": {}}, path)
    return path


@pytest.fixture(scope="module")
def weights(tmp_path_factory):
    return _untrained(tmp_path_factory.mktemp("yolo") / "untrained.pt", [c.label for c in LandmarkClass])


def test_weights_are_checked(paper, tmp_path):
    from mlla_graph.detect.yolo import YoloDetector

    cam = paper.dataset.camera
    with pytest.raises(MllaError, match="no detector weights"):
        YoloDetector(cam, tmp_path / "none.pt")
    (tmp_path / "garbage.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(MllaError, match="garbage.pt: not a YOLO checkpoint"):
        YoloDetector(cam, tmp_path / "garbage.pt")
    with pytest.raises(MllaError, match="classes"):
        YoloDetector(cam, _untrained(tmp_path / "coco.pt", ["person", "car", "dog"]))


def test_boxes_become_detections_with_stereo_range_and_size(paper, weights):
    from mlla_graph.detect.yolo import YoloDetector

    ds = paper.dataset
    det = YoloDetector(ds.camera, weights, conf=0.001)
    renderer = Renderer(paper.scene, ds.camera, Config().render, np.random.default_rng(1))
    img = renderer.render(quat_to_matrix(ds.groundtruth.q_BtoG[100]), ds.groundtruth.p_BinG_m[100], np.random.default_rng(2))
    frame = det.detect(12.5, img.image, img.depth_m)
    assert frame.t_s == 12.5 and len(frame.detections) > 10
    cam = ds.camera
    for d in frame.detections:
        u0, v0, u1, v1 = d.bbox_px
        assert 0 <= u0 < u1 <= cam.width_px and 0 <= v0 < v1 <= cam.height_px
        assert d.confidence >= 0.001 and d.true_id == -1 and isinstance(d.cls, LandmarkClass)
        c = cam.box_centre_px(np.array([d.bbox_px]))[0]
        depth = img.depth_m[min(int(c[1]), cam.height_px - 1), min(int(c[0]), cam.width_px - 1)]
        assert d.range_m == pytest.approx(depth / cam.bearing_C(c[None])[0, 2], rel=1e-5)  # no disparity noise
        assert d.size_m == pytest.approx((u1 - u0) * d.range_m / cam.focal_px)
        assert d.partial == bool(cam.touches_border(np.array([d.bbox_px]))[0])
    def overlaps(frame):
        """IoU of each pair of boxes of one class in ``frame`` (each pair once), of the boxes
        inside the image (clipping a box to it after the suppression changes its IoU)."""
        cols = frame.columns
        inside = ~cols.partial
        iou = box_iou(cols.bbox_px[inside], cols.bbox_px[inside]) * np.equal.outer(cols.cls[inside], cols.cls[inside])
        return iou[np.triu(np.ones(iou.shape, dtype=bool), 1)]

    assert overlaps(frame).max() <= 0.5  # detector.yolo_nms_iou
    loose = YoloDetector(ds.camera, weights, conf=0.001, nms_iou=0.7).detect(12.5, img.image, img.depth_m)
    assert 0.5 < overlaps(loose).max() <= 0.7 and len(loose.detections) > len(frame.detections)
    with pytest.raises(ValueError, match="image and depth"):
        det.detect(0.0, img.image[:10], img.depth_m)


def test_simulate_with_the_yolo_source(weights):
    """A 12 m traverse at 1 Hz: every frame rendered and detected; true ids only where a box
    overlaps a semantic box; the semantic source of the same seed is untouched by it."""
    data = {"trajectory": {"length_m": 12.0}, "camera": {"frame_rate_hz": 1.0},
            "detector": {"source": "yolo", "yolo_weights": str(weights), "yolo_confidence": 0.001}}
    cfg = config_from_dict(data, "test")
    yolo = simulate(cfg, 3).dataset
    data["detector"] = {"source": "semantic"}
    semantic = simulate(config_from_dict(data, "test"), 3).dataset
    assert len(yolo.frames) == len(semantic.frames) >= 10
    assert [f.t_s for f in yolo.frames] == [f.t_s for f in semantic.frames]
    assert sum(len(f.detections) for f in yolo.frames) > 10 * len(yolo.frames)
    np.testing.assert_array_equal(yolo.imu.accel_mps2, semantic.imu.accel_mps2)
    ids = {d.true_id for f in semantic.frames for d in f.detections}
    assert {d.true_id for f in yolo.frames for d in f.detections} <= ids | {-1}


def test_cli_simulate_without_weights_is_a_one_line_error(tmp_path):
    from tests.test_cli import assert_one_line_error, mlla

    cfg = tmp_path / "yolo.yaml"
    cfg.write_text(f"detector:\n  source: yolo\n  yolo_weights: {tmp_path / 'missing.pt'}\n")
    assert_one_line_error(mlla("simulate", "--config", str(cfg), "--out", str(tmp_path / "run")), "no detector weights")
    assert not (tmp_path / "run").exists()


def test_inference_width_must_fit_the_stride(paper, weights, tmp_path):
    """The frame is resized to ``detector.yolo_imgsz`` wide, the rows below filled up to
    YOLO's stride 32 (a KITTI-sized 1241 x 376 frame at 768: 233 rows of image, 23 of grey),
    its boxes mapped back into the frame; a width off the stride is a one-line error naming
    the key, in the API and the CLI."""
    from mlla_graph.camera import PinholeCamera
    from mlla_graph.detect.yolo import PAD_GREY, YoloDetector, inference_hw, model_input
    from tests.test_cli import assert_one_line_error, mlla

    assert inference_hw(640, 480, 768) == (576, 768) and inference_hw(640, 480, 640) == (480, 640)
    assert inference_hw(1241, 376, 768) == (256, 768)
    image = np.random.default_rng(0).integers(0, 255, (376, 1241), dtype=np.uint8)
    pixels, scale, top = model_input(image, 768)
    assert pixels.shape == (256, 768) and scale == 768 / 1241 and top == 0 and np.all(pixels[233:] == PAD_GREY)
    own = image[:288, :384]
    kept, one, _ = model_input(own, 384)
    assert kept is own and one == 1.0  # at its own size: the frame itself
    wide = PinholeCamera.from_config(config_from_dict({"camera": {"width_px": 1241, "height_px": 376}}, "test").camera)
    det = YoloDetector(wide, weights, conf=0.001, backend="pytorch")
    frame = det.detect(0.0, image, np.full(image.shape, 20.0))
    assert len(frame.detections) > 10
    assert all(0 <= d.bbox_px[0] < d.bbox_px[2] <= 1241 and 0 <= d.bbox_px[1] < d.bbox_px[3] <= 376 for d in frame.detections)
    for bad in (790, 100, 0):
        with pytest.raises(MllaError, match=f"detector.yolo_imgsz: {bad} px wide"):
            YoloDetector(paper.dataset.camera, weights, imgsz=bad)
    cfg = tmp_path / "yolo.yaml"
    cfg.write_text(f"detector:\n  source: yolo\n  yolo_weights: {weights}\n  yolo_imgsz: 790\n")
    assert_one_line_error(mlla("simulate", "--config", str(cfg), "--out", str(tmp_path / "run")), "detector.yolo_imgsz: 790")
    assert not (tmp_path / "run").exists()


def _seed0_frames(paper):
    """Seed 0's frames every 30 s (never trained on), rendered at the true poses: (frame, image)."""
    ds = paper.dataset
    renderer = Renderer(paper.scene, ds.camera, Config().render, np.random.default_rng(1))
    for k in range(0, len(ds.frames), 150):
        j = int(np.argmin(np.abs(ds.groundtruth.t_s - ds.frames[k].t_s)))
        img = renderer.render(quat_to_matrix(ds.groundtruth.q_BtoG[j]), ds.groundtruth.p_BinG_m[j], np.random.default_rng(k))
        yield ds.frames[k], img


def test_the_sky_is_skipped_on_the_strides_grid():
    """The rows of black sky above the horizon are left out of the model's input, less a
    margin of 32 frame rows, from a row on the grid of YOLO's stride 32 (the kept rows are the
    whole frame's input rows); a star or two is still sky, a bright Earth is not; a frame
    without sky is run whole."""
    from mlla_graph.detect.yolo import SKY_MARGIN_PX, model_input, sky_rows

    rng = np.random.default_rng(3)
    image = np.zeros((480, 640), dtype=np.uint8)
    image[200:] = rng.integers(60, 255, (280, 640))
    image[50, [100, 400]] = 255  # two stars
    assert sky_rows(image) == 200 - SKY_MARGIN_PX
    whole, scale, top = model_input(image, 768)
    pixels, same, skipped = model_input(image, 768, skip_sky=True)
    assert top == 0 and same == scale and skipped == 192  # 168 frame rows are 201.6 input rows: 6 strides
    assert pixels.shape == (384, 768) and np.array_equal(pixels, whole[192:])
    image[20:40, 300:340] = 200  # the Earth
    assert sky_rows(image) == 0 and model_input(image, 768, skip_sky=True)[2] == 0
    assert sky_rows(np.full((480, 640), 90, dtype=np.uint8)) == 0


def test_skipping_the_sky_keeps_the_boxes(paper):
    """The shipped weights on frames of seed 0 every 30 s, at the runs' confidence 0.25, run
    below the sky (the default) and on the whole frame: the share of the whole frame's boxes
    that a box of their class overlaps at IoU >= 0.7 (R14 0.95 of 108, R16 0.97 of 117; the frame shifted down
    by a single row keeps 0.71: the network is not shift-invariant, which is why the sky is
    cut on the stride's grid), and the share of the frame's rows the model sees (0.56)."""
    from mlla_graph.detect.yolo import YoloDetector, sky_rows

    ds = paper.dataset
    dets = [YoloDetector(ds.camera, skip_sky=skip) for skip in (False, True)]
    best, shown = [], []
    for _, img in _seed0_frames(paper):
        a, b = (d.detect(0.0, img.image, img.depth_m).detections for d in dets)
        shown.append(1.0 - sky_rows(img.image) / img.image.shape[0])
        if a and b:
            same = np.array([[x.cls == y.cls for y in b] for x in a])
            best.extend((box_iou([x.bbox_px for x in a], [y.bbox_px for y in b]) * same).max(axis=1))
    kept = np.mean(np.array(best) >= 0.7)
    print(f"\nwhole-frame boxes kept below the sky {kept:.3f} of {len(best)}; rows seen {np.mean(shown):.2f}")
    assert len(best) >= 110 and kept >= 0.95 and np.mean(shown) == pytest.approx(0.56, abs=0.01)


def test_shipped_weights_find_near_landmarks(paper):
    """The shipped weights on frames of seed 0 (never trained on) every 30 s: the share of
    the labels within 30 m (sim/labels.py: what the image shows) that a box of their class
    finds at IoU >= 0.5, at confidence 0.05. The issue's target is 0.8; round R1 (docs/
    detector.md) gave 0.24 (57 of 240), R2 0.25 (61 of 240), R4 0.30 (72 of 240), R5 0.37 (88
    of 240), R6 0.40 (95 of 240), R7 0.40 (96 of 240); R7 run at the inference width 768 (the
    frame upscaled 1.2 times) 0.46 (110 of 240), R8 (768) 0.49 (118 of 240); R7 is shipped
    (R8 navigated worse); R7 with the suppression at IoU 0.5 (detector.yolo_nms_iou) 0.43
    (104 of 240); R12 0.46 (111 of 240); R14 0.48 (115 of 240), below the sky
    (detector.yolo_skip_sky, the default since 2026-12-25) 0.49 (117 of 240); R16 (shipped since,
    below the sky) 0.49 (117 of 240)."""
    from mlla_graph.detect.yolo import YoloDetector
    from mlla_graph.sim.labels import image_labels
    from mlla_graph.sim.rendered import label_ranges, labels_found

    ds, lm = paper.dataset, paper.scene.landmarks
    det = YoloDetector(ds.camera, conf=0.05)
    near, found = 0, 0
    for k, (frame, img) in enumerate(_seed0_frames(paper)):
        labels = image_labels(img, lm, Config().render.sun_elevation_deg)
        close = label_ranges(labels, lm, img.p_CinG_m) < 30.0
        hits = labels_found(labels, det.detect(frame.t_s, img.image, img.depth_m))
        near, found = near + int(close.sum()), found + int(hits[close].sum())
    print(f"\n{found} of {near} labels within 30 m found ({found / near:.3f})")
    # The labels are the renderer's (240 on these frames); the shipped model's 117 less a margin for a new round.
    assert near == 240 and found >= 110


def test_onnx_runtime_backend_matches_pytorch(paper, weights, tmp_path):
    """scripts/export_detector.py on the untrained model: "auto" then runs ONNX Runtime
    without ultralytics' predictor, with the boxes and confidences of PyTorch through it (to
    float32 rounding; the same boxes kept by the non-maximum suppression), both on the frame
    resized to the default inference width and mapped back to its pixels; a model exported
    from other weights or for another width is not used; asking for ONNX Runtime without an export, or a broken
    export, is a clear error."""
    import shutil
    import sys
    from pathlib import Path

    from mlla_graph.detect.yolo import YoloDetector

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
    from export_detector import export

    ds, w = paper.dataset, tmp_path / "model.pt"
    shutil.copyfile(weights, w)
    with pytest.raises(MllaError, match="no ONNX model exported"):
        YoloDetector(ds.camera, w, backend="onnxruntime")
    assert export(w) == tmp_path / "model.onnx"
    renderer = Renderer(paper.scene, ds.camera, Config().render, np.random.default_rng(1))
    img = renderer.render(quat_to_matrix(ds.groundtruth.q_BtoG[100]), ds.groundtruth.p_BinG_m[100], np.random.default_rng(2))
    frames = {}
    for backend in ("auto", "pytorch"):
        det = YoloDetector(ds.camera, w, conf=0.001, backend=backend)
        assert det.backend == ("onnxruntime" if backend == "auto" else "pytorch")
        frames[backend] = det.detect(1.0, img.image, img.depth_m)
    a, b = frames["auto"].detections, frames["pytorch"].detections
    assert len(a) == len(b) > 10
    np.testing.assert_allclose([d.bbox_px for d in a], [d.bbox_px for d in b], atol=0.05)
    np.testing.assert_allclose([d.confidence for d in a], [d.confidence for d in b], atol=1e-4)
    (tmp_path / "model.onnx.json").write_text('{"source_sha256": "0123"}')
    assert YoloDetector(ds.camera, w).backend == "pytorch"
    export(w, 640)  # an export for another inference width serves that width only
    assert YoloDetector(ds.camera, w, imgsz=640).backend == "onnxruntime"
    assert YoloDetector(ds.camera, w).backend == "pytorch"
    with pytest.raises(MllaError, match="for images 768 px wide"):
        YoloDetector(ds.camera, w, backend="onnxruntime")
    export(w)
    (tmp_path / "model.onnx").write_bytes(b"not a model")
    with pytest.raises(MllaError, match="model.onnx: not an exported YOLO model"):
        YoloDetector(ds.camera, w)


def test_int8_export_runs_when_asked_and_is_checked(paper, weights, tmp_path):
    """scripts/export_detector.py's 8-bit copy (quantized on two rendered frames here), run
    when asked for, stamped as the float model (other weights: not used); "auto" takes the
    float model first, the 8-bit one without it; asking for it without one, or for an
    unknown backend, is a one-line error naming the key (API and CLI)."""
    import shutil
    import sys
    from pathlib import Path

    from mlla_graph.detect.yolo import YoloDetector
    from tests.test_cli import assert_one_line_error, mlla

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
    from export_detector import export, quantize, rendered_frames

    ds, w = paper.dataset, tmp_path / "model.pt"
    shutil.copyfile(weights, w)
    export(w)
    with pytest.raises(MllaError, match="no 8-bit ONNX model exported from these weights for images 768 px wide"):
        YoloDetector(ds.camera, w, backend="onnxruntime-int8")
    frames = rendered_frames(paper, 2)
    assert quantize(tmp_path / "model.onnx", [f.image for f in frames]) == tmp_path / "model.int8.onnx"
    assert (tmp_path / "model.int8.onnx").stat().st_size < 0.5 * (tmp_path / "model.onnx").stat().st_size
    dets = {b: YoloDetector(ds.camera, w, conf=0.001, backend=b) for b in ("auto", "onnxruntime-int8")}
    assert dets["auto"].backend == "onnxruntime" and dets["onnxruntime-int8"].backend == "onnxruntime-int8"
    boxes = {b: d.detect(0.0, frames[1].image, frames[1].depth_m) for b, d in dets.items()}
    assert len(boxes["auto"].detections) > 10 and len(boxes["onnxruntime-int8"].detections) > 10
    (tmp_path / "model.onnx.json").unlink()
    assert YoloDetector(ds.camera, w).backend == "onnxruntime-int8"
    (tmp_path / "model.int8.onnx.json").write_text('{"source_sha256": "0123", "width_px": 768}')
    assert YoloDetector(ds.camera, w).backend == "pytorch"
    with pytest.raises(MllaError, match="detector.yolo_backend: 'tensorrt' is not one of auto, onnxruntime-int8"):
        YoloDetector(ds.camera, w, backend="tensorrt")  # type: ignore[arg-type]
    cfg = tmp_path / "yolo.yaml"
    cfg.write_text(f"detector:\n  source: yolo\n  yolo_weights: {weights}\n  yolo_backend: tensorrt\n")
    assert_one_line_error(mlla("simulate", "--config", str(cfg), "--out", str(tmp_path / "run")), "detector.yolo_backend")
    assert not (tmp_path / "run").exists()


def test_shipped_int8_model_gives_the_float_models_boxes(paper):
    """The shipped 8-bit model against the shipped float one on frames of seed 0 (never
    trained on) every 30 s, at the runs' confidence 0.25: the share of the float model's
    boxes that an 8-bit box of their class overlaps at IoU >= 0.7, and the other way round
    (on the 84 validation frames: 0.91 at 0.25 and at 0.05; recall and precision the same
    to 0.002, docs/detector.md; on these frames 0.93 / 0.95, with the suppression at IoU 0.5
    0.93 / 0.93; R12's 0.97 / 0.92; R14's 0.87 / 0.94; R16's 0.87 / 0.90)."""
    from mlla_graph.detect.yolo import YoloDetector
    from mlla_graph.sim.rendered import box_iou

    ds = paper.dataset
    dets = [YoloDetector(ds.camera, backend=b) for b in ("onnxruntime", "onnxruntime-int8")]
    best = ([], [])
    for _, img in _seed0_frames(paper):
        a, b = (d.detect(0.0, img.image, img.depth_m).detections for d in dets)
        if a and b:
            same = np.array([[x.cls == y.cls for y in b] for x in a])
            iou = box_iou([x.bbox_px for x in a], [y.bbox_px for y in b]) * same
            best[0].extend(iou.max(axis=1))
            best[1].extend(iou.max(axis=0))
    print(f"\nfloat boxes kept {np.mean(np.array(best[0]) >= 0.7):.3f}, 8-bit boxes kept {np.mean(np.array(best[1]) >= 0.7):.3f}")
    assert len(best[0]) >= 80 and min(np.mean(np.array(side) >= 0.7) for side in best) >= 0.85


def test_the_labels_as_boxes(paper):
    """``detector.source: labels`` on seed 0's frames every 30 s (exact depth): every label
    with a stereo depth at its box centre is a box of its class at the label's box, named by
    its landmark, at confidence 0.99; its range, read at the box centre, lies beyond a
    crater's centre (the far inner wall: +0.39 sizes, median) and before a rock's (its
    front: -0.41 sizes), as YOLO's boxes do (docs/detector.md: +0.28 / -0.45 sizes)."""
    from mlla_graph.sections.sim import DetectorConfig
    from mlla_graph.sim.labels import image_labels
    from mlla_graph.sim.rendered import LABEL_CONFIDENCE, frame_detector, label_ranges

    ds, lm, sun = paper.dataset, paper.scene.landmarks, Config().render.sun_elevation_deg
    detect = frame_detector(DetectorConfig(source="labels"), ds.camera, lm, sun)
    n_labels, err, cls = 0, [], []
    for frame, img in _seed0_frames(paper):
        labels = image_labels(img, lm, sun)
        boxes = detect(frame.t_s, img, img.depth_m).detections
        at = {int(i): k for k, i in enumerate(labels.id)}
        r = label_ranges(labels, lm, img.p_CinG_m)
        for d in boxes:
            k = at[d.true_id]
            assert int(d.cls) == labels.cls[k] and d.bbox_px == tuple(labels.box_px[k]) and d.confidence == LABEL_CONFIDENCE
            err.append((d.range_m - r[k]) / d.size_m)
            cls.append(int(d.cls))
        n_labels += len(labels)
    err, cls = np.array(err), np.array(cls)
    print(f"\n{len(err)} boxes of {n_labels} labels")
    assert n_labels >= 300 and len(err) >= 0.95 * n_labels
    assert 0.2 < np.median(err[cls != LandmarkClass.ROCK]) < 0.6 and -0.6 < np.median(err[cls == LandmarkClass.ROCK]) < -0.2


def test_simulate_with_the_labels_source():
    """A 12 m traverse with the labels as boxes: the semantic frames' times, every box named
    by a landmark of the scene, the run's calibration the labels' own."""
    from mlla_graph.detect.calibration import LABELS_CALIBRATION, DetectorCalibration, run_calibration

    cfg = config_from_dict({"trajectory": {"length_m": 12.0}, "camera": {"frame_rate_hz": 1.0},
                            "detector": {"source": "labels"}}, "test")
    sim = simulate(cfg, 3)
    ds = sim.dataset
    semantic = simulate(config_from_dict({"trajectory": {"length_m": 12.0}, "camera": {"frame_rate_hz": 1.0}}, "test"), 3).dataset
    assert [f.t_s for f in ds.frames] == [f.t_s for f in semantic.frames]
    ids = {d.true_id for f in ds.frames for d in f.detections}
    assert len(ids) >= 10 and ids <= set(sim.scene.landmarks.id.tolist())
    calib = run_calibration(ds, cfg)
    own = DetectorCalibration.from_json(LABELS_CALIBRATION.read_text(), LABELS_CALIBRATION)[0]
    assert calib is not None and calib.boxes is not None and own.boxes is not None
    np.testing.assert_array_equal(calib.boxes.lateral, own.boxes.lateral)
    np.testing.assert_array_equal(calib.boxes.size_sigma_rel, own.boxes.size_sigma_rel)
    assert calib.imgsz == own.imgsz and calib.skip_sky == own.skip_sky


def test_stereo_frame_ranges_boxes_and_drops_those_without_depth():
    """detect/stereo_boxes.py on a flat depth map of 20 m: a box's range is the depth along its
    centre's bearing, its size w r / f; a box at the border is partial; boxes whose centre
    has no depth (NaN, or 0) are dropped with their ids; no boxes, no detections."""
    from mlla_graph.data.dataset import calibration_from_config
    from mlla_graph.detect.stereo_boxes import stereo_frame

    cam = calibration_from_config(Config())[0]
    depth = np.full((cam.height_px, cam.width_px), 20.0)
    depth[100, 100] = np.nan
    depth[200, 200] = 0.0
    box = np.array([[500.0, 330.0, 540.0, 350.0], [95.0, 95.0, 105.0, 105.0], [195.0, 195.0, 205.0, 205.0],
                    [0.0, 400.0, 30.0, 420.0]])
    frame = stereo_frame(cam, 3.0, box, [0, 1, 2, 2], [0.9, 0.8, 0.7, 0.6], depth, [11, 12, 13, 14])
    assert frame.t_s == 3.0 and [d.true_id for d in frame.detections] == [11, 14]
    near, edge = frame.detections
    c = cam.box_centre_px(box[:1])
    assert near.range_m == pytest.approx(20.0 / cam.bearing_C(c)[0, 2]) and near.range_m > 20.0
    assert near.size_m == pytest.approx(40.0 * near.range_m / cam.focal_px)
    assert (near.partial, edge.partial) == (False, True) and edge.cls == LandmarkClass.ROCK and edge.confidence == 0.6
    assert [d.true_id for d in stereo_frame(cam, 0.0, box[:1], [0], [0.5], depth).detections] == [-1]
    assert stereo_frame(cam, 0.0, np.zeros((0, 4)), [], [], depth).detections == ()


def test_calibrate_detector_keeps_its_boxes_for_a_refit(tmp_path, monkeypatch, capsys):
    """scripts/calibrate_detector.py --boxes: the held-out boxes (the labels as boxes, one
    seed, a frame a minute) are written beside the calibration, a second run reads them
    instead of rendering and fits the same calibration to the bit; the labels found by the
    height of their box (each label, as its own box, is found); boxes of another command
    (other seeds), a file written before the labels' heights were kept or one that is not a
    file of boxes are a one-line error naming it, exit status 2, and so are confidence bands
    of the labels (one confidence); the same boxes kept as YOLO's are refitted with
    confidence bands (``--conf-bands``: the one band that holds them fitted as ``fit_conf_scale``
    fits them, the others 1)."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
    import calibrate_detector

    boxes = tmp_path / "boxes.npz"

    def run(*args: str) -> None:
        monkeypatch.setattr(sys, "argv", ["calibrate_detector.py", "--source", "labels", "--seeds", "56", "--every", "60",
                                          "--boxes", str(boxes), *args])
        calibrate_detector.main()

    run("--out", str(tmp_path / "a.json"))
    table = [line for line in capsys.readouterr().out.splitlines() if line.startswith(("| rimmed", "| flat", "| rock"))]
    assert len(table) >= 3 and all("1.00 of" in line for line in table[:3])  # each label is its own box
    assert boxes.is_file() and not list(tmp_path.glob(".*partial*"))
    with np.load(boxes) as f:
        assert len(f["box_cls"]) >= 50 and f["pair_lateral_hv"].shape[0] == 2 and f["pair_lateral_hv"].shape[2] == 2

    def no_rendering(*args, **kwargs):
        raise AssertionError("rendered again")
    monkeypatch.setattr(calibrate_detector, "held_out_boxes", no_rendering)
    run("--out", str(tmp_path / "b.json"))
    assert (tmp_path / "a.json").read_text() == (tmp_path / "b.json").read_text()
    capsys.readouterr()
    for bad, why in (("--seeds", "the boxes of another command"), ("--every", "the boxes of another command")):
        with pytest.raises(SystemExit) as exc:
            run("--out", str(tmp_path / "c.json"), bad, "57")
        assert exc.value.code == 2
        err = capsys.readouterr().err.strip().splitlines()[-1]
        assert f"--boxes {boxes}: {why}" in err
    with pytest.raises(SystemExit) as exc:
        run("--out", str(tmp_path / "c.json"), "--conf-bands")
    assert exc.value.code == 2 and "--conf-bands: the labels as boxes have one confidence" in capsys.readouterr().err
    import argparse

    from mlla_graph.detect.yolo import IMGSZ, SKIP_SKY, WEIGHTS
    from mlla_graph.sections.sim import DetectorConfig

    as_yolo = argparse.Namespace(seeds=[56], every=60, box_conf=0.25, source="yolo", weights=WEIGHTS, conf=0.05, imgsz=IMGSZ,
                                 backend="auto", skip_sky=SKIP_SKY)
    with np.load(boxes) as f:  # the same boxes, kept as the shipped YOLO's (each at confidence 0.99, so in one band)
        np.savez(tmp_path / "yolo.npz", **{k: f[k] for k in f.files if k != "stamp"},
                 stamp=np.array(calibrate_detector.boxes_stamp(as_yolo, DetectorConfig())))
    monkeypatch.setattr(sys, "argv", ["calibrate_detector.py", "--seeds", "56", "--every", "60", "--boxes",
                                      str(tmp_path / "yolo.npz"), "--conf-bands", "--out", str(tmp_path / "y.json")])
    calibrate_detector.main()
    assert "factors per confidence band" in capsys.readouterr().out
    from mlla_graph.detect.box_noise import fit_conf_scale
    from mlla_graph.detect.calibration import DetectorCalibration

    fitted = DetectorCalibration.from_json((tmp_path / "y.json").read_text(), tmp_path / "y.json")[0].boxes
    assert fitted.conf_edges[-2:].tolist() == [0.7, 1.0] and np.all(fitted.conf_scale[:-1] == 1.0)
    with np.load(tmp_path / "yolo.npz") as f:
        again = fit_conf_scale(f["box_cls"], f["box_conf"], f["size"], f["range_err"], f["sigma_r"], f["lateral_hv"],
                               f["sigma_lat"], fitted, float(np.max(f["map_var"])))
    np.testing.assert_array_equal(fitted.conf_scale, again)  # the script's fit on the kept boxes
    assert np.any(again[-1] != 1.0)
    kept = boxes.read_bytes()
    with np.load(boxes) as f:
        np.savez(boxes, **{k: f[k] for k in f.files if k != "label_h"})  # written before the heights were kept
    with pytest.raises(SystemExit) as exc:
        run("--out", str(tmp_path / "c.json"))
    assert exc.value.code == 2 and "written before the labels' label_h were kept" in capsys.readouterr().err
    for broken in (b"not an archive", kept[:200]):  # not one; one cut short
        boxes.write_bytes(broken)
        with pytest.raises(SystemExit) as exc:
            run("--out", str(tmp_path / "c.json"))
        assert exc.value.code == 2 and "not a file of held-out boxes" in capsys.readouterr().err
    assert not (tmp_path / "c.json").exists()


def _seed_lists(seed, every, detector, box_conf):
    """A stand-in of calibrate_detector._seed_boxes: lists that name their seed and process
    (module level: the pool pickles it by name)."""
    import os

    from calibrate_detector import HELD_OUT_KEYS

    out = {k: [] for k in HELD_OUT_KEYS}
    out["cls"], out["conf"], out["map_var"] = [seed] * (seed - 50), [os.getpid()] * (seed - 50), [float(seed)]
    return out


def test_held_out_boxes_from_two_processes_join_in_the_seeds_order(monkeypatch):
    """scripts/calibrate_detector.py --workers: the seeds' lists (here stand-ins that name
    their seed and process) join in the seeds' order whatever process made them. (Each
    seed's boxes depend on its seed alone, its own random streams: on seeds 56-57 at every
    200th frame, the labels as boxes, two processes gave the 588 boxes of one, every array
    equal.)"""
    import os
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
    import calibrate_detector

    monkeypatch.setattr(calibrate_detector, "_seed_boxes", _seed_lists)
    b = calibrate_detector.held_out_boxes([57, 53, 56], 60, None, 0.25, workers=2)
    assert b["cls"].tolist() == [57] * 7 + [53] * 3 + [56] * 6 and b["map_var"].tolist() == [57.0, 53.0, 56.0]
    assert os.getpid() not in set(b["conf"].tolist())  # made in the pool's processes
    assert b["pair_size"].shape == (2, 0)
