"""Calibrated detector confidence: P(the box shows a true landmark | class, confidence, range).

A detector's confidence is a score, not a probability, and a box far away is less often a
true landmark at the same score. Per class, a logistic model

    P = expit(a + b logit(confidence) + c ln(range / 10 m))

is fitted by maximum likelihood (scipy, with a weak Gaussian prior on the weights so that a
class with few boxes stays near ``P = confidence``) to validation frames' boxes, each known
true or false from the rendered instance buffer (``sim.rendered.with_true_ids``). The
matcher uses P in its false-positive hypothesis (``mlla.matcher``). A calibration is saved
as JSON beside the weights (``NAME.calibration.json``) with the SHA-256 of the weights it
was fitted for; ``load_calibration`` returns None for other weights.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.optimize import minimize
from scipy.special import expit, log_expit, logit

from mlla_graph import MllaError
from mlla_graph.detect.yolo import sha256_of
from mlla_graph.types import LandmarkClass

RANGE_SCALE_M = 10.0
PRIOR_SIGMA = 3.0  # prior sigma of each weight about (0, 1, 0): P = confidence
_EPS = 1e-6


def _features(conf: np.ndarray, range_m: np.ndarray) -> np.ndarray:
    c = np.clip(np.asarray(conf, float), _EPS, 1.0 - _EPS)
    r = np.clip(np.asarray(range_m, float), 0.5, None)
    return np.column_stack([np.ones(len(c)), logit(c), np.log(r / RANGE_SCALE_M)])


@dataclass(frozen=True)
class ConfidenceCalibration:
    weights: np.ndarray  # (classes, 3): a, b, c per LandmarkClass value
    n_boxes: np.ndarray  # (classes,) boxes each class was fitted on

    def probability(self, cls: np.ndarray, conf: np.ndarray, range_m: np.ndarray) -> np.ndarray:
        """P(true landmark) per box (module doc); a NaN range counts as RANGE_SCALE_M."""
        r = np.where(np.isfinite(range_m), range_m, RANGE_SCALE_M)
        X = _features(conf, r)
        return expit(np.einsum("ij,ij->i", X, self.weights[np.asarray(cls, int)]))

    def to_json(self, source_sha256: str) -> str:
        return json.dumps({"source_sha256": source_sha256, "model": "expit(a + b logit(conf) + c ln(range / 10 m))",
                           "classes": {c.label: {"abc": self.weights[int(c)].tolist(), "n_boxes": int(self.n_boxes[int(c)])}
                                       for c in LandmarkClass}}, indent=1) + "\n"

    @classmethod
    def from_json(cls, text: str, path: Path) -> tuple["ConfidenceCalibration", str]:
        try:
            spec = json.loads(text)
            rows = [spec["classes"][c.label] for c in LandmarkClass]
            w = np.array([r["abc"] for r in rows], dtype=float)
            n = np.array([r["n_boxes"] for r in rows], dtype=int)
            source = str(spec["source_sha256"])
        except (json.JSONDecodeError, KeyError, TypeError, ValueError) as err:
            raise MllaError(f"{path}: not a confidence calibration ({type(err).__name__}: {err})") from None
        if w.shape != (len(LandmarkClass), 3) or not np.all(np.isfinite(w)):
            raise MllaError(f"{path}: each class needs three finite weights 'abc'")
        return cls(w, n), source


def fit_calibration(cls: np.ndarray, conf: np.ndarray, range_m: np.ndarray, is_true: np.ndarray) -> ConfidenceCalibration:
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
    return ConfidenceCalibration(W, N)


def run_calibration(ds, cfg) -> ConfidenceCalibration | None:
    """The calibration ``cfg.mlla.confidence_calibration`` names for a run (a ``Dataset``):
    "auto": the one beside the YOLO weights when the run's detections are YOLO's (its
    config's ``detector.source``), a path: that file (for any weights), None: none."""
    choice = cfg.mlla.confidence_calibration
    if choice is None:
        return None
    if choice != "auto":
        path = Path(choice)
        if not path.is_file():
            raise MllaError(f"mlla.confidence_calibration: {path}: no such file")
        return ConfidenceCalibration.from_json(path.read_text(), path)[0]
    det = getattr(getattr(ds, "config", None), "detector", None)
    if det is None or det.source != "yolo":
        return None
    from mlla_graph.detect.yolo import WEIGHTS

    return load_calibration(Path(det.yolo_weights) if det.yolo_weights else WEIGHTS)


def calibration_path(weights: Path) -> Path:
    return Path(weights).with_suffix(".calibration.json")


def load_calibration(weights: Path) -> ConfidenceCalibration | None:
    """The calibration fitted for ``weights`` (module doc), or None."""
    path = calibration_path(weights)
    if not path.is_file():
        return None
    calib, source = ConfidenceCalibration.from_json(path.read_text(), path)
    return calib if source == sha256_of(weights) else None
