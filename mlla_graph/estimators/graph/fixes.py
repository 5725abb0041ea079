"""MLLA and external fixes tied to keyframes, and the factors a batch of them becomes.

``AttachedFix`` ties a fix to a keyframe by a lever arm; ``FixBatcher`` collects fixes
and turns a batch into factors (relative chain of eq. 14-15, or absolute position /
landmark factors), each with its kernel-free twin for the batch smoother's GNC (a
``Twin``: built only when the GNC asks for it); ``take_batches`` moves the ready batches
into a keyframe's update.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import partial

import gtsam
import numpy as np

from mlla_graph.estimators.graph import factors as F
from mlla_graph.estimators.graph.keys import L, X

Twin = Callable[[], gtsam.NonlinearFactor]  # makes a fix factor's kernel-free twin


@dataclass(frozen=True, eq=False)
class AttachedFix:
    """A fix tied to keyframe k: ``p_map = p_k + R_k lever_B``.

    ``cov`` is the fix's covariance (G), ``cov_meas`` the part of it that is measurement
    error (without the map's; all of it for an external fix), ``R_k`` the keyframe's
    attitude estimate when the fix was tied to it, ``huber_k`` the Huber threshold its
    source chose (``sources.FixJudge``; None: no kernel), ``cov_shared`` the part of
    ``cov_meas`` that the landmark's sightings share (``LandmarkMeasurement.cov_shared_G_m2``;
    None: none), which the landmark form puts into the landmark's prior.
    """

    k: int
    t_s: float
    p_map: np.ndarray
    lever_B: np.ndarray
    cov: np.ndarray
    cov_meas: np.ndarray
    R_k: np.ndarray
    landmark_id: int
    true_id: int
    source: str
    nis: float
    huber_k: float | None
    cov_shared: np.ndarray | None = None

    @property
    def cov_own(self) -> np.ndarray:
        """``cov_meas`` less the part the landmark's sightings share (G)."""
        return self.cov_meas if self.cov_shared is None else self.cov_meas - self.cov_shared


