"""Matcher accuracy: true and false matches against the true landmark ids, by range.

A ``MatchScenario`` holds what the matcher needs besides its config: the orbital map, the
frames and their true poses (``scenario_from_dataset`` takes them from a simulated or
recorded ``Dataset`` with ground truth). ``match_from_truth`` matches every frame from a
pose estimate drawn around the truth with the stated covariance (an honest prior), and
``match_statistics`` / ``range_table`` count the outcomes (evaluation only: map ids equal
the true landmark ids, ``Detection.true_id``).
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from mlla_graph.config import Config
from mlla_graph.geometry import exp_so3, quat_to_matrix
from mlla_graph.mlla.matcher import Matcher
from mlla_graph.mlla.outcomes import FrameMatchResult, RejectReason
from mlla_graph.types import Frame, Landmarks
from mlla_graph.world.orbital_map import stated_map_model


@dataclass(frozen=True, eq=False)
class MatchScenario:
    """Config, orbital map, frames and their true body poses (R_BtoG, p_BinG [m, in G])."""

    cfg: Config
    landmarks_map: Landmarks
    frames: list[Frame]
    R_BtoG: list[np.ndarray]
    p_BinG: list[np.ndarray]


def scenario_from_dataset(ds, every: int = 10) -> MatchScenario:
    """Every ``every``-th frame of a Dataset with its ground truth (``Dataset.groundtruth``
    at the nearest time)."""
    if ds.groundtruth is None or ds.map_landmarks is None:
        raise ValueError("scenario_from_dataset needs a dataset with ground truth and an orbital map")
    if every < 1:
        raise ValueError(f"every must be a positive frame step, got {every}")
    t = np.asarray(ds.groundtruth.t_s)
    idx = np.arange(0, len(ds.frames), every)
    k = [int(np.argmin(np.abs(t - ds.frames[i].t_s))) for i in idx]
    return MatchScenario(
        cfg=ds.config,
        landmarks_map=ds.map_landmarks,
        frames=[ds.frames[i] for i in idx],
        R_BtoG=[quat_to_matrix(ds.groundtruth.q_BtoG[j]) for j in k],
        p_BinG=[np.asarray(ds.groundtruth.p_BinG_m[j], dtype=float) for j in k],
    )


def match_from_truth(
    sc: MatchScenario, sigma_pos_m: float, sigma_att_rad: Sequence[float] | None, seed: int, **mlla_overrides
) -> list[FrameMatchResult]:
    """Match every frame from a pose drawn around the truth: position N(p, sigma_pos_m^2 I),
    attitude rotated by N(0, diag(sigma_att_rad^2)) [rad, x y z] when given; the matcher is
    told exactly that covariance. ``mlla_overrides`` replace keys of the config's ``mlla``."""
    cfg = sc.cfg
    if mlla_overrides:
        cfg = cfg.model_copy(update={"mlla": cfg.mlla.model_copy(update=mlla_overrides)})
    matcher = Matcher(sc.landmarks_map, cfg, map_model=stated_map_model(cfg))
    rng = np.random.default_rng(seed)
    P_pos = sigma_pos_m**2 * np.eye(3)
    P_att = None if sigma_att_rad is None else np.diag(np.asarray(sigma_att_rad, dtype=float) ** 2)
    out = []
    for frame, R, p in zip(sc.frames, sc.R_BtoG, sc.p_BinG):
        p_est = p + rng.normal(0.0, sigma_pos_m, 3)
        R_est = R if P_att is None else exp_so3(rng.normal(0.0, np.asarray(sigma_att_rad, dtype=float))) @ R
        out.append(matcher.match_frame(frame, R_est, p_est, P_pos, P_att))
    return out


@dataclass(frozen=True)
class MatchStats:
    """True/false match counts over frames. "Full view" means not rejected as partial."""

    n_detections: int
    n_mapped: int  # full-view detections of landmarks present in the map
    n_absent: int  # full-view detections of landmarks absent from the map (or false positives)
    n_matched: int
    n_correct: int  # matched to the landmark it shows
    n_absent_matched: int
    reasons: dict[str, int]  # rejections by reason value

    def __add__(self, other: "MatchStats") -> "MatchStats":
        """Counts of two runs together (e.g. two seeds, whose ids need not differ)."""
        return MatchStats(
            n_detections=self.n_detections + other.n_detections,
            n_mapped=self.n_mapped + other.n_mapped,
            n_absent=self.n_absent + other.n_absent,
            n_matched=self.n_matched + other.n_matched,
            n_correct=self.n_correct + other.n_correct,
            n_absent_matched=self.n_absent_matched + other.n_absent_matched,
            reasons=dict(Counter(self.reasons) + Counter(other.reasons)),
        )

    @property
    def precision(self) -> float:
        return self.n_correct / self.n_matched if self.n_matched else math.nan

    @property
    def recall(self) -> float:
        """Share of full-view detections of mapped landmarks matched to the right one."""
        return self.n_correct / self.n_mapped if self.n_mapped else math.nan

    @property
    def absent_rejection_rate(self) -> float:
        return 1.0 - self.n_absent_matched / self.n_absent if self.n_absent else math.nan


def match_statistics(
    results: Iterable[FrameMatchResult],
    map_ids: np.ndarray,
    max_range_m: float | None = None,
    min_range_m: float | None = None,
) -> MatchStats:
    """Count true and false matches of ``results`` against the map's ids, optionally only
    over detections whose raw stereo range r is in [min_range_m, max_range_m]."""
    ids = np.asarray(map_ids)
    outcomes = [
        o
        for r in results
        for o in r.outcomes
        if (max_range_m is None or o.detection.range_m <= max_range_m)
        and (min_range_m is None or o.detection.range_m >= min_range_m)
    ]
    in_map = np.isin(np.array([o.detection.true_id for o in outcomes], dtype=np.int64), ids)
    full = np.array([o.reason is not RejectReason.PARTIAL for o in outcomes], dtype=bool)
    matched = np.array([o.matched for o in outcomes], dtype=bool)
    correct = np.array([o.matched and o.landmark_id == o.detection.true_id for o in outcomes], dtype=bool)
    return MatchStats(
        n_detections=len(outcomes),
        n_mapped=int(np.sum(full & in_map)),
        n_absent=int(np.sum(full & ~in_map)),
        n_matched=int(matched.sum()),
        n_correct=int(correct.sum()),
        n_absent_matched=int(np.sum(matched & ~in_map)),
        reasons=dict(Counter(o.reason.value for o in outcomes if o.reason is not None)),
    )


def range_table(
    results: Sequence[FrameMatchResult], map_ids: np.ndarray, edges_m: Sequence[float]
) -> list[tuple[float, float, MatchStats]]:
    """``match_statistics`` per raw-range bin [edges_m[i], edges_m[i+1]) (the last bin is
    closed; ``math.inf`` may end the edges)."""
    edges = [float(e) for e in edges_m]
    if len(edges) < 2 or any(b <= a for a, b in zip(edges, edges[1:])):
        raise ValueError(f"range edges must be at least two increasing values, got {edges_m}")
    rows = []
    for k, (lo, hi) in enumerate(zip(edges, edges[1:])):
        # A detection on an inner edge belongs to the upper bin only.
        upper = hi if k == len(edges) - 2 else math.nextafter(hi, -math.inf)
        rows.append((lo, hi, match_statistics(results, map_ids, max_range_m=upper, min_range_m=lo)))
    return rows
