"""Detections from rendered images: each frame rendered (``sim.render``) at its true pose,
its depth measured by the stereo, and its boxes found by the detector ``detector.source``
names (``frame_detector``):

* ``yolo``: the YOLO detector (``detect.yolo``); for evaluation, each box takes the true id
  of the landmark whose visible pixels' box (``sim.labels``, any landmark with pixels in the
  image) it overlaps best, at ``truth_iou`` or more (-1 otherwise). Two boxes on one
  landmark both name it: the matcher uses a landmark at most once a frame
  (``mlla.assignment``), so a fix is false when its landmark is not the one its box shows,
  whatever the frame's other boxes (those below the matcher's confidence among them) are.
* ``labels``: every label of the frame (``sim.labels``: what the image shows, the YOLO
  training labels' rule) as a box of its landmark's class with the label's box, at
  confidence ``LABEL_CONFIDENCE``, named by its own landmark: a detector that finds each
  label exactly, the bound of one trained on these labels (docs/detector.md). Its boxes
  are ranged on the stereo depth as YOLO's are (``detect.stereo_boxes``); its calibration is
  fitted as YOLO's (``scripts/calibrate_detector.py --source labels``)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace

import numpy as np
from numpy.typing import ArrayLike

from mlla_graph.camera import PinholeCamera
from mlla_graph.config import Config
from mlla_graph.detect.stereo_boxes import stereo_frame
from mlla_graph.detect.yolo import YoloDetector, configured_weights
from mlla_graph.sections.sim import DetectorConfig
from mlla_graph.sim.labels import LabelRule, Labels, image_labels
from mlla_graph.sim.render import RenderedFrame, Renderer
from mlla_graph.stereo import StereoModel
from mlla_graph.types import Frame, Landmarks
from mlla_graph.world.scene import Scene

ANY_PIXELS = LabelRule(min_pixels=1, min_signature_px=0)  # truth: every landmark the image has pixels of
LABEL_CONFIDENCE = 0.99  # the confidence of a label's box (source "labels"; the calibration's logit needs it below 1)
FrameDetector = Callable[[float, RenderedFrame, np.ndarray], Frame]  # (t_s, rendered frame, measured depth) -> boxes


def box_area(b: np.ndarray) -> np.ndarray:
    """Areas of boxes (n, 4), (x0, y0, x1, y1) [px^2]."""
    return (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])


def box_iou(a: ArrayLike, b: ArrayLike) -> np.ndarray:
    """IoU of boxes a (n, 4) against b (m, 4), (x0, y0, x1, y1) [px]: (n, m)."""
    a, b = np.asarray(a, float).reshape(-1, 4), np.asarray(b, float).reshape(-1, 4)
    w = np.clip(np.minimum(a[:, None, 2], b[None, :, 2]) - np.maximum(a[:, None, 0], b[None, :, 0]), 0, None)
    h = np.clip(np.minimum(a[:, None, 3], b[None, :, 3]) - np.maximum(a[:, None, 1], b[None, :, 1]), 0, None)
    inter = w * h
    union = box_area(a)[:, None] + box_area(b)[None, :] - inter
    return np.where(union > 0, inter / np.where(union > 0, union, 1.0), 0.0)


def labels_found(labels: Labels, detected: Frame, min_iou: float = 0.5) -> np.ndarray:
    """Per label (n,): whether a box of its class in ``detected`` overlaps it at ``min_iou``
    or more (the recall of docs/detector.md)."""
    boxes = np.array([d.bbox_px for d in detected.detections]).reshape(-1, 4)
    cls = np.array([int(d.cls) for d in detected.detections])
    if not len(labels) or not len(boxes):
        return np.zeros(len(labels), dtype=bool)
    return np.any((box_iou(labels.box_px, boxes) >= min_iou) & (cls[None, :] == labels.cls[:, None]), axis=1)


def label_ranges(labels: Labels, landmarks: Landmarks, p_CinG_m: np.ndarray) -> np.ndarray:
    """Per label (n,): the distance from the camera to its landmark's position [m]."""
    row = {int(i): k for k, i in enumerate(landmarks.id)}
    at = landmarks.position_m[[row[int(i)] for i in labels.id]].reshape(-1, 3)
    return np.linalg.norm(at - np.asarray(p_CinG_m, dtype=float), axis=1)


def with_true_ids(detected: Frame, truth_id: np.ndarray, truth_box_px: np.ndarray, min_iou: float) -> Frame:
    """``detected`` with true ids from the boxes ``truth_box_px`` (n, 4) of the landmarks
    ``truth_id`` (n,) (module doc)."""
    if not detected.detections or not len(truth_id):
        return detected
    iou = box_iou([d.bbox_px for d in detected.detections], truth_box_px)
    best = iou.argmax(axis=1)
    ids = np.where(iou[np.arange(len(best)), best] >= min_iou, np.asarray(truth_id)[best], -1)
    return replace(detected, detections=tuple(d._replace(true_id=int(t)) for d, t in zip(detected.detections, ids)))


def frame_detector(d: DetectorConfig, camera: PinholeCamera, landmarks: Landmarks, sun_elevation_deg: float) -> FrameDetector:
    """The detector ``d.source`` names ("yolo" or "labels", module doc) on the rendered frames
    of the scene of ``landmarks`` under the sun at ``sun_elevation_deg``, its boxes named by
    their true landmarks."""
    if d.source == "labels":
        def labelled(t_s: float, img: RenderedFrame, depth_m: np.ndarray) -> Frame:
            shown = image_labels(img, landmarks, sun_elevation_deg)
            return stereo_frame(camera, t_s, shown.box_px, shown.cls, np.full(len(shown), LABEL_CONFIDENCE), depth_m, shown.id)

        return labelled
    if d.source != "yolo":
        raise ValueError(f"detector.source {d.source!r} renders no images")
    detector = YoloDetector(camera, configured_weights(d), d.yolo_confidence,
                            backend=d.yolo_backend, imgsz=d.yolo_imgsz, nms_iou=d.yolo_nms_iou,
                            skip_sky=d.yolo_skip_sky)

    def yolo(t_s: float, img: RenderedFrame, depth_m: np.ndarray) -> Frame:
        shown = image_labels(img, landmarks, sun_elevation_deg, ANY_PIXELS)
        return with_true_ids(detector.detect(t_s, img.image, depth_m), shown.id, shown.box_px, d.truth_iou)

    return yolo


def detect_rendered(
    scene: Scene, semantic: list[Frame], R_BtoG: np.ndarray, p_BinG: np.ndarray, camera: PinholeCamera,
    stereo: StereoModel, cfg: Config, rng_render: np.random.Generator, rng_stereo: np.random.Generator,
) -> list[Frame]:
    """One frame of boxes per semantic frame (its time), at the body poses (R_BtoG (N, 3, 3),
    p_BinG (N, 3)), from the detector ``cfg.detector.source`` names (module doc)."""
    detect = frame_detector(cfg.detector, camera, scene.landmarks, cfg.render.sun_elevation_deg)
    renderer = Renderer(scene, camera, cfg.render, rng_render)
    out = []
    for sem, R, p in zip(semantic, R_BtoG, p_BinG):
        img = renderer.render(R, p, rng_render)
        out.append(detect(sem.t_s, img, stereo.measure_depth_map(img.depth_m, rng_stereo)))
    return out
