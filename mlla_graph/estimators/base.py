"""What every estimator returns, so EKF and graph share evaluation and output writing."""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field

import numpy as np

from mlla_graph.types import MatchRow, Trajectory


@dataclass(frozen=True)
class FixRecord:
    """One absolute fix offered to an estimator and what became of it."""

    t_s: float
    source: str  # "mlla" or "external"
    landmark_id: int  # matched map id (-1 for external fixes)
    true_id: int  # the detection's true landmark id (-1: false positive or unknown)
    accepted: bool
    nis: float

    @property
    def is_false(self) -> bool:
        """An MLLA fix whose detection is not of the landmark it was matched to."""
        return self.source == "mlla" and self.landmark_id != self.true_id


@dataclass(frozen=True, eq=False)
class EstimatorResult:
    """Estimates at the output times with their marginal covariances.

    ``cov_att`` is over the attitude error as a rotation vector in G (rad^2).
    """

    trajectory: Trajectory
    cov_pos: np.ndarray  # (N, 3, 3) m^2
    cov_att: np.ndarray  # (N, 3, 3) rad^2
    bias_gyro: np.ndarray  # (N, 3) rad/s
    bias_accel: np.ndarray  # (N, 3) m/s^2
    fixes: list[FixRecord] = field(default_factory=list)
    runtime_s: float = 0.0
    latency_ms: np.ndarray | None = None  # per-update latencies (online modes)
    match_rows: list[MatchRow] = field(default_factory=list)  # every matched frame's detections
    health: dict = field(default_factory=dict)  # the sources' re-acquisitions and refusal streaks

    @property
    def matches(self) -> dict[str, int]:
        """Matcher outcome counts: "matched" or a reject reason -> detections."""
        return dict(Counter(r.outcome for r in self.match_rows))

