"""The choice among a frame's gated (detection, map row) pairs (step 4 of ``matcher``,
beyond the paper): the joint assignment of the frame's detections (linear_sum_assignment
over the 4D -log L with a dummy column per detection: as many detections as possible get
an eligible candidate, none shares one) and the ambiguity test against the detection's
other size-gated candidates, their likelihoods summed.

A detector that confuses classes (its calibration's ``class_confusion``) adds
alternatives: for a box of class k, the landmarks of each class c whose boxes say k at
least ``CONFUSION_MIN`` times as often as class k's own do, their likelihood weighted by
``q = P(k | c) / P(k | k)`` (``class_alternatives``). They can make a match ambiguous,
never be one: a box labelled flat with a rimmed crater as near as the flat one it would
match names neither (R7: 52 % of the flat craters' boxes say rimmed).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment

from mlla_graph.mlla.outcomes import CODE, NO_REASON, RejectReason
from mlla_graph.types import LandmarkClass

# Cost of leaving a detection unassigned in the joint assignment, far above any gated
# -log L, so that an assignment only leaves a detection out when another needs its landmark.
_UNASSIGNED_COST = 1e6
CONFUSION_MIN = 0.05  # q below which another class is no alternative of a box's (module doc)


@dataclass(frozen=True, eq=False)
class PartialViews:
    """A frame's partial-view alternatives (``mlla.partial``): detection, map row and cost on
    the scale of the 4D distances of its pairs, each."""

    det: np.ndarray  # (k,) detection index
    row: np.ndarray  # (k,) map row
    cost: np.ndarray  # (k,) -2 log of its likelihood relative to a whole view's (weight 1 - pi) at d2_4 = 0

    @classmethod
    def none(cls) -> "PartialViews":
        return cls(np.zeros(0, np.intp), np.zeros(0, np.intp), np.zeros(0))


@dataclass(frozen=True, eq=False)
class Pairs:
    """Scored (detection, map row) pairs of one frame, after the class and size gates."""

    det: np.ndarray  # (m,) detection index, ascending
    row: np.ndarray  # (m,) map row
    d2: np.ndarray  # (m,) position Mahalanobis^2 (3 dof)
    d2_4: np.ndarray  # (m,) position + size Mahalanobis^2 (4 dof)
    gated: np.ndarray  # (m,) eligible: inside both chi-square gates, likelier than unmapped
    n_class: np.ndarray  # (n,) candidates of the detection's class in the region
    best_d2: np.ndarray  # (n,) smallest d2 per detection, NaN without pairs
    has: np.ndarray  # detections that have pairs (ascending)
    start: np.ndarray  # first pair of each of them
    logdet_S: np.ndarray  # log det S of each of them
    partial: PartialViews | None = None  # partial-view alternatives; None: the boxes show whole landmarks


def assign(pairs: Pairs, n: int, joint: bool) -> np.ndarray:
    """Chosen pair per detection (n,), -1 for none, among the gated pairs: the 4D most
    likely each, or, with ``joint`` (``joint_assignment``), the most detections assigned with no map
    row used twice and, among those assignments, the least total 4D -log L (which is
    the 4D most likely each when no two detections share a gated map row)."""
    chosen = np.full(n, -1, dtype=np.intp)
    g = pairs.gated.nonzero()[0]
    if not len(g):
        return chosen
    det_g, row_g = pairs.det[g], pairs.row[g]
    by_row = row_g.argsort(kind="stable")
    rows_sorted = row_g[by_row]
    new_row = _run_starts(rows_sorted)
    if not joint or new_row.all():
        g = g[np.lexsort((pairs.d2_4[g], det_g))]
        det_g = pairs.det[g]
        first = _run_starts(det_g)
        chosen[det_g[first]] = g[first]
        return chosen
    # np.unique(..., return_inverse=True) of det_g (ascending) and row_g by hand from the
    # sorted runs: 2 x 10 us -> 2 x 2 us per frame.
    new_det = _run_starts(det_g)
    dets, r = det_g[new_det], new_det.cumsum() - 1
    rows, cidx = rows_sorted[new_row], np.empty(len(g), dtype=np.intp)
    cidx[by_row] = new_row.cumsum() - 1
    m, k = len(dets), len(rows)
    cost = np.full((m, k + m), np.inf)
    cost[np.arange(m), k + np.arange(m)] = _UNASSIGNED_COST
    cost[r, cidx] = 0.5 * pairs.d2_4[g]
    pair_of = np.full((m, k), -1, dtype=np.intp)
    pair_of[r, cidx] = g
    rr, cc = linear_sum_assignment(cost)
    hit = cc < k
    chosen[dets[rr[hit]]] = pair_of[rr[hit], cc[hit]]
    return chosen


def ambiguity(pairs: Pairs, chosen: np.ndarray, reason: np.ndarray, log_ambiguity: float) -> np.ndarray:
    """Likelihood ratio of each chosen pair to all the detection's other size-gated
    candidates together (4D; with the partial views of other map rows): the posterior odds
    of the choice against "one of the others" under equal priors, where the best other
    alone would overstate them wherever neighbours crowd. Sets ASSIGNMENT / AMBIGUITY (log
    ratio below ``log_ambiguity``) in ``reason``. Returns the ratios (n,)."""
    n = len(chosen)
    ratio = np.full(n, np.nan)
    reason[(reason == NO_REASON) & (chosen < 0)] = CODE[RejectReason.ASSIGNMENT]
    has = (chosen >= 0).nonzero()[0]
    if not len(has):
        return ratio
    slot = np.full(n, -1, dtype=np.intp)
    slot[has] = np.arange(len(has))
    chosen_row = np.full(n, -1, dtype=np.intp)
    chosen_row[has] = pairs.row[chosen[has]]
    # The others: the pairs (other rows, confused classes' too) and the partial views of other rows.
    views = pairs.partial if pairs.partial is not None else PartialViews.none()
    det, row, cost = (np.concatenate((pairs.det, views.det)), np.concatenate((pairs.row, views.row)),
                      np.concatenate((pairs.d2_4, views.cost)))
    other = (slot[det] >= 0) & (row != chosen_row[det])
    s = slot[det[other]]
    # Each other's likelihood over the chosen's; one beyond the gates (d2 inf) adds 0.
    rel = np.zeros(len(has))  # bincount of no weights is an int array
    rel += np.bincount(s, weights=np.exp(-0.5 * (cost[other] - pairs.d2_4[chosen[has]][s])), minlength=len(has))
    with np.errstate(divide="ignore"):
        log_ratio = -np.log(rel)
    ratio[has] = np.exp(np.minimum(log_ratio, 700.0))
    reason[has[log_ratio < log_ambiguity]] = CODE[RejectReason.AMBIGUITY]
    return ratio


def _run_starts(a: np.ndarray) -> np.ndarray:
    """True where a sorted array (m >= 1,) starts a run of equal values."""
    start = np.empty(len(a), dtype=bool)
    start[0] = True
    np.not_equal(a[1:], a[:-1], out=start[1:])
    return start


def class_alternatives(confusion: np.ndarray | None) -> list[list[tuple[int, float]]]:
    """Per detected class value k, the landmark classes whose candidates its pairs hold
    (module doc): (k, 0.0) first, then each class c with ``q = P(k | c) / P(k | k)
    >= CONFUSION_MIN`` in ``confusion`` (P(detected | landmark class), rows the landmark's;
    None: no confusion) with the cost ``-2 ln q`` added to its 4D distance."""
    n = len(LandmarkClass)
    out: list[list[tuple[int, float]]] = [[(k, 0.0)] for k in range(n)]
    if confusion is None:
        return out
    for k in range(n):
        for c in range(n):
            q = confusion[c, k] / confusion[k, k]
            if c != k and q >= CONFUSION_MIN:
                out[k].append((c, -2.0 * math.log(q)))
    return out


def whitened(L: np.ndarray, r: np.ndarray) -> list[np.ndarray]:
    """The components of ``L^-1 r`` for lower-triangular factors L (m, k, k) and vectors r
    (m, k), k (m,) arrays, by forward substitution: ``r^T (L L^T)^-1 r = |L^-1 r|^2``."""
    z: list[np.ndarray] = []
    for i in range(r.shape[1]):
        acc = r[:, i]
        for j, z_j in enumerate(z):
            acc = acc - L[:, i, j] * z_j
        z.append(acc / L[:, i, i])
    return z
