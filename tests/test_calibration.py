"""A detector's calibration (detect/calibration.py, detect/box_noise.py): the logistic fit recovers a known model,
a class without boxes keeps P = confidence, the box-noise fit recovers a known model
despite gross outliers and keeps the heavy tail the matcher takes, the share of it a
landmark's sightings have in common is recovered from pairs, and the JSON file is tied
to its weights."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
from scipy.special import expit, logit

from mlla_graph import MllaError
from mlla_graph.detect.calibration import DetectorCalibration, calibration_path, fit_calibration, load_calibration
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
    calib = DetectorCalibration(np.array([[0.1, 1.2, -0.3], [0.0, 1.0, 0.0], [-0.2, 0.9, 0.1]]), np.array([10, 0, 5]))
    calibration_path(w).write_text(calib.to_json(sha256_of(w)))
    back = load_calibration(w)
    np.testing.assert_array_equal(back.weights, calib.weights)
    assert back.n_boxes.tolist() == [10, 0, 5]
    assert load_calibration(w, 640) is None  # the detector's boxes change with its inference width
    calibration_path(w).write_text(replace(calib, imgsz=640).to_json(sha256_of(w)))
    assert load_calibration(w) is None and load_calibration(w, 640).imgsz == 640
    calibration_path(w).write_text(replace(calib, skip_sky=False).to_json(sha256_of(w)))
    assert load_calibration(w) is None and load_calibration(w, skip_sky=False) is not None  # the model's input differs
    spec = json.loads(calib.to_json(sha256_of(w)))
    del spec["imgsz"], spec["skip_sky"]  # a file from before the inference width: fitted at 640, on the whole frame
    calibration_path(w).write_text(json.dumps(spec))
    assert load_calibration(w, 640) is None and load_calibration(w, 640, skip_sky=False) is not None
    calibration_path(w).write_text(calib.to_json(sha256_of(w)).replace('"skip_sky": true', '"skip_sky": "yes"'))
    with pytest.raises(MllaError, match=r"model.calibration.json: not a detector calibration \(TypeError: skip_sky"):
        load_calibration(w)
    calibration_path(w).write_text(json.dumps(spec))
    w.write_bytes(b"weights two")
    assert load_calibration(w, 640, skip_sky=False) is None
    calibration_path(w).write_text('{"source_sha256": "x", "classes": {}}')
    with pytest.raises(MllaError, match=r"model.calibration.json: not a detector calibration"):
        load_calibration(w)


def test_the_run_names_its_calibration(tmp_path):
    """'auto': none for the semantic camera, the one beside the YOLO weights for YOLO runs
    (none when those weights have none); a path: that file, or a clear error; null: none."""
    from types import SimpleNamespace

    from mlla_graph.config import config_from_dict
    from mlla_graph.detect.calibration import run_calibration

    w = tmp_path / "model.pt"
    w.write_bytes(b"weights")
    calib = DetectorCalibration(np.array([[0.1, 1.2, -0.3], [0.0, 1.0, 0.0], [-0.2, 0.9, 0.1]]), np.array([10, 0, 5]))
    semantic = SimpleNamespace(config=config_from_dict({}, "test"))
    yolo = SimpleNamespace(config=config_from_dict({"detector": {"source": "yolo", "yolo_weights": str(w)}}, "test"))
    auto = config_from_dict({}, "test")
    assert run_calibration(semantic, auto) is None and run_calibration(yolo, auto) is None
    calibration_path(w).write_text(calib.to_json(sha256_of(w)))
    np.testing.assert_array_equal(run_calibration(yolo, auto).weights, calib.weights)
    assert run_calibration(semantic, auto) is None
    named = config_from_dict({"mlla": {"detector_calibration": str(calibration_path(w))}}, "test")
    np.testing.assert_array_equal(run_calibration(semantic, named).weights, calib.weights)
    assert run_calibration(yolo, config_from_dict({"mlla": {"detector_calibration": None}}, "test")) is None
    missing = config_from_dict({"mlla": {"detector_calibration": str(tmp_path / "none.json")}}, "test")
    with pytest.raises(MllaError, match="mlla.detector_calibration: .*none.json: no such file"):
        run_calibration(semantic, missing)


def _box_sample(rng, n, cls, bias, k_r, k_h, k_v, k_size):
    """True boxes whose errors follow BoxNoise (bias, k_r, k_h (across the ray horizontally),
    k_v (vertically), k_size per class value) on top of stated sigmas, 3 % of them gross
    outliers (a nested crater's box)."""
    s = rng.uniform(0.5, 6.0, n)
    sigma_r, sigma_lat, var_rel = rng.uniform(0.02, 0.5, n), rng.uniform(0.01, 0.1, n), rng.uniform(0.005, 0.02, n)
    range_err = bias[cls] * s + rng.normal(size=n) * np.hypot(sigma_r, k_r[cls] * s)
    lateral = np.column_stack([rng.normal(size=n) * np.hypot(sigma_lat, k[cls] * s) for k in (k_h, k_v)])
    size_err = rng.normal(size=n) * np.sqrt(var_rel + k_size[cls] ** 2)
    gross = rng.uniform(size=n) < 0.03
    range_err[gross] += rng.choice([-1.0, 1.0], gross.sum()) * 3.0 * s[gross]
    return s, range_err, sigma_r, lateral, sigma_lat, size_err, var_rel


def test_box_noise_fit_recovers_a_known_model_despite_gross_outliers():
    """Per class the range bias and sigma, the lateral sigma (one for both axes, or per
    axis: a crater's box slides along its rim, 0.2 s across, 0.03 s up and down; a rock's
    the same both ways) and the size sigma."""
    from mlla_graph.detect.box_noise import MIN_BOXES, fit_box_noise

    rng = np.random.default_rng(12)
    n = 3000
    cls = rng.choice([0, 2], n, p=[0.6, 0.4])
    cls[:5] = 1  # too few flat craters
    bias, k_r = np.array([0.27, 0.0, -0.4]), np.array([0.08, 0.0, 0.1])
    k_h, k_v, k_size = np.array([0.2, 0.0, 0.05]), np.array([0.03, 0.0, 0.05]), np.array([0.15, 0.0, 0.2])
    sample = _box_sample(rng, n, cls, bias, k_r, k_h, k_v, k_size)
    one = fit_box_noise(cls, *sample)  # one lateral sigma for both axes: their mean square
    assert one.lateral_vertical is None
    np.testing.assert_allclose(one.lateral[[0, 2]], np.sqrt(0.5 * (k_h**2 + k_v**2))[[0, 2]], rtol=0.12)
    boxes = fit_box_noise(cls, *sample, per_axis=True)
    np.testing.assert_allclose([boxes.range_bias, boxes.range_sigma, boxes.size_sigma_rel],  # the inliers differ a little
                               [one.range_bias, one.range_sigma, one.size_sigma_rel], rtol=0.02)
    for c in (0, 2):
        np.testing.assert_allclose([boxes.range_bias[c], boxes.range_sigma[c], boxes.lateral[c], boxes.lateral_vertical[c],
                                    boxes.size_sigma_rel[c]], [bias[c], k_r[c], k_h[c], k_v[c], k_size[c]], rtol=0.12,
                                   atol=0.01)
    np.testing.assert_array_equal(boxes.across(np.array([0, 2])), [boxes.lateral[[0, 2]], boxes.lateral_vertical[[0, 2]]])
    assert boxes.n_boxes[1] == 0 and 5 < MIN_BOXES
    np.testing.assert_allclose(boxes.range_bias[1], boxes.range_bias[0], rtol=0.05)  # too few flat: the craters' fit
    assert boxes.n_boxes[0] < int((cls == 0).sum())  # the gross ones left out
    with pytest.raises(MllaError, match="box noise: 3 true boxes"):
        fit_box_noise(*(a[:3] for a in (cls, *_box_sample(rng, n, cls, bias, k_r, k_h, k_v, k_size))))


def test_box_noise_gates_widened_by_the_map_error_keep_the_heavy_tail():
    """A fifth of the boxes sit off their landmark by six times the others' lateral sigma
    (a crater the image shows in part). Gates of the model alone keep the core (0.05 s) and
    leave the tail out, though the matcher would take those boxes: its gate holds the map
    error too. Gates widened by the map error's variance keep them, and the lateral sigma
    is the whole sample's (0.143 s rms)."""
    from mlla_graph.detect.box_noise import fit_box_noise

    rng = np.random.default_rng(13)
    n = 2000
    s = rng.uniform(0.5, 3.0, n)
    sigma_r, sigma_lat, var_rel = rng.uniform(0.02, 0.2, n), rng.uniform(0.01, 0.05, n), np.full(n, 0.01)
    k_lat = np.where(rng.uniform(size=n) < 0.2, 0.3, 0.05)
    range_err = 0.25 * s + rng.normal(size=n) * np.hypot(sigma_r, 0.1 * s)
    lateral = (rng.normal(size=(2, n)) * np.hypot(sigma_lat, k_lat * s)).T  # horizontal, vertical
    size_err = rng.normal(size=n) * np.sqrt(var_rel + 0.1**2)
    args = (np.zeros(n, int), s, range_err, sigma_r, lateral, sigma_lat, size_err, var_rel)
    core, whole = fit_box_noise(*args), fit_box_noise(*args, map_var_m2=0.25)
    assert max(core.across(np.array([0]))) < 0.06 and core.n_boxes[0] < 0.9 * n
    np.testing.assert_allclose(whole.across(np.array([0])), np.sqrt(np.mean(k_lat**2)), atol=0.01)
    assert whole.n_boxes[0] > 0.99 * n
    np.testing.assert_allclose([whole.range_bias[0], whole.range_sigma[0]], [0.25, 0.1], atol=0.01)


def test_box_noise_travels_in_the_calibration_file(tmp_path):
    from mlla_graph.detect.box_noise import BoxNoise

    w = tmp_path / "model.pt"
    w.write_bytes(b"weights")
    weights = np.array([[0.1, 1.2, -0.3], [0.0, 1.0, 0.0], [-0.2, 0.9, 0.1]])
    boxes = BoxNoise(range_bias=np.array([0.27, 0.28, -0.4]), range_sigma=np.array([0.08, 0.05, 0.4]),
                     lateral=np.array([0.08, 0.06, 0.05]), size_sigma_rel=np.array([0.1, 0.15, 0.2]),
                     n_boxes=np.array([41, 56, 88]), lateral_vertical=np.array([0.02, 0.01, 0.05]))
    calibration_path(w).write_text(DetectorCalibration(weights, np.array([10, 0, 5]), boxes).to_json(sha256_of(w)))
    back = load_calibration(w).boxes
    for f in ("range_bias", "range_sigma", "lateral", "lateral_vertical", "size_sigma_rel", "n_boxes"):
        np.testing.assert_array_equal(getattr(back, f), getattr(boxes, f))
    one_sigma = DetectorCalibration(weights, np.array([10, 0, 5]), replace(boxes, lateral_vertical=None))
    calibration_path(w).write_text(one_sigma.to_json(sha256_of(w)))  # one lateral sigma (the default fit)
    back = load_calibration(w).boxes
    assert back.lateral_vertical is None and back.terms(np.array([1]), np.array([2.0]))[3] is None
    np.testing.assert_array_equal(back.across(np.array([2, 0])), [[0.05, 0.08], [0.05, 0.08]])  # one sigma, both axes
    calibration_path(w).write_text(DetectorCalibration(weights, np.array([10, 0, 5])).to_json(sha256_of(w)))
    assert load_calibration(w).boxes is None  # a file fitted before box noise: boxes taken for exact
    text = DetectorCalibration(weights, np.array([10, 0, 5]), boxes).to_json(sha256_of(w))
    calibration_path(w).write_text(text.replace('"lateral_vertical": 0.01', '"lateral_vertical": Infinity', 1))
    with pytest.raises(MllaError, match="model.calibration.json: box_noise: each class needs a finite lateral_vertical"):
        load_calibration(w)
    calibration_path(w).write_text(text.replace('"lateral": 0.08', '"lateral": NaN', 1))
    with pytest.raises(MllaError, match="model.calibration.json: box_noise: each class needs finite"):
        load_calibration(w)
    calibration_path(w).write_text(text.replace('"range_sigma"', '"range_sd"', 1))
    with pytest.raises(MllaError, match="model.calibration.json: not a detector calibration"):
        load_calibration(w)


def test_shared_box_noise_fit_recovers_the_common_share():
    """Pairs of one landmark's boxes whose whitened range and lateral errors are correlated
    by a known share (rho_range, rho_lateral per class), 2 % gross ones: ``fit_shared``
    gives each class's shares; a class with too few pairs takes its kind's (the craters')."""
    from mlla_graph.detect.box_noise import MIN_BOXES, SHARE_MAX, BoxNoise, fit_shared

    rng = np.random.default_rng(21)
    n = 4000
    cls = rng.choice([0, 2], n, p=[0.5, 0.5])
    cls[:4] = 1
    rho_r, rho_lat = np.array([0.8, 0.0, 0.1]), np.array([0.7, 0.0, 0.75])
    boxes = BoxNoise(range_bias=np.array([0.25, 0.25, -0.4]), range_sigma=np.array([0.1, 0.1, 0.08]),
                     lateral=np.array([0.2, 0.2, 0.05]), size_sigma_rel=np.full(3, 0.1), n_boxes=np.full(3, 100),
                     lateral_vertical=np.array([0.03, 0.03, 0.05]))
    s = np.tile(rng.uniform(0.5, 6.0, n), (2, 1)) * rng.uniform(0.95, 1.05, (2, n))
    sigma_r, sigma_lat = rng.uniform(0.02, 0.3, (2, n)), rng.uniform(0.01, 0.1, (2, n))
    total_r = np.sqrt(sigma_r**2 + (boxes.range_sigma[cls] * s) ** 2)
    total_lat = np.sqrt(sigma_lat[:, :, None] ** 2 + (np.stack(boxes.across(cls), axis=1) * s[:, :, None]) ** 2)

    def correlated(rho, shape):  # two unit-variance draws per pair, correlated by rho
        common = rng.normal(size=shape)
        r = np.sqrt(rho).reshape((n,) + (1,) * (len(shape) - 1))
        return np.array([r * common + np.sqrt(1 - r**2) * rng.normal(size=shape) for _ in range(2)])
    range_err = boxes.range_bias[cls] * s + correlated(rho_r[cls], (n,)) * total_r
    lateral = correlated(rho_lat[cls], (n, 2)) * total_lat  # horizontal, vertical
    gross = rng.uniform(size=n) < 0.02
    range_err[1, gross] += 4.0 * s[1, gross]
    shared_r, shared_lat = fit_shared(cls, s, range_err, sigma_r, lateral, sigma_lat, boxes)
    np.testing.assert_allclose(shared_r[[0, 2]], rho_r[[0, 2]], atol=0.05)
    np.testing.assert_allclose(shared_lat[[0, 2]], rho_lat[[0, 2]], atol=0.05)
    assert (cls == 1).sum() < MIN_BOXES and abs(shared_r[1] - shared_r[0]) < 0.01  # too few flat pairs: the craters'
    turned = lateral.copy()
    turned[1] = lateral[1][:, [1, 0]] * [1.0, -1.0]  # the later box's lateral error a quarter turn about the ray
    assert np.all(fit_shared(cls, s, range_err, sigma_r, turned, sigma_lat, boxes)[1][[0, 2]] < 0.05)
    same = fit_shared(cls, s[[0, 0]], range_err[[0, 0]], sigma_r[[0, 0]], lateral[[0, 0]], sigma_lat[[0, 0]], boxes)
    np.testing.assert_array_equal(same, np.full((2, 3), SHARE_MAX))  # a repeated error: capped, a sighting keeps its own


def _box_noise_file(tmp_path, **fields):
    """Weights ``model.pt`` and their calibration file with a BoxNoise of ``fields`` beside
    a plain one: (weights path, confidence weights, the BoxNoise, the file's text)."""
    from mlla_graph.detect.box_noise import BoxNoise

    w = tmp_path / "model.pt"
    w.write_bytes(b"weights")
    weights = np.tile([0.0, 1.0, 0.0], (3, 1))
    boxes = BoxNoise(range_bias=np.zeros(3), range_sigma=np.full(3, 0.1), lateral=np.full(3, 0.05),
                     size_sigma_rel=np.full(3, 0.1), n_boxes=np.full(3, 20), **fields)
    text = DetectorCalibration(weights, np.zeros(3, int), boxes).to_json(sha256_of(w))
    calibration_path(w).write_text(text)
    return w, weights, boxes, text


def test_shared_box_noise_travels_in_the_calibration_file(tmp_path):
    w, weights, boxes, text = _box_noise_file(tmp_path, shared_range=np.array([0.8, 0.7, 0.1]),
                                              shared_lateral=np.array([0.6, 0.5, 0.75]))
    back = load_calibration(w).boxes
    np.testing.assert_array_equal(back.shared_range, boxes.shared_range)
    np.testing.assert_array_equal(back.shared_lateral, boxes.shared_lateral)
    share_r, share_lat = back.share(np.array([2, 0]))
    np.testing.assert_array_equal(share_r, [0.1, 0.8])
    np.testing.assert_array_equal(share_lat, [0.75, 0.6])
    without = DetectorCalibration(weights, np.zeros(3, int), replace(boxes, shared_range=None, shared_lateral=None))
    calibration_path(w).write_text(without.to_json(sha256_of(w)))
    assert load_calibration(w).boxes.shared_range is None and load_calibration(w).boxes.share(np.array([0])) is None
    half = json.loads(text)
    for row in half["box_noise"]["classes"].values():
        del row["shared_lateral"]
    calibration_path(w).write_text(json.dumps(half))
    with pytest.raises(MllaError, match="model.calibration.json: not a detector calibration .*go together"):
        load_calibration(w)
    for bad in ("1.5", "1.0", "-0.1"):  # a share of 1 would leave a sighting no noise of its own
        calibration_path(w).write_text(text.replace('"shared_range": 0.7', f'"shared_range": {bad}', 1))
        with pytest.raises(MllaError, match=r"model.calibration.json: box_noise: 'shared_range' of each class must lie in \[0, 0.9\]"):
            load_calibration(w)


def test_class_confusion_is_fitted_and_round_trips(tmp_path):
    """P(detected class | landmark class) from boxes that name a landmark, add-one
    smoothed (a class without boxes is uniform); stated in the JSON and read back; a row
    that is no distribution is a one-line error."""
    from mlla_graph.detect.calibration import fit_class_confusion

    lm = np.array([0] * 8 + [1] * 4)
    det = np.array([0] * 6 + [1] * 2 + [0] * 2 + [1] * 2)
    P = fit_class_confusion(lm, det)
    np.testing.assert_allclose(P, [[7 / 11, 3 / 11, 1 / 11], [3 / 7, 3 / 7, 1 / 7], [1 / 3, 1 / 3, 1 / 3]])
    w = tmp_path / "model.pt"
    w.write_bytes(b"weights")
    calib = DetectorCalibration(np.tile([0.0, 1.0, 0.0], (3, 1)), np.zeros(3, int), class_confusion=P)
    calibration_path(w).write_text(calib.to_json(sha256_of(w)))
    np.testing.assert_allclose(load_calibration(w).class_confusion, P, rtol=1e-12)
    calibration_path(w).write_text(replace(calib, class_confusion=None).to_json(sha256_of(w)))
    assert load_calibration(w).class_confusion is None  # a file from before it: no confusion
    spec = json.loads(calib.to_json(sha256_of(w)))
    spec["class_confusion"]["rows"]["rock"]["rock"] = 0.9
    calibration_path(w).write_text(json.dumps(spec))
    with pytest.raises(MllaError, match="model.calibration.json: class_confusion: each row needs probabilities"):
        load_calibration(w)


def test_the_labels_have_a_calibration_of_their_own(tmp_path):
    """``detector.source: labels`` takes ``LABELS_CALIBRATION`` under 'auto', stamped
    ``LABELS_SOURCE``: a file stamped for weights is an error naming it; the shipped one holds box
    noise for every class, and the labels' true share near 1."""
    from types import SimpleNamespace

    from mlla_graph.config import config_from_dict
    from mlla_graph.detect.calibration import LABELS_CALIBRATION, LABELS_SOURCE, load_labels_calibration, run_calibration

    path = tmp_path / "labels.calibration.json"
    assert load_labels_calibration(path) is None
    calib = DetectorCalibration(np.array([[3.0, 0.0, 0.0], [3.0, 0.0, 0.0], [4.0, 0.0, 0.0]]), np.array([10, 4, 5]))
    path.write_text(calib.to_json("0" * 64))
    with pytest.raises(MllaError, match=r"labels.calibration.json: a calibration of weights 000000000000\.\.\., not of the labels"):
        load_labels_calibration(path)
    path.write_text(calib.to_json(LABELS_SOURCE))
    np.testing.assert_array_equal(load_labels_calibration(path).weights, calib.weights)
    labels = SimpleNamespace(config=config_from_dict({"detector": {"source": "labels"}}, "test"))
    shipped = run_calibration(labels, config_from_dict({}, "test"))
    assert shipped is not None and LABELS_CALIBRATION.is_file() and shipped.boxes is not None
    assert np.all(shipped.n_boxes > 1000) and np.all(shipped.boxes.n_boxes > 100)
    p = shipped.probability(np.array([0, 1, 2]), np.full(3, 0.99), np.array([10.0, 10.0, 10.0]))
    assert np.all(p > 0.8)


def test_partial_view_fit_recovers_the_share_and_the_offset():
    """A quarter of the rimmed craters' boxes show a part of the crater (their size 0.2-0.8
    of it), their centre off it horizontally by 0.45 of the size they miss; the fit finds
    the share of the rimmed craters' boxes beyond two size sigmas short (every part and 2.3 % of
    the whole views: 0.25 + 0.75 x 0.023 = 0.267) and the offset; rocks are seen whole."""
    from mlla_graph.detect.box_noise import BoxNoise, fit_partial_view

    rng = np.random.default_rng(5)
    n = 4000
    cls = rng.choice([0, 2], n)
    s_true = rng.uniform(2.0, 8.0, n)
    e = rng.normal(size=n) * 0.05  # the whole views: 5 % size sigma
    part = (cls == 0) & (rng.uniform(size=n) < 0.25)
    e[part] = rng.uniform(-0.8, -0.2, part.sum())
    s_det = s_true * (1.0 + e)
    lateral = rng.normal(size=n) * 0.05 * s_det
    lateral[part] = rng.choice([-1.0, 1.0], part.sum()) * 0.45 * (s_true - s_det)[part]
    e[cls == 2] = rng.uniform(-0.8, -0.2, (cls == 2).sum())  # rocks: never taken for parts
    boxes = BoxNoise(range_bias=np.zeros(3), range_sigma=np.zeros(3), lateral=np.full(3, 0.05),
                     size_sigma_rel=np.full(3, 0.05), n_boxes=np.full(3, 100))
    share, offset = fit_partial_view(cls, s_det, e, lateral, boxes)
    print(f"\nshare {share[0]:.4f}, offset {offset[0]:.4f}")
    assert share[0] == pytest.approx(0.267, abs=0.015)
    assert offset[0] == pytest.approx(0.45, rel=0.02)
    assert share[1] == offset[1] == 0.0  # no flat craters
    assert share[2] == offset[2] == 0.0


def test_partial_view_travels_in_the_calibration_file(tmp_path):
    w, weights, boxes, text = _box_noise_file(tmp_path, partial_share=np.array([0.15, 0.14, 0.0]),
                                              partial_offset=np.array([0.41, 0.4, 0.0]))
    share, offset = load_calibration(w).boxes.partial_view()
    np.testing.assert_array_equal(share, boxes.partial_share)
    np.testing.assert_array_equal(offset, boxes.partial_offset)
    none = replace(boxes, partial_share=np.zeros(3))
    assert none.partial_view() is None and replace(boxes, partial_share=None, partial_offset=None).partial_view() is None
    calibration_path(w).write_text(DetectorCalibration(weights, np.zeros(3, int), replace(
        boxes, partial_share=None, partial_offset=None)).to_json(sha256_of(w)))
    assert load_calibration(w).boxes.partial_share is None  # a file without: whole views only
    half = json.loads(text)
    for row in half["box_noise"]["classes"].values():
        del row["partial_offset"]
    calibration_path(w).write_text(json.dumps(half))
    with pytest.raises(MllaError, match="model.calibration.json: not a detector calibration .*go together"):
        load_calibration(w)
    for a, b in (('"partial_share": 0.15', '"partial_share": 1.0'), ('"partial_offset": 0.41', '"partial_offset": -0.1')):
        calibration_path(w).write_text(text.replace(a, b, 1))
        with pytest.raises(MllaError, match=r"model.calibration.json: box_noise: each class needs a partial_share in \[0, 1\)"):
            load_calibration(w)


def test_confidence_band_factors_are_recovered():
    """True boxes whose extra range and lateral sigmas are a known factor of the class's
    BoxNoise in each confidence band (3 at the weakest, 0.5 at the strongest), 1 % gross ones:
    ``fit_conf_scale`` gives each band's factors; a class with too few boxes in a band takes
    its kind's (the craters'), a band whose boxes all fall outside the gates stays at 1."""
    from mlla_graph.detect.box_noise import CONF_EDGES, MIN_BOXES, BoxNoise, fit_conf_scale

    rng = np.random.default_rng(5)
    n = 30000
    boxes = BoxNoise(range_bias=np.array([0.3, 0.3, -0.2]), range_sigma=np.array([0.15, 0.12, 0.1]),
                     lateral=np.array([0.2, 0.18, 0.05]), size_sigma_rel=np.full(3, 0.1), n_boxes=np.full(3, 100),
                     lateral_vertical=np.array([0.03, 0.03, 0.05]))
    edges = np.array(CONF_EDGES)
    k_r = np.array([3.0, 2.5, 2.0, 1.5, 1.0, 1.0, 0.8, 0.5])
    k_lat = np.array([1.5, 1.4, 1.3, 1.1, 1.0, 1.0, 0.9, 0.6])
    cls = rng.choice([0, 2], n)
    cls[:5] = 1
    conf = rng.uniform(0.05, 0.7, n)
    band = np.searchsorted(edges, conf, side="right") - 1
    s, sigma_r, sigma_lat = rng.uniform(0.5, 6.0, n), rng.uniform(0.02, 0.3, n), rng.uniform(0.01, 0.1, n)
    extra_r = boxes.range_sigma[cls] * s * k_r[band]
    extra_lat = np.stack(boxes.across(cls), axis=1) * s[:, None] * k_lat[band][:, None]
    range_err = boxes.range_bias[cls] * s + rng.normal(size=n) * np.hypot(sigma_r, extra_r)
    lateral = rng.normal(size=(n, 2)) * np.sqrt(sigma_lat[:, None] ** 2 + extra_lat**2)
    gross = rng.uniform(size=n) < 0.01
    range_err[gross] += 30.0 * s[gross]
    conf[-50:], cls[-50:], range_err[-50:] = 0.8, 0, 50.0 * s[-50:]  # the last band: gross boxes alone
    got = fit_conf_scale(cls, conf, s, range_err, sigma_r, lateral, sigma_lat, boxes)
    assert got.shape == (len(edges) - 1, 3, 2)
    for c in (0, 2):
        np.testing.assert_allclose(got[:7, c, 0], k_r[:7], rtol=0.08)
        np.testing.assert_allclose(got[:7, c, 1], k_lat[:7], rtol=0.08)
    assert np.all(np.bincount(band[cls == 1], minlength=8) < MIN_BOXES)
    np.testing.assert_allclose(got[:7, 1], got[:7, 0], rtol=0.1)  # too few flat boxes: the craters' factors
    np.testing.assert_array_equal(got[7], np.ones((3, 2)))  # none inside the gates: 1


def test_confidence_bands_travel_and_scale_a_boxs_noise(tmp_path):
    """A calibration with confidence bands: each box's extra range and lateral sigmas (both
    axes) are its band's factors of the class's, the bias and the size sigma are not, a
    confidence beyond the bands takes the nearest band's, without a (finite) confidence none;
    the bands survive the file, and a file whose bands are malformed (falling edges, a factor
    short, a single edge) is a one-line error."""
    edges, scale = np.array([0.1, 0.25, 1.0]), np.array([[[2.0, 1.5]] * 3, [[0.5, 0.8]] * 3])
    w, _, boxes, text = _box_noise_file(tmp_path, lateral_vertical=np.full(3, 0.02), conf_edges=edges, conf_scale=scale)
    back = load_calibration(w).boxes
    np.testing.assert_array_equal(back.conf_edges, edges)
    np.testing.assert_array_equal(back.conf_scale, scale)
    cls, size = np.array([0, 2, 1, 0]), np.full(4, 2.0)
    bias, sig_r, sig_h, sig_v, var_size = back.terms(cls, size, np.array([0.15, 0.9, 0.01, 1.0]))
    np.testing.assert_allclose(sig_r, [0.4, 0.1, 0.4, 0.1])
    np.testing.assert_allclose(sig_h, [0.15, 0.08, 0.15, 0.08])
    np.testing.assert_allclose(sig_v, [0.06, 0.032, 0.06, 0.032])
    np.testing.assert_allclose(bias, 0.0)
    np.testing.assert_allclose(var_size, 0.01)
    np.testing.assert_allclose(back.terms(cls, size)[1], 0.2)  # no confidence: the class's noise
    np.testing.assert_allclose(back.scale(np.array([0, 0]), np.array([np.nan, 0.15]))[0], [1.0, 2.0])  # NaN: 1
    for key, value in (("edges", [0.3, 0.25, 1.0]), ("classes", {"crater_rimmed": {"range": [2.0], "lateral": [1.5, 0.8]}}),
                       ("edges", [0.5])):
        spec = json.loads(text)
        bands = spec["box_noise"]["confidence_bands"]
        bands[key] = {**bands[key], **value} if isinstance(value, dict) else value  # falling edges; one factor short; no band
        if key == "edges" and len(value) == 1:
            bands["classes"] = {c: {"range": [], "lateral": []} for c in bands["classes"]}
        calibration_path(w).write_text(json.dumps(spec))
        with pytest.raises(MllaError, match="model.calibration.json: .*confidence_bands"):
            load_calibration(w)


def test_a_weak_box_states_more_noise():
    """``measurement.detection_observations``: two boxes alike but for their confidence; with
    confidence bands the weaker states the larger range and lateral sigmas."""
    from mlla_graph.config import Config
    from mlla_graph.data.dataset import calibration_from_config
    from mlla_graph.detect.box_noise import BoxNoise
    from mlla_graph.mlla.measurement import detection_observations
    from mlla_graph.types import Detection, Frame, LandmarkClass

    camera, stereo = calibration_from_config(Config())[:2]
    boxes = BoxNoise(range_bias=np.zeros(3), range_sigma=np.full(3, 0.1), lateral=np.full(3, 0.1),
                     size_sigma_rel=np.full(3, 0.1), n_boxes=np.full(3, 20), conf_edges=np.array([0.0, 0.5, 1.0]),
                     conf_scale=np.array([[[3.0, 2.0]] * 3, [[1.0, 1.0]] * 3]))
    det = tuple(Detection(cls=LandmarkClass.CRATER_RIMMED, bbox_px=(300.0, 250.0, 340.0, 262.0), confidence=c, range_m=20.0,
                          size_m=2.0, partial=False) for c in (0.3, 0.9))
    obs = detection_observations(Frame(t_s=0.0, detections=det).columns, camera, stereo, boxes)[0]
    assert obs.sigma_range_m[0] > 1.5 * obs.sigma_range_m[1] and obs.sigma_lateral_m[0] > 1.5 * obs.sigma_lateral_m[1]
    plain = detection_observations(Frame(t_s=0.0, detections=det).columns, camera, stereo,
                                   replace(boxes, conf_edges=None, conf_scale=None))[0]
    np.testing.assert_allclose(plain.sigma_range_m, obs.sigma_range_m[1])
