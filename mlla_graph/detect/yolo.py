"""The YOLO26n image detector (paper §3.1, via ultralytics): the only module that imports
ultralytics.

``YoloDetector.detect`` turns a rendered (or real) image and its stereo depth into a
``Frame`` (``detect.stereo_boxes``: each box ranged on the depth at its centre). The depth map is the stereo's
(measured; a simulation measures the whole rendered map, ``StereoModel.measure_depth_map``,
one draw a pixel, so the noise a box reads does not depend on which other boxes the
detector finds: two detectors, or two settings of one, on a seed see the same stereo
noise, and a difference between their runs is their boxes'). ``true_id`` is -1: an image
detector does not know the landmark.

One box per landmark and class. The boxes' non-maximum suppression is per class, as
ultralytics' is, at IoU ``detector.yolo_nms_iou`` (0.5, the IoU of the detection recall and the
mAP50; ultralytics' default 0.7 left two boxes of one class on one landmark, overlapping at IoU
0.5-0.7, about 290 times a run on R7's boxes of the YOLO campaign's seeds 70-74). The second box is no second landmark: the joint
assignment (``mlla.assignment``, no landmark used twice in a frame) can only give it a
neighbour, a false fix. Boxes of two classes on one crater (rimmed and flat: the model
confuses them) both stay: the matcher gates candidates by class, and the box of the
crater's own class is the one that can match it (suppressing across the crater classes
cost fixes of the right crater and gave no better RMSE: docs/detector.md).

Inference backend (``detector.yolo_backend``): ONNX Runtime when the weights have an
exported model beside them (``NAME.onnx`` from ``scripts/export_detector.py``, with
``NAME.onnx.json`` holding the SHA-256 of the checkpoint it was exported from, so a model
left behind by retrained weights is not used), PyTorch otherwise; "onnxruntime-int8" runs
the 8-bit copy (``NAME.int8.onnx``, ``export_detector.py --int8``: weights and activations
quantized to 8 bits, statically calibrated on rendered frames), which the CPU runs faster
but whose boxes move (docs/detector.md: its latency, its boxes against the float model's,
and the YOLO campaign with it); "auto" takes it only when there is no float model.
PyTorch runs through ultralytics' predictor; ONNX Runtime runs the exported graph itself (``OnnxBoxes``: the predictor's
scaling, its decoding of the one-to-many head and its class-aware non-maximum suppression,
at most 300 boxes, by OpenCV), which saves the predictor's ~25 ms a frame and
never imports ultralytics or torch. Both run on the frame resized by one factor to
``imgsz`` pixels wide (``detector.yolo_imgsz``, a multiple of YOLO's stride 32; the rows
below filled with ultralytics' grey up to a multiple of 32, none for the 640 x 480 frame
at 768: ``model_input``) and map the boxes back to the frame's pixels. Upscaling
helps the small boxes: the R7 weights, trained at 640, reach held-out mAP50 0.222 at 640,
0.261 at 768, 0.293 at 896 (docs/detector.md). An export is used only at the width it was
exported for; its height is free (ONNX's dynamic axes).

The sky (``detector.yolo_skip_sky``, on by default: docs/detector.md): the airless sky is black, and nothing the detector
looks for lies in it. The rows at the top of a frame that hold no pixel brighter than
``SKY_GREY`` (fewer than ``SKY_ROW_PX`` of them a row) are sky (``sky_rows``). The model
runs on its input (the whole frame resized) from a row on the grid of its stride, at least
``SKY_MARGIN_PX`` above the first row of ground, down: a far landmark on the horizon keeps
sky above it as context, and each kept pixel meets the network's filters where it meets them
on the whole frame. The network is not shift-invariant: on frames of seed 0, the frame shifted
down by one row keeps 0.71 of the boxes at IoU >= 0.7 with their class, cropped on the
stride's grid 0.95 (docs/detector.md). On the held-out frames the first row of ground lies
210 rows down (median; 133 at the tenth percentile): the model sees about 0.6 of the frame,
and its cost falls by about as much (BENCHMARKS.md). A frame whose sky is not dark (a bright Earth,
stray light) is run whole from the first bright row on.

Nothing is downloaded: ``offline_ultralytics`` points ultralytics at a settings folder of
its own, holding matplotlib's DejaVu Sans as the Arial.ttf it looks for, and sets
``YOLO_OFFLINE``. The weights ship in the package (``scripts/train_detector.py`` makes them;
``docs/detector.md`` has their rounds and figures).
"""

from __future__ import annotations

import ast
import hashlib
import json
import os
import shutil
from pathlib import Path
from typing import TYPE_CHECKING, get_args

