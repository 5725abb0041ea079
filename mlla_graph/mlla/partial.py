"""Partial views (step 4 of ``matcher``, beyond the paper): a box may show a part of its
crater. A crater at a grazing angle whose near wall and floor the image does not show is
boxed on what it does show, a box smaller than the crater and off its centre across the
ray (``detect.box_noise.BoxNoise.partial_share``, ``partial_offset``). Each near crater
larger than a box is then an alternative of the box's match, as the box of a part of it;
like a confused class (``assignment.class_alternatives``) it can make a match ambiguous,
never be one.

The hypothesis, for a box of size s_det and class k and a candidate of apparent size
s_map > s_det: the box's centre is off the candidate's horizontally across the ray (the
axis h, ``measurement.across_axes``) with the sigma kappa_k (s_map - s_det) on top of the
detection's covariance S, its size is uniform on (0, s_map], and the hypothesis has the
prior weight pi_k (a whole view 1 - pi_k). With L the factor of S, ``w = L^-1 r`` and
``g = L^-1 h``, the rank-one update gives ``d2 = |w|^2 - a (w . g)^2 / (1 + a |g|^2)`` and
``ln det`` grows by ``ln(1 + a |g|^2)``, ``a = (kappa (s_map - s_det))^2``; against a whole
view's 4D Gaussian (its size variance given the position ``sigma_size^2``) weighted 1 - pi,
its cost on the scale of the 4D distances is

    d2 + ln(1 + a |g|^2) - ln sigma_size^2 - ln 2 pi + 2 ln s_map - 2 ln(pi / (1 - pi)),

plus the confused class's ``-2 ln q`` where the candidate is of another class.
"""

from __future__ import annotations

import math

import numpy as np

from mlla_graph.mlla.assignment import PartialViews, whitened


class PartialViewModel:
    """The partial views of one matcher's map (module doc)."""

    def __init__(self, share: np.ndarray, offset: np.ndarray, pos: np.ndarray, alt_d2: float):
        """``share`` pi and ``offset`` kappa per class value (``BoxNoise.partial_view``), the
        map's positions ``pos`` (m, 3) and the 3D distance ``alt_d2`` beyond which a candidate
        is no alternative (the matcher's)."""
        self.share, self.offset, self._pos, self._alt_d2 = share, offset, pos, alt_d2
        with np.errstate(divide="ignore"):
            self._log_odds = np.log(share / (1.0 - share))

    def alternatives(self, cls: np.ndarray, s_det: np.ndarray, h_G: np.ndarray, near, has: np.ndarray,
                     L4: np.ndarray, p_pred: np.ndarray) -> PartialViews:
        """The partial views of a frame's detections (class values ``cls``, detected sizes
        ``s_det``, horizontal axes across their rays ``h_G`` (n, 3), predicted landmarks
        ``p_pred`` (n, 3)) among their ``near`` pairs before the size gate (detection, map
        row, apparent size, class cost; each (m,)), for the detections ``has`` that kept a
        pair, with the factors ``L4`` (len(has), 4, 4) of their 4D covariances."""
        det, row, s_map, class_cost = near
        slot_of = np.full(len(cls), -1, dtype=np.intp)
        slot_of[has] = np.arange(len(has))
        k = cls[det]
        sel = (s_map > s_det[det]) & (self.share[k] > 0) & (slot_of[det] >= 0)
        det, row, s_map, class_cost, k = det[sel], row[sel], s_map[sel], class_cost[sel], k[sel]
        if not len(det):
            return PartialViews.none()
        slot = slot_of[det]
        L = L4[:, :3, :3].take(slot, axis=0)
        w = whitened(L, self._pos.take(row, axis=0) - p_pred.take(det, axis=0))
        g = whitened(L, h_G.take(det, axis=0))
        a = (self.offset[k] * (s_map - s_det[det])) ** 2
        gw, gg = g[0] * w[0] + g[1] * w[1] + g[2] * w[2], g[0] * g[0] + g[1] * g[1] + g[2] * g[2]
        d2 = w[0] * w[0] + w[1] * w[1] + w[2] * w[2] - a * gw * gw / (1.0 + a * gg)
        cost = (d2 + np.log1p(a * gg) - 2.0 * np.log(L4[slot, 3, 3]) - math.log(2.0 * math.pi) + 2.0 * np.log(s_map)
                - 2.0 * self._log_odds[k] + class_cost)
        keep = d2 <= self._alt_d2
        return PartialViews(det=det[keep], row=row[keep], cost=cost[keep])