class FixBatcher:
    """Collects fixes and turns each batch into factors.

    A batch is cut at keyframe boundaries (the fixes of one keyframe all arrive before the
    next keyframe's update), so each keyframe's fixes enter together:

    * ``relative``: the keyframe's fixes fused into one residual; one relative-translation
      factor to the previous fixed keyframe (across batches too: the chain of eq. 14-15
      runs over all fixed keyframes);
    * ``absolute``: the fixes of one landmark at one keyframe fused (their map error is the
      same, counted once; the measurement errors average), then per (keyframe, landmark)
      with ``absolute_form = "fixes"`` a lever-arm position factor on the map point, or with
      ``"landmarks"`` a bearing-range factor to the landmark as a variable ``L(id)`` that has
      the map position as prior (covariance Sigma_map, and the part of its first sighting's
      noise that its sightings share), so a landmark's map error is shared by all its
      sightings, as it is in the data. External fixes: one position factor each.

    Absolute factors take each fix's own Huber threshold (a fused group: their mean), the
    relative chain ``huber_k``.
    """

    def __init__(
        self, form: str, batch_size: int, huber_k: float | None, cov_map: np.ndarray | None,
        absolute_form: str = "landmarks",
    ):
        self.form = form
        self.absolute_form = absolute_form
        self.batch_size = batch_size
        self.huber_k = huber_k
        self.cov_map = cov_map
        self.pending: list[AttachedFix] = []
        self.inserted: list[AttachedFix] = []
        self._last: F.FusedFixes | None = None  # the last fixed keyframe so far (relative chain)
        self._landmarks: set[int] = set()
        self.n_factors = 0

    def add(self, fix: AttachedFix) -> None:
        self.pending.append(fix)

    @property
    def ready(self) -> bool:
        return len(self.pending) >= self.batch_size

    def take(self) -> tuple[gtsam.NonlinearFactorGraph, gtsam.Values, dict[int, Twin]]:
        """The pending fixes' factors and new values, and each fix factor's twin without a
        kernel (its maker) by its position in the graph (for the batch smoother's GNC)."""
        graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
        twins: dict[int, Twin] = {}
        batch, self.pending = self.pending, []
        if self.form == "absolute":
            self._absolute(batch, graph, values, twins)
        else:
            self._relative(batch, graph, twins)
        self.inserted.extend(batch)
        self.n_factors += graph.size()
        return graph, values, twins

    @staticmethod
    def _add(graph: gtsam.NonlinearFactorGraph, twins: dict, make, args: tuple, huber_k: float | None) -> None:
        """Add ``make(*args, huber_k)`` and remember ``make(*args, None)`` (unmade) as its twin."""
        twins[graph.size()] = partial(make, *args, None)
        graph.add(make(*args, huber_k))

    def _relative(self, batch: list[AttachedFix], graph: gtsam.NonlinearFactorGraph, twins: dict) -> None:
        for k in sorted({f.k for f in batch}):
            group = [f for f in batch if f.k == k]
            # External fixes carry no map error: the map covariance correlates mlla fixes only.
            ids = np.array([f.landmark_id if f.source == "mlla" else -1 for f in group])
            side = F.fuse_fixes(
                k, np.array([f.p_map for f in group]), np.array([f.lever_B for f in group]),
                np.array([f.cov for f in group]), ids, self.cov_map,
            )
            if self._last is not None and self._last.k != k:
                last = self._last
                self._add(graph, twins, F.relative_translation_factor, (X(last.k), X(k), last, side, self.cov_map), self.huber_k)
            self._last = side

    def _absolute(self, batch: list[AttachedFix], graph: gtsam.NonlinearFactorGraph, values: gtsam.Values, twins: dict) -> None:
        groups: dict[tuple[int, int], list[AttachedFix]] = {}
        for f in batch:
            if f.source != "mlla" or self.cov_map is None:
                self._add(graph, twins, F.absolute_position_factor, (X(f.k), f.p_map, f.lever_B, f.cov), f.huber_k)
            else:
                groups.setdefault((f.k, f.landmark_id), []).append(f)
        if not groups:
            return
        cov_map = self.cov_map
        if cov_map is None:  # MLLA fixes are grouped only when there is a map covariance
            raise ValueError("FixBatcher: landmark groups without the map covariance")
        fused = []  # (k, landmark id, its first fix, fused lever and covariance in B, Huber threshold)
        for (k, lid), group in groups.items():
            R_k = group[0].R_k
            ks = [f.huber_k for f in group if f.huber_k is not None]
            huber_k = None if len(ks) < len(group) else ks[0] if len(ks) == 1 else float(np.mean(ks))
            levers = np.array([f.lever_B for f in group])
            if self.absolute_form == "fixes":
                lever, cov_B = F.fuse_levers(levers, np.array([R_k.T @ f.cov_meas @ R_k for f in group]))
                cov = F.symmetric(R_k @ cov_B @ R_k.T + cov_map)
                p_map = group[0].p_map
                self._add(graph, twins, F.absolute_position_factor, (X(k), p_map, lever, cov), huber_k)
            else:
                lever, cov_B = F.fuse_levers(levers, np.array([R_k.T @ f.cov_own @ R_k for f in group]))
                fused.append((k, lid, group[0], lever, cov_B, huber_k))
        if not fused:
            return
        factors = F.landmark_factors(
            [X(k) for k, *_ in fused], [L(lid) for _, lid, *_ in fused], np.array([x[3] for x in fused]),
            np.array([x[4] for x in fused]), [x[5] for x in fused],
        )
        for (k, lid, first, lever, cov_B, _), factor in zip(fused, factors):
            if lid not in self._landmarks:
                self._landmarks.add(lid)
                prior = cov_map if first.cov_shared is None else F.symmetric(cov_map + first.cov_shared)
                graph.add(gtsam.PriorFactorPoint3(L(lid), first.p_map, F.gaussian(prior)))
                values.insert(L(lid), first.p_map)
            twins[graph.size()] = partial(F.landmark_factor, X(k), L(lid), lever, cov_B, None)
            graph.add(factor)


def take_batches(
    batchers, graph: gtsam.NonlinearFactorGraph, values: gtsam.Values, only_ready: bool
) -> dict[int, Twin]:
    """Append the batchers' pending factors and values (those ready, or all pending) to
    ``graph`` and ``values``; returns the makers of the fix factors' kernel-free twins by
    graph position."""
    twins: dict[int, Twin] = {}
    for b in batchers:
        if b.ready if only_ready else b.pending:
            fgraph, fvalues, ftwins = b.take()
            twins.update({graph.size() + i: f for i, f in ftwins.items()})
            graph.push_back(fgraph)
            values.insert(fvalues)
    return twins
