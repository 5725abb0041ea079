"""A detector's calibration: P(the box shows a true landmark | class, confidence, range), and
what its boxes add to the measurement model of a detection (``detect.box_noise.BoxNoise``).

A detector's confidence is a score, not a probability, and a box far away is less often a
true landmark at the same score. Per class, a logistic model

    P = expit(a + b logit(confidence) + c ln(range / 10 m))

is fitted by maximum likelihood (scipy, with a weak Gaussian prior on the weights so that a
class with few boxes stays near ``P = confidence``) to validation frames' boxes, each known
true or false from the rendered instance buffer (``sim.rendered.with_true_ids``). The
matcher uses P in its false-positive hypothesis (``mlla.matcher``).

A detector also confuses classes: on R7's held-out frames half the true boxes of flat
craters say rimmed, a quarter of the rimmed ones flat. ``class_confusion`` is P(detected
class | the landmark's class), counted on the boxes that name a landmark (any class) at
the matcher's operating confidence, add-one smoothed; the matcher weighs, in its
ambiguity test, a candidate of another class by how likely the box's class is from it
(``Matcher``: a box labelled flat beside a rimmed crater at least as near is ambiguous,
not a fix of a flat one behind it).

A calibration is saved as JSON beside the weights (``NAME.calibration.json``) with the
SHA-256 of the weights it was fitted for and the inference width the detector ran at
(``detector.yolo_imgsz``: the boxes, and so their noise and confidences, change with it; a
file without one was fitted at 640, the only width before it) and whether it saw the frame
below the sky only (``detector.yolo_skip_sky``: the model's input changes with it; a file
without the stamp saw the whole frame); ``load_calibration`` returns None for other
weights, another width or the other input. A file without ``box_noise`` (fitted
before it existed) has none: the boxes are then taken for exact. The rendered labels as
boxes (``detector.source: labels``, the bound of a detector of these labels) have a
calibration of their own, fitted the same way (``scripts/calibrate_detector.py --source
labels``), stamped ``LABELS_SOURCE`` instead of a checksum: ``LABELS_CALIBRATION``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.optimize import minimize
from scipy.special import expit, log_expit, logit

from mlla_graph import MllaError
from mlla_graph.detect.box_noise import BoxNoise
from mlla_graph.detect.yolo import IMGSZ, SKIP_SKY, chosen_model, configured_weights, sha256_of
from mlla_graph.sections.sim import DetectorConfig
from mlla_graph.types import LandmarkClass

RANGE_SCALE_M = 10.0
PRIOR_SIGMA = 3.0  # prior sigma of each weight about (0, 1, 0): P = confidence
_EPS = 1e-6
LEGACY_IMGSZ = 640  # the inference width of a calibration file that names none [px]
LABELS_CALIBRATION = Path(__file__).resolve().parent / "weights" / "labels.calibration.json"
LABELS_SOURCE = "labels"  # the source stamp of the labels' calibration (no weights to checksum)


def _features(conf: np.ndarray, range_m: np.ndarray) -> np.ndarray:
    c = np.clip(np.asarray(conf, float), _EPS, 1.0 - _EPS)
    r = np.clip(np.asarray(range_m, float), 0.5, None)
    return np.column_stack([np.ones(len(c)), logit(c), np.log(r / RANGE_SCALE_M)])


@dataclass(frozen=True)
class DetectorCalibration:
    """A detector's calibration (module doc): its confidence model and its boxes' noise."""

    weights: np.ndarray  # (classes, 3): a, b, c per LandmarkClass value
    n_boxes: np.ndarray  # (classes,) boxes each class was fitted on
    boxes: BoxNoise | None = None  # None: the boxes are taken for exact
    imgsz: int = IMGSZ  # the inference width the detector was calibrated at [px]
    class_confusion: np.ndarray | None = None  # (classes, classes) P(detected | landmark class), rows the landmark's
    skip_sky: bool = SKIP_SKY  # whether the detector saw the frame below the sky only (detector.yolo_skip_sky)

    def probability(self, cls: np.ndarray, conf: np.ndarray, range_m: np.ndarray) -> np.ndarray:
        """P(true landmark) per box (module doc); a NaN range counts as RANGE_SCALE_M."""
        r = np.where(np.isfinite(range_m), range_m, RANGE_SCALE_M)
        X = _features(conf, r)
        return expit(np.einsum("ij,ij->i", X, self.weights[np.asarray(cls, int)]))

    def to_json(self, source_sha256: str) -> str:
        spec: dict = {"source_sha256": source_sha256, "imgsz": self.imgsz, "skip_sky": self.skip_sky,
                      "model": "expit(a + b logit(conf) + c ln(range / 10 m))",
                      "classes": {c.label: {"abc": self.weights[int(c)].tolist(), "n_boxes": int(self.n_boxes[int(c)])}
                                  for c in LandmarkClass}}
        if self.class_confusion is not None:
            spec["class_confusion"] = {"model": "P(detected class | landmark class)", "rows": {
                c.label: {d.label: float(self.class_confusion[int(c), int(d)]) for d in LandmarkClass} for c in LandmarkClass}}
        if self.boxes is not None:
            spec["box_noise"] = self.boxes.to_spec()
        return json.dumps(spec, indent=1) + "\n"

    @classmethod
    def from_json(cls, text: str, path: Path) -> tuple["DetectorCalibration", str]:
        try:
            spec = json.loads(text)
            rows = [spec["classes"][c.label] for c in LandmarkClass]
            w = np.array([r["abc"] for r in rows], dtype=float)
            n = np.array([r["n_boxes"] for r in rows], dtype=int)
            source = str(spec["source_sha256"])
            imgsz = int(spec.get("imgsz", LEGACY_IMGSZ))
            skip_sky = spec.get("skip_sky", False)
            if not isinstance(skip_sky, bool):
                raise TypeError(f"skip_sky: {skip_sky!r}, not true or false")
            confusion = None
            if "class_confusion" in spec:
                conf_rows = spec["class_confusion"]["rows"]
                confusion = np.array([[conf_rows[c.label][d.label] for d in LandmarkClass] for c in LandmarkClass], dtype=float)
            boxes = BoxNoise.from_spec(spec["box_noise"], path) if "box_noise" in spec else None
        except (json.JSONDecodeError, KeyError, TypeError, ValueError) as err:
            raise MllaError(f"{path}: not a detector calibration ({type(err).__name__}: {err})") from None
        if w.shape != (len(LandmarkClass), 3) or not np.all(np.isfinite(w)):
            raise MllaError(f"{path}: each class needs three finite weights 'abc'")
        if confusion is not None and not (np.all((confusion > 0) & (confusion <= 1))
                                          and np.allclose(confusion.sum(axis=1), 1.0, atol=1e-6)):
            raise MllaError(f"{path}: class_confusion: each row needs probabilities in (0, 1] that sum to 1")
        return cls(w, n, boxes, imgsz, confusion, skip_sky), source


def fit_calibration(cls: np.ndarray, conf: np.ndarray, range_m: np.ndarray, is_true: np.ndarray) -> DetectorCalibration:
    """Per-class logistic fit of ``is_true`` on confidence and range (module doc)."""
    cls, y = np.asarray(cls, int), np.asarray(is_true, bool)
    X = _features(conf, np.where(np.isfinite(range_m), range_m, RANGE_SCALE_M))
    prior = np.array([0.0, 1.0, 0.0])
    W, N = np.tile(prior, (len(LandmarkClass), 1)), np.zeros(len(LandmarkClass), dtype=int)
    for c in LandmarkClass:
        m = cls == int(c)
        N[int(c)] = int(m.sum())
        if not m.any():
            continue
        Xc, sign = X[m], np.where(y[m], 1.0, -1.0)

        def nll(w, Xc=Xc, sign=sign):
            z = Xc @ w
            d = w - prior
            grad_z = -sign * expit(-sign * z)
            return -np.sum(log_expit(sign * z)) + 0.5 * d @ d / PRIOR_SIGMA**2, Xc.T @ grad_z + d / PRIOR_SIGMA**2

        W[int(c)] = minimize(nll, prior, jac=True, method="BFGS").x
    return DetectorCalibration(W, N)


def fit_class_confusion(landmark_cls: np.ndarray, detected_cls: np.ndarray) -> np.ndarray:
    """``DetectorCalibration.class_confusion`` (module doc) from the class values of boxes
    that name a landmark, ``landmark_cls`` (the landmark's) and ``detected_cls`` (the
    box's), (n,) each: per landmark class the counts of the detected classes plus one, as
    shares."""
    k = len(LandmarkClass)
    counts = np.ones((k, k))
    np.add.at(counts, (np.asarray(landmark_cls, int), np.asarray(detected_cls, int)), 1.0)
    return counts / counts.sum(axis=1, keepdims=True)


def calibration_file(det: DetectorConfig | None, choice: str | None) -> Path | None:
    """The file ``mlla.detector_calibration`` (``choice``) names for detections of ``det``
    (None: a run without a detector config): "auto": the one beside the YOLO weights when
    they are YOLO's, ``LABELS_CALIBRATION`` when they are the rendered labels, else none; a
    path: that file (for any weights); None: none."""
    if choice is None:
        return None
    if choice != "auto":
        return Path(choice)
    if det is not None and det.source == "labels":
        return LABELS_CALIBRATION
    if det is None or det.source != "yolo":
        return None
    return calibration_path(configured_weights(det))


def run_calibration(ds, cfg) -> DetectorCalibration | None:
    """The calibration of ``calibration_file`` for a run (a ``Dataset``, its config's
    ``detector``) under ``cfg.mlla.detector_calibration``; "auto" takes the file only when
    it was fitted for these weights, width and input (``load_calibration``)."""
    choice = cfg.mlla.detector_calibration
    det = getattr(getattr(ds, "config", None), "detector", None)
    path = calibration_file(det, choice)
    if path is None:
        return None
    if choice != "auto":
        if not path.is_file():
            raise MllaError(f"mlla.detector_calibration: {path}: no such file")
        return DetectorCalibration.from_json(path.read_text(), path)[0]
    assert det is not None  # "auto" names a file only for a detector's detections
    if det.source == "labels":
        return load_labels_calibration(path)
    return load_calibration(configured_weights(det), det.yolo_imgsz, det.yolo_skip_sky)


def detector_files(cfg) -> dict[str, str]:
    """The SHA-256 of each file a simulated run of ``cfg`` reads beside its config: for
    YOLO its weights and the exported model its backend runs (``chosen_model``), and the
    calibration file the matcher takes (``calibration_file``), those that exist; {} for the
    semantic camera without a calibration, and for a run without the camera (no frames to
    detect). A campaign records them (``eval.store``)."""
    det = cfg.detector
    if not cfg.camera.enabled:
        return {}
    files: dict[str, Path | None] = {}
    if det.source == "yolo":
        weights = configured_weights(det)
        files["detector_weights"] = weights
        if weights.is_file():
            files["detector_model"] = chosen_model(weights, det.yolo_imgsz, det.yolo_backend)[0]
    files["detector_calibration"] = calibration_file(det, cfg.mlla.detector_calibration)
    return {k: sha256_of(f) for k, f in files.items() if f is not None and f.is_file()}


def load_labels_calibration(path: Path = LABELS_CALIBRATION) -> DetectorCalibration | None:
    """The calibration fitted for the rendered labels as boxes (``detector.source: labels``,
    stamped ``LABELS_SOURCE``), None without one; a file stamped for weights is an error."""
    if not path.is_file():
        return None
    calib, source = DetectorCalibration.from_json(path.read_text(), path)
    if source != LABELS_SOURCE:
        raise MllaError(f"{path}: a calibration of weights {source[:12]}..., not of the labels (scripts/calibrate_detector.py "
                        "--source labels)")
    return calib


def calibration_path(weights: Path) -> Path:
    return Path(weights).with_suffix(".calibration.json")


def load_calibration(weights: Path, imgsz: int = IMGSZ, skip_sky: bool = SKIP_SKY) -> DetectorCalibration | None:
    """The calibration fitted for ``weights`` run at the inference width ``imgsz``, below
    the sky or not (``skip_sky``; module doc), or None."""
    path = calibration_path(weights)
    if not path.is_file():
        return None
    calib, source = DetectorCalibration.from_json(path.read_text(), path)
    return calib if source == sha256_of(weights) and calib.imgsz == imgsz and calib.skip_sky == skip_sky else None
