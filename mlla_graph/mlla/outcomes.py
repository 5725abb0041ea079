"""What the matcher returns for a frame: per detection its ``DetectionOutcome`` (matched,
with the ``LandmarkMeasurement`` of its map landmark, or rejected with a
``RejectReason``), held in a ``FrameMatchResult`` as per-detection columns and built when
first asked for.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import Enum
from functools import cached_property, partial
from itertools import repeat

import numpy as np

from mlla_graph.mlla.measurement import LandmarkMeasurement, MeasurementArrays
from mlla_graph.mlla.pnp import PoseFix
from mlla_graph.mlla.search_region import SearchRegion
from mlla_graph.types import Detection, Frame, LandmarkClass, MatchRow


class RejectReason(str, Enum):
    """Why a detection produced no match, in pipeline order (GATE also covers "none near")."""

    PARTIAL = "partial"  # box touches the image border (paper §3.2)
    RANGE = "range"  # no usable stereo range (missing, not positive, nearer than min_range_m)
    NO_CANDIDATE = "no_candidate"  # no map landmark of its class in the search region
    GATE = "gate"  # none near enough, or none inside the 3- and 4-dof chi-square gates
    SIZE = "size"  # the near ones all fail the size gate
    UNMAPPED = "unmapped"  # gated ones are no likelier than an unmapped look-alike
    ASSIGNMENT = "assignment"  # joint assignment gave its eligible candidates to other detections
    AMBIGUITY = "ambiguity"  # chosen / the others' summed likelihood below ambiguity_ratio
    REPROJECTION = "reprojection"  # stage-1 check (reprojection or fix) against the other matches failed


# Reasons as int8 codes inside match_frame; NO_REASON (-1) = still a match.
REASONS = list(RejectReason)
CODE = {r: np.int8(k) for k, r in enumerate(REASONS)}
NO_REASON = np.int8(-1)


@dataclass(frozen=True, eq=False)
class DetectionOutcome:
    """The fate of one detection. Scores refer to the chosen candidate, or for a detection
    rejected at the gate to its best one; NaN where no candidate was scored."""

    index: int  # position in Frame.detections
    detection: Detection
    landmark_id: int = -1  # matched map id, -1 when rejected
    reason: RejectReason | None = None
    n_candidates: int = 0  # map landmarks of its class in the search region
    mahalanobis: float = math.nan  # position Mahalanobis distance of the candidate (eq. 5)
    log_likelihood: float = math.nan  # log of its position density (eq. 5) [log 1/m^3]
    likelihood_ratio: float = math.nan  # chosen / the other candidates summed, 4D (inf: no other)
    reprojection_px: float = math.nan  # stage-1 reprojection residual
    measurement: LandmarkMeasurement | None = None  # of the matched landmark (eq. 6-12), for a match

    @property
    def matched(self) -> bool:
        return self.reason is None


@dataclass(frozen=True, eq=False)
class FrameMatchResult:
    """All outcomes of one frame; ``measurements`` are the landmark measurements of the
    matches (``measurement.position_fixes`` makes them position fixes).

    The outcomes are held as per-detection columns and each ``DetectionOutcome`` is built
    once, when first asked for: ``measurements``, ``matched`` and ``reason_counts`` cost
    only what they return, ``outcomes`` builds them all. The PnP ``pose_fix`` is likewise solved
    only when first read (an estimator with map error states never reads it)."""

    t_s: float
    region: SearchRegion
    n_region_landmarks: int  # map landmarks of any class in the search region
    _columns: OutcomeColumns = field(repr=False)
    # solve_pose_pnp bound to the frame's matches, or None below min_pnp_landmarks
    _pose_problem: Callable[[], PoseFix | None] | None = field(default=None, repr=False)
    refined: bool = False  # the second pass, from the position refined by the first's fixes

    @cached_property
    def pose_fix(self) -> PoseFix | None:
        """The PnP pose fix of the matches (``solve_pose_pnp``), solved on first access:
        None below ``min_pnp_landmarks`` matches or when PnP gives none."""
        return None if self._pose_problem is None else self._pose_problem()

    @cached_property
    def outcomes(self) -> tuple[DetectionOutcome, ...]:
        return tuple(self._columns.outcomes(range(len(self._columns.codes))))

    @property
    def measurements(self) -> list[LandmarkMeasurement]:
        """The matches' measurements, in detection order."""
        return list(self._columns.measurements)

    @property
    def measurement_arrays(self) -> MeasurementArrays:
        """The matches' measurements as arrays (detection order), without building them."""
        return self._columns.arrays

    @property
    def matched(self) -> list[DetectionOutcome]:
        return self._columns.outcomes(self._columns.matched)

    def matched_true_ids(self) -> list[int]:
        """``Detection.true_id`` of the matches, in detection order (without building outcomes)."""
        return self._columns.frame.columns.true_id[self._columns.matched].tolist()

    def rows(self) -> list[MatchRow]:
        """Every outcome as a ``MatchRow`` (from the columns, without building outcomes)."""
        return self._columns.rows(self.t_s)

    def reason_counts(self) -> dict[str, int]:
        """Outcomes by reason: ``"matched"`` or a ``RejectReason`` value -> count, for the
        reasons that occur."""
        counts = np.bincount(self._columns.codes.astype(np.intp) + 1, minlength=len(REASONS) + 1).tolist()
        keys = ["matched"] + [r.value for r in REASONS]
        return {k: c for k, c in zip(keys, counts) if c}