import numpy as np

from mlla_graph import MllaError
from mlla_graph.camera import PinholeCamera
from mlla_graph.detect.stereo_boxes import stereo_frame
from mlla_graph.sections.sim import DetectorConfig, YoloBackend
from mlla_graph.types import Frame, LandmarkClass

if TYPE_CHECKING:
    import torch

WEIGHTS = Path(__file__).resolve().parent / "weights" / "yolo26n_lunar.pt"
IMGSZ = DetectorConfig().yolo_imgsz  # the default inference width [px]


def _host(x: torch.Tensor | np.ndarray) -> np.ndarray:
    """A column of ultralytics' boxes as a numpy array (it holds tensors, or arrays once moved)."""
    return x if isinstance(x, np.ndarray) else x.cpu().numpy()


def sha256_of(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def configured_weights(det: DetectorConfig) -> Path:
    """The weights ``detector.yolo_weights`` names (None: the shipped ``WEIGHTS``)."""
    return Path(det.yolo_weights) if det.yolo_weights else WEIGHTS


def exported_model(weights: Path, width_px: int, int8: bool = False) -> Path | None:
    """The ONNX model exported from ``weights`` for images ``width_px`` wide, of any height
    (``NAME.onnx``; ``int8``: its 8-bit quantized copy ``NAME.int8.onnx``; module doc), or
    None when there is none, or it was exported from other weights or for another width (or
    for one height only, as exports were before the sky was skipped)."""
    onnx = weights.with_suffix(".int8.onnx" if int8 else ".onnx")
    stamp = onnx.with_suffix(".onnx.json")
    if not onnx.is_file() or not stamp.is_file():
        return None
    try:
        meta = json.loads(stamp.read_text())
        source, width = meta.get("source_sha256"), meta.get("width_px")
    except (json.JSONDecodeError, AttributeError, TypeError):
        return None
    return onnx if source == sha256_of(weights) and width == width_px else None


STRIDE = 32  # YOLO's largest stride: both sides of its input are multiples of it


def inference_hw(width_px: int, height_px: int, imgsz: int) -> tuple[int, int]:
    """(height, width) of the model's input for a frame resized to ``imgsz`` pixels wide
    (module doc): its height rounded up to the stride; a width off the stride is an error."""
    if imgsz <= 0 or imgsz % STRIDE:
        raise MllaError(f"detector.yolo_imgsz: {imgsz} px wide, must be a positive multiple of {STRIDE}")
    return -(-round(height_px * imgsz / width_px) // STRIDE) * STRIDE, imgsz


PAD_GREY = 114  # ultralytics' letterbox fill
SKY_GREY = 40  # a pixel brighter than this is not the black sky (the rendered sky is 0, JPEG noise on it < 10)
SKY_ROW_PX = 3  # a row with this many such pixels is ground (a star or two is not)
SKY_MARGIN_PX = 32  # rows of sky above the first row of ground the model still sees [px of the frame]


def sky_rows(image: np.ndarray) -> int:
    """The rows at the top of a grey frame that are sky, less a margin (module doc): those
    above the first row with SKY_ROW_PX pixels brighter than SKY_GREY, less SKY_MARGIN_PX."""
    ground = np.count_nonzero(image > SKY_GREY, axis=1) >= SKY_ROW_PX
    return max(0, (int(np.argmax(ground)) if ground.any() else image.shape[0]) - SKY_MARGIN_PX)


def model_input(image: np.ndarray, width_px: int, skip_sky: bool = False) -> tuple[np.ndarray, float, int]:
    """A grey (H, W) image as the model's input ``width_px`` wide: resized by one factor to
    that width (OpenCV's bilinear resize, as ultralytics' letterbox does it), the rows below
    filled with ultralytics' grey up to a multiple of YOLO's stride; ``skip_sky``: from the
    last row on the stride's grid above ``sky_rows`` on (module doc). Returns it, the factor
    and the input rows left out at the top. Both backends run on it, so they see the same
    pixels."""
    import cv2

    scale = width_px / image.shape[1]
    size = (width_px, round(image.shape[0] * scale))
    x = image if size == (image.shape[1], image.shape[0]) else cv2.resize(image, size, interpolation=cv2.INTER_LINEAR)
    top = int(sky_rows(image) * scale) // STRIDE * STRIDE if skip_sky else 0
    if top:
        x = x[top:]
    rows = -(-x.shape[0] // STRIDE) * STRIDE
    if x.shape[0] < rows:
        x = np.vstack([x, np.full((rows - x.shape[0], x.shape[1]), PAD_GREY, dtype=x.dtype)])
    return x, scale, top


def offline_ultralytics(settings_dir: str | Path) -> None:
    """Make ultralytics work without network: settings (and its font) in ``settings_dir``,
    unless YOLO_CONFIG_DIR is already set."""
    settings = Path(os.environ.setdefault("YOLO_CONFIG_DIR", str(settings_dir)))
    settings.mkdir(parents=True, exist_ok=True)
    font = settings / "Arial.ttf"
    if not font.exists():
        import matplotlib

        shutil.copyfile(Path(matplotlib.get_data_path()) / "fonts" / "ttf" / "DejaVuSans.ttf", font)
    os.environ["YOLO_OFFLINE"] = "1"


BACKENDS: tuple[YoloBackend, ...] = get_args(YoloBackend)  # "auto": the float ONNX model, else the 8-bit one, else PyTorch

SKIP_SKY = DetectorConfig().yolo_skip_sky  # whether the model skips the rows of sky (module doc)
NMS_IOU = DetectorConfig().yolo_nms_iou  # the suppression's default IoU (module doc; ultralytics' is 0.7)
MAX_BOXES = 300  # ultralytics' max_det


class OnnxBoxes:
    """The exported model under ONNX Runtime (module doc): ``boxes`` gives a grey image's
    boxes (xyxy [px]), model class indices and confidences above ``conf``, run on its
    ``model_input`` ``width_px`` wide (``skip_sky``: below the sky)."""

    def __init__(self, onnx: Path, width_px: int, nms_iou: float = NMS_IOU):
        import onnxruntime

        self.width_px, self.nms_iou = width_px, nms_iou
        try:
            self.session = onnxruntime.InferenceSession(str(onnx), providers=["CPUExecutionProvider"])
            meta = self.session.get_modelmeta().custom_metadata_map
            self.names: dict[int, str] = ast.literal_eval(meta["names"])
        except Exception as err:  # onnxruntime raises its own kinds on a bad model
            raise MllaError(f"{onnx}: not an exported YOLO model ({type(err).__name__}: {err})".splitlines()[0]) from None
        self.input_name, out = self.session.get_inputs()[0].name, self.session.get_outputs()[0]
        if len(out.shape) != 3 or out.shape[1] != 4 + len(self.names):
            raise MllaError(f"{onnx}: output {out.shape} is not the one-to-many head (1, 4 + classes, boxes)")

    def boxes(self, image: np.ndarray, conf: float, skip_sky: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Boxes in the pixels of ``image``, run on its ``model_input``."""
        import cv2

        pixels, scale, top = model_input(image, self.width_px, skip_sky)
        x = np.broadcast_to(pixels.astype(np.float32) / np.float32(255.0), (1, 3, *pixels.shape))
        pred = self.session.run(None, {self.input_name: np.ascontiguousarray(x)})[0][0].T  # (boxes, 4 + classes)
        scores = pred[:, 4:]
        cls = scores.argmax(axis=1)
        p = scores[np.arange(len(cls)), cls]
        keep = p > conf
        xywh, cls, p = pred[keep, :4].astype(float), cls[keep], p[keep]
        corner = xywh[:, :2] - 0.5 * xywh[:, 2:]
        xywh_corner = np.hstack([corner, xywh[:, 2:]]).tolist()
        kept = cv2.dnn.NMSBoxesBatched(xywh_corner, p.tolist(), cls.tolist(), conf, self.nms_iou)  # by score, descending
        best = np.asarray(kept, dtype=int).reshape(-1)[:MAX_BOXES]
        h, w = image.shape
        box = (np.hstack([corner[best], corner[best] + xywh[best, 2:]]) + [0.0, top, 0.0, top]) / scale
        box = np.clip(box, 0.0, [w, h, w, h])
        return box, cls[best], p[best].astype(float)


class UltralyticsBoxes:
    """The checkpoint through ultralytics' predictor on PyTorch: ``boxes`` as ``OnnxBoxes``."""

    def __init__(self, weights: Path, settings_dir: str | Path | None, width_px: int, nms_iou: float = NMS_IOU):
        offline_ultralytics(settings_dir or Path.home() / ".config" / "mlla_graph" / "ultralytics")
        from ultralytics import YOLO

        try:
            self.model = YOLO(str(weights), task="detect")
        except Exception as err:  # ultralytics and torch raise many kinds on a bad checkpoint
            raise MllaError(f"{weights}: not a YOLO checkpoint ({type(err).__name__}: {err})".splitlines()[0]) from None
        self.names = dict(self.model.names)
        self.width_px, self.nms_iou = width_px, nms_iou

    def boxes(self, image: np.ndarray, conf: float, skip_sky: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        from ultralytics.engine.results import Results

        pixels, scale, top = model_input(image, self.width_px, skip_sky)  # at the input size: ultralytics' letterbox leaves it
        results = self.model.predict(np.repeat(pixels[:, :, None], 3, axis=2), imgsz=pixels.shape, conf=conf,
                                     iou=self.nms_iou, device="cpu", verbose=False)
        res = next(iter(results))  # one image, not streamed: a list of one Results
        boxes = res.boxes if isinstance(res, Results) else None
        if boxes is None:
            raise MllaError(f"the detector returned no boxes (a {type(res).__name__}): not a detection model")
        h, w = image.shape
        box = np.clip((_host(boxes.xyxy).astype(float).reshape(-1, 4) + [0.0, top, 0.0, top]) / scale, 0.0, [w, h, w, h])
        return box, _host(boxes.cls).astype(int), _host(boxes.conf).astype(float)


def chosen_model(weights: Path, width_px: int, backend: YoloBackend) -> tuple[Path | None, YoloBackend]:
    """The exported model ``backend`` runs for ``weights`` at ``width_px`` (None: PyTorch on
    the checkpoint) and the backend's name ("auto": the first of BACKENDS exported; module
    doc); an unknown backend, or one not exported, is an error."""
    if backend not in BACKENDS:
        raise MllaError(f"detector.yolo_backend: {backend!r} is not one of {', '.join(BACKENDS)}")
    exports: tuple[tuple[YoloBackend, bool], ...] = (("onnxruntime", False), ("onnxruntime-int8", True))  # auto's order
    for kind, int8 in exports:
        if backend in ("auto", kind):
            onnx = exported_model(weights, width_px, int8=int8)
            if onnx is not None:
                return onnx, kind
            if backend == kind:
                raise MllaError(f"{weights}: no {'8-bit ' if int8 else ''}ONNX model exported from these weights for "
                                f"images {width_px} px wide (make it with scripts/export_detector.py --imgsz {width_px}"
                                f"{' --int8' if int8 else ''})")
    return None, "pytorch"


class YoloDetector:
    """Boxes, classes and confidences from ``weights`` (an ultralytics checkpoint whose class
    names are the ``LandmarkClass`` labels), at ``conf`` and above, on the frame resized to
    ``imgsz`` pixels wide, a box of a class dropped where a likelier one of it overlaps it
    at IoU ``nms_iou`` (module doc); ``backend`` "auto" takes the exported float ONNX model,
    else the 8-bit one, when there is one for these weights and this width, else PyTorch;
    ``skip_sky``: the model does not run on the rows of black sky above the horizon (module
    doc)."""

    def __init__(self, camera: PinholeCamera, weights: str | Path = WEIGHTS, conf: float = 0.25,
                 settings_dir: str | Path | None = None, backend: YoloBackend = "auto",
                 imgsz: int = IMGSZ, nms_iou: float = NMS_IOU, skip_sky: bool = SKIP_SKY):
        weights = Path(weights)
        if not weights.is_file():
            raise MllaError(f"{weights}: no detector weights (make them with scripts/train_detector.py)")
        inference_hw(camera.width_px, camera.height_px, imgsz)  # checks the width
        onnx, self.backend = chosen_model(weights, imgsz, backend)
        self.model: OnnxBoxes | UltralyticsBoxes = (OnnxBoxes(onnx, imgsz, nms_iou) if onnx else
                                                   UltralyticsBoxes(weights, settings_dir, imgsz, nms_iou))
        labels = {c.label: c for c in LandmarkClass}
        names = self.model.names
        if sorted(names.values()) != sorted(labels):
            raise MllaError(f"{weights}: the model's classes {sorted(names.values())} are not {sorted(labels)}")
        self._cls = np.array([int(labels[names[k]]) for k in sorted(names)])  # model class index -> LandmarkClass
        self.camera, self.conf, self.skip_sky = camera, conf, skip_sky

    def detect(self, t_s: float, image: np.ndarray, depth_m: np.ndarray) -> Frame:
        """Detections of one grey (H, W) uint8 image with its stereo depth map [m] (NaN: none)."""
        cam = self.camera
        if image.shape != (cam.height_px, cam.width_px) or depth_m.shape != image.shape:
            raise ValueError(f"image and depth must be {(cam.height_px, cam.width_px)}, got {image.shape}, {depth_m.shape}")
        box, model_cls, conf = self.model.boxes(image, self.conf, self.skip_sky)
        return stereo_frame(cam, t_s, box, self._cls[model_cls], conf, depth_m)
