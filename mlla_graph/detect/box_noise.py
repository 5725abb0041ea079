"""What a trained detector's boxes add to the measurement model of a detection
(``BoxNoise``), and its fits on the true boxes of held-out frames; a detector's calibration
(``detect.calibration``) carries it.

The measurement model of a detection (``mlla.measurement``: the stereo range and sigma,
the bearing cone, box edges of ``mlla.box_edge_sigma_px``) is the semantic camera's, whose
boxes are exact. A trained detector's box is not: its centre is off the landmark by a share
of the box, and the depth at its centre pixel lies beyond a crater's centre (the ray meets
the far inner wall). ``BoxNoise`` states, per class and in units of the box's size ``s``
(its width at the stereo range [m]), what the true boxes of validation frames show beyond
the stated model: the range's bias ``range_bias * s`` (the matcher subtracts it), an extra
range sigma ``range_sigma * s``, an extra sigma ``lateral * s`` on each axis across the ray
or, fitted per axis (``fit_box_noise(per_axis=True)``), ``lateral * s`` horizontally (along
the image's rows) and ``lateral_vertical * s`` vertically (along its columns: a crater seen
at a grazing angle is a wide, flat box whose centre slides along the rim far more than up
and down; R12's crater boxes scatter about seven times as much across as up and down), and
an extra relative sigma ``size_sigma_rel`` of the size; each is fitted by maximum
likelihood with the stated sigma of each box in quadrature, on the boxes inside the fit's
99.9 % chi-square gates widened by the map error's variance (``fit_box_noise``): a box is
left out only where the matcher would refuse it even from an exact position, its error
beyond what its model and the map error allow; every other box reaches the estimators,
and the model must describe it. (Gates of the model alone, refitted until the inliers
settled, kept the core of a heavy tail: 16-25 % of the crater boxes fell outside, mostly
craters the image shows only in part, whose box centre sits off the crater; they passed
the matcher's gates and updated with covariances too small, position NEES 14 on one
held-out seed.) A class with fewer than ``MIN_BOXES`` true
boxes takes the fit of its kind (the craters, rimmed and flat, share their geometry), else
of all classes together.

A weak box is a loose one: on R16's held-out boxes a rimmed crater's box at confidence
0.05-0.1 scatters in range 1.46 times what the fit of the boxes at 0.25 and above states,
one at 0.7 and above 0.74 times; a rock box's horizontal error 1.89 and 0.60 times. ``conf_scale`` states, per
confidence band (``CONF_EDGES``) and class, the factor of the extra range sigma and of the
extra lateral ones, fitted on the true boxes at every confidence (``fit_conf_scale``).

A box's error is not white: the same landmark seen a second later, from nearly the same
place, is boxed the same way, and its error repeats. An estimator that took each
sighting's error as independent would average it down over a landmark's sightings, which
the data do not. ``BoxNoise.shared_range`` and ``shared_lateral`` are, per class, the
correlation of a true box's whitened range error (and of its lateral errors, both axes
across the ray) with that of the same landmark's box one match interval later (``fit_shared``, on
pairs of true boxes inside the fit's gates, against the whole stated sigma, the box noise
in quadrature: the bearing cone of a box centre that sits off its landmark is no more
white than the box noise), clipped to [0, ``SHARE_MAX``]: a sighting keeps a tenth of its
variance as its own (a landmark's track error drifts as the view changes, and a sighting
without noise of its own would pin the landmark along that axis: with a share of 1 the
graph diverged by tens of metres on held-out seeds). The matcher states that share of each
detection's covariance apart (``LandmarkMeasurement.cov_shared_G_m2``); an estimator
that carries landmarks as variables puts it into the landmark's prior with the map error,
where it is shared by the sightings, and only the rest into each sighting's noise.

A box may show a part of its landmark: a crater at a grazing angle whose near wall or
floor the image does not show is boxed on its lit far wall alone, a box far smaller than
the crater and off its centre (on the labels' held-out boxes 15 % of the crater boxes are
over two size sigmas short of their crater, and their centre sits horizontally across the
ray 0.40-0.45 of the size they miss off the crater's centre, nearly always: the box covers
one side). ``BoxNoise.partial_share`` is, per class, the share of such boxes among the
true ones and ``partial_offset`` the root mean square of that offset over the missed size
(``fit_partial_view``); the matcher weighs a larger crater near a box as the box of a part
of it (``mlla.partial``), an alternative that can make a match ambiguous. A
rock is seen whole (share 0).

A ``BoxNoise`` travels in its calibration file as the entry "box_noise" (``to_spec``,
``from_spec``); one without ``lateral_vertical`` (the default fit, and every file before
2026-12-18) states one lateral sigma on both axes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.optimize import minimize
from scipy.stats import chi2

from mlla_graph import MllaError
from mlla_graph.types import LandmarkClass

MIN_BOXES = 10  # true boxes a class needs for its own BoxNoise fit
SHARE_MAX = 0.9  # the largest share of a detection's variance its landmark's sightings may have in common
_BOX_GATE = 0.999  # chi-square probability of the BoxNoise fit's inlier gates
_BOX_FIT_ROUNDS = 10
_BOX_FIELDS = ("range_bias", "range_sigma", "lateral", "size_sigma_rel")
_SHARED_FIELDS = ("shared_range", "shared_lateral")
_VERTICAL_FIELD = "lateral_vertical"
_PARTIAL_FIELDS = ("partial_share", "partial_offset")
CONF_EDGES = (0.05, 0.1, 0.15, 0.2, 0.25, 0.35, 0.5, 0.7, 1.0)  # the confidence bands of BoxNoise.conf_scale
CONF_SCALE_MIN, CONF_SCALE_MAX = 0.1, 10.0  # the factors' bounds
PARTIAL_SIGMAS = 2.0  # a true box is "in part" when its size falls this many size sigmas short of its landmark's


def conf_band(edges: np.ndarray | tuple[float, ...], conf: np.ndarray) -> np.ndarray:
    """The band of ``edges`` each confidence lies in (``BoxNoise.conf_scale``'s; beyond the
    edges the nearest band)."""
    return np.clip(np.searchsorted(edges, np.asarray(conf, float), side="right") - 1, 0, len(edges) - 2)


@dataclass(frozen=True)
class BoxNoise:
    """What a detector's boxes add to a detection's measurement model, per LandmarkClass
    value, in units of the box's size s [m] (module doc)."""

    range_bias: np.ndarray  # (classes,) the range's bias / s: the matcher subtracts range_bias * s
    range_sigma: np.ndarray  # (classes,) extra range sigma / s
    lateral: np.ndarray  # (classes,) extra sigma across the ray horizontally / s (on both axes: lateral_vertical None)
    size_sigma_rel: np.ndarray  # (classes,) extra relative sigma of the detected size
    n_boxes: np.ndarray  # (classes,) true boxes each class was fitted on, inliers (0: fewer than MIN_BOXES, its kind's fit)
    shared_range: np.ndarray | None = None  # (classes,) range error's correlation across a landmark's sightings; None: 0
    shared_lateral: np.ndarray | None = None  # (classes,) the same of the lateral errors; None: 0
    lateral_vertical: np.ndarray | None = None  # (classes,) extra sigma across the ray vertically / s; None: lateral
    partial_share: np.ndarray | None = None  # (classes,) P(a true box shows only part of its landmark); None: 0
    partial_offset: np.ndarray | None = None  # (classes,) such a box's horizontal offset sigma / the size it misses
    conf_edges: np.ndarray | None = None  # (bands + 1,) the confidence bands of conf_scale; None: one noise at any confidence
    conf_scale: np.ndarray | None = None  # (bands, classes, 2) the extra range / lateral sigmas' factor in each band

    def across(self, cls: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Per box of class values ``cls`` (n,): the extra sigmas / s across the ray,
        horizontally and vertically."""
        cls = np.asarray(cls, int)
        return self.lateral[cls], (self.lateral if self.lateral_vertical is None else self.lateral_vertical)[cls]

    def scale(self, cls: np.ndarray, conf: np.ndarray | None) -> tuple[np.ndarray | float, np.ndarray | float]:
        """Per box of class values ``cls`` and confidences ``conf`` (n,): the factors of its
        extra range and lateral sigmas (``conf_scale`` of its band, ``conf_band``; 1 without
        bands or confidences, or for a confidence that is not finite)."""
        if self.conf_edges is None or self.conf_scale is None or conf is None:
            return 1.0, 1.0
        conf = np.asarray(conf, float)
        k = np.where(np.isfinite(conf)[:, None], self.conf_scale[conf_band(self.conf_edges, conf), np.asarray(cls, int)], 1.0)
        return k[:, 0], k[:, 1]

    def terms(self, cls: np.ndarray, size_m: np.ndarray, conf: np.ndarray | None = None
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None, np.ndarray]:
        """Per box of class values ``cls``, sizes ``size_m`` and confidences ``conf`` (n,; None:
        no confidence bands): the range bias [m], the extra range sigma and the extra sigmas
        across the ray horizontally and vertically [m] (the vertical None where
        ``lateral_vertical`` is: the horizontal on both axes) and the extra relative size
        variance."""
        cls = np.asarray(cls, int)
        k_r, k_lat = self.scale(cls, conf)
        vertical = None if self.lateral_vertical is None else self.lateral_vertical[cls] * size_m * k_lat
        return (self.range_bias[cls] * size_m, self.range_sigma[cls] * size_m * k_r, self.lateral[cls] * size_m * k_lat,
                vertical, self.size_sigma_rel[cls] ** 2)

    def partial_view(self) -> tuple[np.ndarray, np.ndarray] | None:
        """(``partial_share``, ``partial_offset``) per class value, None where no class's
        boxes show their landmarks in part (``fit_partial_view``)."""
        if self.partial_share is None or self.partial_offset is None or not np.any(self.partial_share):
            return None
        return self.partial_share, self.partial_offset

    def share(self, cls: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        """Per box of class values ``cls`` (n,): the shares of its range and of its lateral
        variance that its landmark's sightings have in common; None where nothing is shared."""
        if self.shared_range is None or self.shared_lateral is None:
            return None
        if not (np.any(self.shared_range) or np.any(self.shared_lateral)):
            return None
        cls = np.asarray(cls, int)
        return self.shared_range[cls], self.shared_lateral[cls]

    def to_spec(self) -> dict:
        """The "box_noise" entry of a calibration file (``DetectorCalibration.to_json``)."""
        spec: dict = {"model": "range - range_bias s, sigmas in units of the box size s [m]; lateral: across the ray "
                               "(horizontally where lateral_vertical states the vertical, else on both axes); shared_*: "
                               "the share of a detection's range / lateral variance its landmark's sightings have in common",
                      "classes": {
            c.label: {**{f: float(getattr(self, f)[int(c)]) for f in _BOX_FIELDS}, "n_boxes": int(self.n_boxes[int(c)]),
                      **{f: float(getattr(self, f)[int(c)]) for f in (*_SHARED_FIELDS, _VERTICAL_FIELD, *_PARTIAL_FIELDS)
                         if getattr(self, f) is not None}}
            for c in LandmarkClass}}
        if self.conf_edges is not None and self.conf_scale is not None:
            spec["confidence_bands"] = {
                "model": "the extra range / lateral sigmas times a factor of the box's confidence band",
                "edges": self.conf_edges.tolist(),
                "classes": {c.label: {"range": self.conf_scale[:, int(c), 0].tolist(),
                                      "lateral": self.conf_scale[:, int(c), 1].tolist()} for c in LandmarkClass}}
        return spec

    @classmethod
    def from_spec(cls, spec: dict, path: Path) -> "BoxNoise":
        """From the "box_noise" entry of the calibration file ``path``: KeyError, TypeError or
        ValueError where the entry is malformed, MllaError where a value is out of its range."""
        rows = [spec["classes"][c.label] for c in LandmarkClass]

        def column(f: str) -> np.ndarray:
            return np.array([r[f] for r in rows], dtype=float)

        shared = {f: column(f) for f in _SHARED_FIELDS if f in rows[0]}
        if 0 < len(shared) < len(_SHARED_FIELDS):
            raise KeyError(f"{' and '.join(_SHARED_FIELDS)} go together")
        partial = {f: column(f) for f in _PARTIAL_FIELDS if f in rows[0]}
        if 0 < len(partial) < len(_PARTIAL_FIELDS):
            raise KeyError(f"{' and '.join(_PARTIAL_FIELDS)} go together")
        b = cls(**{f: column(f) for f in _BOX_FIELDS}, n_boxes=np.array([r["n_boxes"] for r in rows], dtype=int),
                lateral_vertical=column(_VERTICAL_FIELD) if _VERTICAL_FIELD in rows[0] else None, **shared, **partial,
                **_conf_bands(spec.get("confidence_bands")))
        if not all(np.all(np.isfinite(getattr(b, f))) for f in _BOX_FIELDS):
            raise MllaError(f"{path}: box_noise: each class needs finite {', '.join(_BOX_FIELDS)}")
        if b.lateral_vertical is not None and not np.all(np.isfinite(b.lateral_vertical)):
            raise MllaError(f"{path}: box_noise: each class needs a finite {_VERTICAL_FIELD}")
        if b.partial_share is not None and b.partial_offset is not None and not (
                np.all((b.partial_share >= 0) & (b.partial_share < 1))
                and np.all(np.isfinite(b.partial_offset) & (b.partial_offset >= 0))):
            raise MllaError(f"{path}: box_noise: each class needs a partial_share in [0, 1) and a finite partial_offset >= 0")
        if b.conf_edges is not None and b.conf_scale is not None and not (
                np.all(np.diff(b.conf_edges) > 0) and np.all(np.isfinite(b.conf_scale) & (b.conf_scale > 0))):
            raise MllaError(f"{path}: box_noise: confidence_bands need rising edges and positive finite factors")
        for f in _SHARED_FIELDS:
            v = getattr(b, f)
            if v is not None and not np.all((v >= 0) & (v <= SHARE_MAX)):
                raise MllaError(f"{path}: box_noise: '{f}' of each class must lie in [0, {SHARE_MAX:g}]")
        return b


def _conf_bands(spec: dict | None) -> dict[str, np.ndarray]:
    """``BoxNoise``'s confidence bands from a calibration file's "confidence_bands" (None: none)."""
    if spec is None:
        return {}
    edges = np.array(spec["edges"], dtype=float)
    rows = [[spec["classes"][c.label]["range"], spec["classes"][c.label]["lateral"]] for c in LandmarkClass]
    if edges.ndim != 1 or len(edges) < 2 or any(len(f) != len(edges) - 1 for row in rows for f in row):
        raise ValueError(f"confidence_bands: {len(edges)} edges need {len(edges) - 1} factors per class")
    return {"conf_edges": edges, "conf_scale": np.array(rows, dtype=float).transpose(2, 0, 1)}  # (bands, classes, 2)


def _sigma_fit(nll, n_params: int) -> np.ndarray:
    """Maximum-likelihood parameters of ``nll`` (Nelder-Mead from zero bias, 10 % sigma)."""
    x0 = np.array([0.0, math.log(0.1)] if n_params == 2 else [math.log(0.1)])
    return minimize(nll, x0, method="Nelder-Mead", options={"xatol": 1e-6, "fatol": 1e-9, "maxiter": 4000}).x


def _fit_box_class(s, range_err, sigma_r, lateral_h, lateral_v, sigma_lat, size_err, var_rel, *,
                   map_var_m2: float, per_axis: bool) -> tuple[tuple[float, ...], int]:
    """(range_bias, range_sigma, lateral, lateral_vertical, size_sigma_rel) of one class's true boxes (module
    doc), fitted on the boxes inside the 99.9 % chi-square gates of the fit and the map
    error's per-axis variance ``map_var_m2`` (refitted until the inliers settle: a true
    box of a nested crater the matcher refuses would otherwise set the sigmas); and the
    number of inliers."""
    g1, g2 = chi2.ppf(_BOX_GATE, 1), chi2.ppf(_BOX_GATE, 2)
    cols = (s, range_err, sigma_r, lateral_h, lateral_v, sigma_lat, size_err, var_rel)
    inlier = np.ones(len(s), dtype=bool)
    for _ in range(_BOX_FIT_ROUNDS):
        fit = _fit_box_terms(*(a[inlier] for a in cols), per_axis=per_axis)
        bias, k_r, k_h, k_v, k_size = fit
        z_r = (range_err - bias * s) ** 2 / (sigma_r**2 + (k_r * s) ** 2 + map_var_m2)
        z_lat = (lateral_h**2 / (sigma_lat**2 + (k_h * s) ** 2 + map_var_m2)
                 + lateral_v**2 / (sigma_lat**2 + (k_v * s) ** 2 + map_var_m2))
        z_size = size_err**2 / (var_rel + k_size**2)
        new = (z_r <= g1) & (z_lat <= g2) & (z_size <= g1)
        if np.array_equal(new, inlier) or new.sum() < MIN_BOXES:
            break
        inlier = new
    return fit, int(inlier.sum())


def _fit_box_terms(s, range_err, sigma_r, lateral_h, lateral_v, sigma_lat, size_err, var_rel, *,
                   per_axis: bool) -> tuple[float, float, float, float, float]:
    """Maximum-likelihood (range_bias, range_sigma, lateral, lateral_vertical, size_sigma_rel)
    of boxes; without ``per_axis`` one lateral sigma of both axes (returned twice)."""

    def nll_range(x):
        v = sigma_r**2 + (math.exp(x[1]) * s) ** 2
        return 0.5 * np.sum((range_err - x[0] * s) ** 2 / v + np.log(v))

    def nll_axis(x, e):  # one axis across the ray
        v = sigma_lat**2 + (math.exp(x[0]) * s) ** 2
        return 0.5 * np.sum(e**2 / v + np.log(v))

    def nll_size(x):
        v = var_rel + math.exp(2.0 * x[0])
        return 0.5 * np.sum(size_err**2 / v + np.log(v))

    bias, log_k = _sigma_fit(nll_range, 2)
    if per_axis:
        k_h, k_v = (math.exp(_sigma_fit(lambda x, e=e: nll_axis(x, e), 1)[0]) for e in (lateral_h, lateral_v))
    else:
        k_h = k_v = math.exp(_sigma_fit(lambda x: nll_axis(x, lateral_h) + nll_axis(x, lateral_v), 1)[0])
    return float(bias), math.exp(log_k), k_h, k_v, math.exp(_sigma_fit(nll_size, 1)[0])


def fit_box_noise(cls, size_m, range_err_m, sigma_range_m, lateral_m, sigma_lateral_m, size_err_rel, var_rel,
                  map_var_m2: float = 0.0, per_axis: bool = False) -> BoxNoise:
    """``BoxNoise`` of true boxes (module doc), each with its class value ``cls``, size
    ``size_m`` [m], range error ``range_err_m`` (along the ray, beyond the landmark point
    [m]) and its stated sigma, lateral errors ``lateral_m`` (n, 2) (across the ray,
    horizontally and vertically, ``measurement.across_axes`` [m]) and their stated per-axis
    sigma, and relative size error ``size_err_rel`` with its stated variance ``var_rel``;
    all (n,) but ``lateral_m``. ``map_var_m2``: the map error's variance per axis [m^2], which
    widens the fit's position gates (0: the model's own). ``per_axis``: a lateral sigma for
    each axis (``lateral_vertical``), else one for both (``lateral_vertical`` None)."""
    lateral = np.asarray(lateral_m, float).reshape(-1, 2)
    cols = [np.asarray(a, float) for a in (size_m, range_err_m, sigma_range_m, lateral[:, 0], lateral[:, 1],
                                           sigma_lateral_m, size_err_rel, var_rel)]
    cls = np.asarray(cls, int)
    ok = np.all(np.isfinite(np.column_stack(cols)), axis=1) & (cols[0] > 0)
    if ok.sum() < MIN_BOXES:
        raise MllaError(f"box noise: {int(ok.sum())} true boxes with finite geometry, at least {MIN_BOXES} needed")
    fits, n = [], np.zeros(len(LandmarkClass), dtype=int)
    for c in LandmarkClass:
        rows, own = _rows_for(c, cls, ok)
        fit, n_in = _fit_box_class(*(a[rows] for a in cols), map_var_m2=map_var_m2, per_axis=per_axis)
        n[int(c)] = n_in if own else 0
        fits.append(fit)
    bias, k_r, k_h, k_v, k_size = (np.array(v) for v in zip(*fits))
    return BoxNoise(range_bias=bias, range_sigma=k_r, lateral=k_h, size_sigma_rel=k_size, n_boxes=n,
                    lateral_vertical=k_v if per_axis else None)


def _rows_for(c: LandmarkClass, cls: np.ndarray, ok: np.ndarray) -> tuple[np.ndarray, bool]:
    """The rows a class is fitted on: its own usable ones (``ok``) when it has ``MIN_BOXES``,
    else those of its kind (crater or rock), else all; and whether they are its own."""
    own = ok & (cls == int(c))
    if own.sum() >= MIN_BOXES:
        return own, True
    kind = ok & np.isin(cls, [int(k) for k in LandmarkClass if k.is_crater == c.is_crater])
    return (kind if kind.sum() >= MIN_BOXES else ok), False


def fit_shared(cls, size_m, range_err_m, sigma_range_m, lateral_m, sigma_lateral_m,
               boxes: BoxNoise) -> tuple[np.ndarray, np.ndarray]:
    """``BoxNoise.shared_range`` and ``shared_lateral`` per class value (module doc) from n
    pairs of true boxes of one landmark in consecutive matched frames: class values ``cls``
    (n,) and per box of each pair (leading axis 2: the earlier, the later) its size
    ``size_m`` (2, n) [m], range error ``range_err_m`` (2, n) [m, along the ray, the bias
    not taken off] and its stated sigma (2, n), lateral errors ``lateral_m`` (2, n, 2) [m,
    across the ray horizontally and vertically, ``measurement.across_axes``: the two
    sightings' axes are nearly the same a match interval apart] and their stated per-axis
    sigma (2, n). Each error is whitened by its
    whole sigma (stated and box noise in quadrature); per class, on the pairs whose boxes
    both lie inside the 99.9 % gates, the correlation ``sum(z_a . z_b) / sqrt(sum |z_a|^2
    sum |z_b|^2)``, clipped to [0, SHARE_MAX]; a class with fewer than ``MIN_BOXES`` pairs
    takes its kind's, else all pairs'."""
    cls = np.asarray(cls, int)
    s = np.asarray(size_m, float).reshape(2, -1)
    z_r = (np.asarray(range_err_m, float).reshape(2, -1) - boxes.range_bias[cls] * s) / np.sqrt(
        np.asarray(sigma_range_m, float).reshape(2, -1) ** 2 + (boxes.range_sigma[cls] * s) ** 2)
    k_lat = np.stack(boxes.across(cls), axis=1)  # (n, 2)
    z_lat = np.asarray(lateral_m, float).reshape(2, -1, 2) / np.sqrt(
        np.asarray(sigma_lateral_m, float).reshape(2, -1, 1) ** 2 + (k_lat * s[:, :, None]) ** 2)
    with np.errstate(invalid="ignore"):
        inside = (z_r**2 <= chi2.ppf(_BOX_GATE, 1)) & (np.sum(z_lat**2, axis=2) <= chi2.ppf(_BOX_GATE, 2))
    ok = np.all(inside, axis=0)
    out = np.zeros((2, len(LandmarkClass)))
    for c in LandmarkClass:
        m = _rows_for(c, cls, ok)[0]
        if not m.any():
            continue
        for k, (a, b) in enumerate(((z_r[0, m, None], z_r[1, m, None]), (z_lat[0, m], z_lat[1, m]))):
            out[k, int(c)] = float(np.clip(np.sum(a * b) / math.sqrt(np.sum(a**2) * np.sum(b**2)), 0.0, SHARE_MAX))
    return out[0], out[1]


def fit_conf_scale(cls, conf, size_m, range_err_m, sigma_range_m, lateral_m, sigma_lateral_m, boxes: BoxNoise,
                   map_var_m2: float = 0.0, edges: tuple[float, ...] = CONF_EDGES) -> np.ndarray:
    """``BoxNoise.conf_scale`` (bands, classes, 2) on the confidence bands ``edges`` (module
    doc) from true boxes at any confidence, the arguments as ``fit_box_noise``'s with each
    box's confidence ``conf``: per band and class (its kind's or all boxes of the band where
    it has fewer than ``MIN_BOXES``; 1 where even those are fewer), the maximum-likelihood
    factors of ``boxes``' extra range sigma and of its lateral ones, on the band's boxes
    inside the 99.9 % gates of the scaled noise and the map error (refitted until they
    settle; a round that leaves fewer than ``MIN_BOXES`` inside keeps the factors it had)."""
    cls, conf, s = np.asarray(cls, int), np.asarray(conf, float), np.asarray(size_m, float)
    e_r = np.asarray(range_err_m, float) - boxes.range_bias[cls] * s
    lat = np.asarray(lateral_m, float).reshape(-1, 2)
    v_r = np.asarray(sigma_range_m, float) ** 2, (boxes.range_sigma[cls] * s) ** 2
    v_lat = (np.repeat(np.asarray(sigma_lateral_m, float)[:, None] ** 2, 2, axis=1),
             (np.stack(boxes.across(cls), axis=1) * s[:, None]) ** 2)
    ok = np.isfinite(e_r) & np.all(np.isfinite(lat), axis=1) & (s > 0)
    gates = chi2.ppf(_BOX_GATE, 1), chi2.ppf(_BOX_GATE, 2)

    def factor(e2, v0, v1, rows):  # the ML factor k of v0 + k^2 v1 on rows
        def nll(x):
            v = v0[rows] + math.exp(2.0 * x[0]) * v1[rows]
            return 0.5 * np.sum(e2[rows] / v + np.log(v))
        return float(np.clip(math.exp(_sigma_fit(nll, 1)[0]), CONF_SCALE_MIN, CONF_SCALE_MAX))

    out = np.ones((len(edges) - 1, len(LandmarkClass), 2))
    bands = conf_band(edges, conf)
    for band in range(len(edges) - 1):
        in_band = ok & (bands == band)
        for c in LandmarkClass:
            rows = _rows_for(c, cls, in_band)[0]
            if rows.sum() < MIN_BOXES:
                continue
            k = out[band, int(c)]
            for _ in range(_BOX_FIT_ROUNDS):
                z_r = e_r**2 / (v_r[0] + k[0] ** 2 * v_r[1] + map_var_m2)
                z_lat = np.sum(lat**2 / (v_lat[0] + k[1] ** 2 * v_lat[1] + map_var_m2), axis=1)
                inlier = rows & (z_r <= gates[0]) & (z_lat <= gates[1])
                if inlier.sum() < MIN_BOXES:  # too few left to fit: the factors as they stand
                    break
                new = (factor(e_r**2, v_r[0], v_r[1], inlier),
                       factor(lat**2, v_lat[0], v_lat[1], np.repeat(inlier[:, None], 2, axis=1)))
                if np.allclose(new, k, rtol=1e-4):
                    break
                k[:] = new
    return out


def fit_partial_view(cls, size_m, size_err_rel, lateral_h_m, boxes: BoxNoise) -> tuple[np.ndarray, np.ndarray]:
    """``BoxNoise.partial_share`` and ``partial_offset`` per class value (module doc) from
    true boxes: class values ``cls`` (n,), each box's size ``size_m`` [m], its size error
    ``size_err_rel = s_det / s_landmark - 1`` (n,) and its lateral error across the ray
    horizontally ``lateral_h_m`` (n,) [m]. Per crater class, a box is "in part" when its
    size error is below ``-PARTIAL_SIGMAS`` of the class's size sigma
    (``boxes.size_sigma_rel``): the share is
    theirs among the class's boxes, the offset the root mean square of their horizontal
    error over the size they miss, ``s_landmark - s_det``. A rock is seen whole (its
    share 0): on the labels' held-out boxes its size error's 5th percentile is -0.19 where
    the craters' is -0.63."""
    cls, s, e = np.asarray(cls, int), np.asarray(size_m, float), np.asarray(size_err_rel, float)
    lat = np.asarray(lateral_h_m, float)
    share, offset = np.zeros(len(LandmarkClass)), np.zeros(len(LandmarkClass))
    ok = np.isfinite(e) & np.isfinite(lat) & np.isfinite(s) & (e > -1.0)
    for c in LandmarkClass:
        m = ok & (cls == int(c))
        if not c.is_crater or m.sum() < MIN_BOXES:
            continue
        part = m & (e < -PARTIAL_SIGMAS * boxes.size_sigma_rel[int(c)])
        share[int(c)] = float(np.mean(part[m]))
        if part.any():
            # s_det / (1 + e) is the landmark's size: the box misses s_det (-e) / (1 + e) of it.
            miss = s[part] * -e[part] / (1.0 + e[part])
            offset[int(c)] = float(np.sqrt(np.mean((lat[part] / miss) ** 2)))
    return share, offset