class OutcomeColumns:
    """A frame's outcomes as per-detection columns: the frame, map ids, reason codes
    (int8, ``NO_REASON`` for a match) and the scores (arrays in ``DetectionOutcome``'s
    field order, from n_candidates on); the matched detections (ascending) and their
    landmark measurements. ``outcomes`` builds each ``DetectionOutcome`` once."""

    def __init__(self, frame: Frame, landmark_id, codes, scores: tuple[np.ndarray, ...], matched: list[int],
                 arrays: MeasurementArrays):
        self.codes = codes
        self.matched = matched
        self.arrays = arrays
        self.frame = frame
        self._landmark_id = landmark_id
        self._scores = scores
        self._built: list[DetectionOutcome | None] = [None] * len(codes)

    @cached_property
    def measurements(self) -> list[LandmarkMeasurement]:
        """The matches' landmark measurements, built when first asked for."""
        return self.arrays.measurements()

    def outcomes(self, index) -> list[DetectionOutcome]:
        """The outcomes of the detections ``index`` (an iterable of ints)."""
        index = list(index)
        todo = [i for i in index if self._built[i] is None]
        if todo:
            measurement_of = dict(zip(self.matched, self.measurements))
            built = map(
                DetectionOutcome,
                todo,
                [self.frame.detections[i] for i in todo],
                self._landmark_id[todo].tolist(),
                [None if k < 0 else REASONS[k] for k in self.codes[todo].tolist()],
                *(a[todo].tolist() for a in self._scores),
                map(measurement_of.get, todo),
            )
            for i, o in zip(todo, built):
                self._built[i] = o
        return [self._built[i] for i in index]

    def rows(self, t_s: float) -> list[MatchRow]:
        cols = self.frame.columns
        if not len(cols.cls):
            return []
        n_cand, maha, _, ratio, reproj = (a.tolist() for a in self._scores)
        # MatchRow's fields in order, each row made by tuple.__new__ (NamedTuple's own
        # __new__ is a Python function: ~180 rows a frame).
        return list(map(_new_row, zip(
            repeat(t_s), range(len(cols.cls)), map(_LABELS.__getitem__, cols.cls.tolist()), cols.confidence.tolist(),
            cols.range_m.tolist(),
            map(_OUTCOMES.__getitem__, (self.codes + 1).tolist()), self._landmark_id.tolist(), n_cand, maha, ratio, reproj,
            cols.true_id.tolist(),
        )))


# MatchRow labels: a class's, and an outcome's by reason code + 1 (0: matched).
_LABELS = [c.label for c in LandmarkClass]
_OUTCOMES = ["matched"] + [r.value for r in REASONS]
_new_row = partial(tuple.__new__, MatchRow)
