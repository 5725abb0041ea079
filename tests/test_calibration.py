"""Calibrated detector confidence (detect/calibration.py): the logistic fit recovers a known
model, a class without boxes keeps P = confidence, and the JSON file is tied to its weights."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.special import expit, logit

from mlla_graph import MllaError
from mlla_graph.detect.calibration import (
    ConfidenceCalibration,
    calibration_path,
    fit_calibration,
    load_calibration,
)
from mlla_graph.detect.yolo import sha256_of


def test_fit_recovers_a_known_model_and_keeps_an_empty_class_at_its_confidence():
    rng = np.random.default_rng(4)
    n = 6000
    cls = rng.choice([0, 2], n)  # no flat craters
    conf = rng.uniform(0.05, 0.95, n)
    rng_m = rng.uniform(3.0, 120.0, n)
    truth = np.array([[-1.0, 2.0, -1.5], [0.0, 1.0, 0.0], [0.5, 1.0, -0.5]])
    p = expit(truth[cls, 0] + truth[cls, 1] * logit(conf) + truth[cls, 2] * np.log(rng_m / 10.0))
    calib = fit_calibration(cls, conf, rng_m, rng.uniform(size=n) < p)
    np.testing.assert_allclose(calib.weights[[0, 2]], truth[[0, 2]], atol=0.25)
    np.testing.assert_array_equal(calib.weights[1], [0.0, 1.0, 0.0])
    assert calib.n_boxes.tolist() == [int((cls == 0).sum()), 0, int((cls == 2).sum())]
    q = calib.probability(np.array([1, 1, 0]), np.array([0.3, 0.8, 0.9]), np.array([50.0, np.nan, 5.0]))
    np.testing.assert_allclose(q[:2], [0.3, 0.8], rtol=1e-9)
    assert q[2] > 0.98  # a confident near rimmed crater


def test_calibration_file_belongs_to_its_weights(tmp_path):
    w = tmp_path / "model.pt"
    w.write_bytes(b"weights one")
    assert load_calibration(w) is None
    calib = ConfidenceCalibration(np.array([[0.1, 1.2, -0.3], [0.0, 1.0, 0.0], [-0.2, 0.9, 0.1]]), np.array([10, 0, 5]))
    calibration_path(w).write_text(calib.to_json(sha256_of(w)))
    back = load_calibration(w)
    np.testing.assert_array_equal(back.weights, calib.weights)
    assert back.n_boxes.tolist() == [10, 0, 5]
    w.write_bytes(b"weights two")
    assert load_calibration(w) is None
    calibration_path(w).write_text('{"source_sha256": "x", "classes": {}}')
    with pytest.raises(MllaError, match=r"model.calibration.json: not a confidence calibration"):
        load_calibration(w)


def test_the_run_names_its_calibration(tmp_path):
    """'auto': none for the semantic camera, the one beside the YOLO weights for YOLO runs
    (none when those weights have none); a path: that file, or a clear error; null: none."""
    from types import SimpleNamespace

    from mlla_graph.config import config_from_dict
    from mlla_graph.detect.calibration import run_calibration

    w = tmp_path / "model.pt"
    w.write_bytes(b"weights")
    calib = ConfidenceCalibration(np.array([[0.1, 1.2, -0.3], [0.0, 1.0, 0.0], [-0.2, 0.9, 0.1]]), np.array([10, 0, 5]))
    semantic = SimpleNamespace(config=config_from_dict({}, "test"))
    yolo = SimpleNamespace(config=config_from_dict({"detector": {"source": "yolo", "yolo_weights": str(w)}}, "test"))
    auto = config_from_dict({}, "test")
    assert run_calibration(semantic, auto) is None and run_calibration(yolo, auto) is None
    calibration_path(w).write_text(calib.to_json(sha256_of(w)))
    np.testing.assert_array_equal(run_calibration(yolo, auto).weights, calib.weights)
    assert run_calibration(semantic, auto) is None
    named = config_from_dict({"mlla": {"confidence_calibration": str(calibration_path(w))}}, "test")
    np.testing.assert_array_equal(run_calibration(semantic, named).weights, calib.weights)
    assert run_calibration(yolo, config_from_dict({"mlla": {"confidence_calibration": None}}, "test")) is None
    missing = config_from_dict({"mlla": {"confidence_calibration": str(tmp_path / "none.json")}}, "test")
    with pytest.raises(MllaError, match="mlla.confidence_calibration: .*none.json: no such file"):
        run_calibration(semantic, missing)
