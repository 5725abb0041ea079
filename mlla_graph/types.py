"""Plain data that crosses stages (world -> sim -> dataset -> detect -> mlla -> estimators),
up to a whole run (``Dataset``) and its calibration.

Conventions (docs/architecture.md, "Conventions"): SI units, float64 seconds, quaternions
(x, y, z, w), names that carry frames. World G: x east, y north, z up. Body B (IMU):
x forward, y left, z up. Camera C: x right, y down, z forward.

Dataclasses holding numpy arrays are frozen (fields cannot be rebound) but compare by
identity (``eq=False``); use ``numpy`` functions to compare their contents. The calibration
types are pydantic models (meta.yaml's sections, validated where ``data.dataset`` reads them).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntEnum
from functools import cached_property
from itertools import chain
from operator import attrgetter
from typing import TYPE_CHECKING, NamedTuple

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

if TYPE_CHECKING:  # annotations only: a run's models, built by data.dataset and sim.scenario
    from pathlib import Path

    from mlla_graph.camera import PinholeCamera
    from mlla_graph.config import Config, MapModelConfig
    from mlla_graph.stereo import StereoModel


class LandmarkClass(IntEnum):
    """Semantic classes of the detector and the orbital map (paper §3.4)."""

    CRATER_RIMMED = 0
    CRATER_FLAT = 1
    ROCK = 2

    @property
    def label(self) -> str:
        return self.name.lower()

    @classmethod
    def from_label(cls, label: str) -> "LandmarkClass":
        try:
            return cls[label.upper()]
        except KeyError:
            raise ValueError(
                f"unknown landmark class '{label}' (expected one of "
                f"{', '.join(c.label for c in cls)})"
            ) from None

    @property
    def is_crater(self) -> bool:
        return self is not LandmarkClass.ROCK


@dataclass(frozen=True, eq=False)
class Landmarks:
    """A columnar set of landmarks (true scene or orbital map).

    ``size_m`` is (N, 3): rocks carry their extents (size_x, size_y, size_z) along the
    world axes; craters carry (diameter, diameter, 0). ``position_m`` is the centre in G;
    for a crater, the centre of its rim plane (the undisturbed surface at the centre).
    ``id`` is unique within a scene; an orbital-map entry keeps the id of the true
    landmark it was mapped from.
    """

    id: np.ndarray  # (N,) int64
    cls: np.ndarray  # (N,) int8, LandmarkClass values
    position_m: np.ndarray  # (N, 3) float64, in G
    size_m: np.ndarray  # (N, 3) float64

    def __post_init__(self) -> None:
        n = len(self.id)
        if self.cls.shape != (n,) or self.position_m.shape != (n, 3) or self.size_m.shape != (n, 3):
            raise ValueError("Landmarks arrays must have shapes (N,), (N,), (N, 3), (N, 3)")

    def __len__(self) -> int:
        return len(self.id)

    @property
    def horizontal_size_m(self) -> np.ndarray:
        """Largest horizontal extent: the size a detector's box measures (N,)."""
        return np.maximum(self.size_m[:, 0], self.size_m[:, 1])

    def subset(self, mask_or_index: np.ndarray) -> "Landmarks":
        return Landmarks(
            id=self.id[mask_or_index],
            cls=self.cls[mask_or_index],
            position_m=self.position_m[mask_or_index],
            size_m=self.size_m[mask_or_index],
        )

    @staticmethod
    def concat(*parts: "Landmarks") -> "Landmarks":
        return Landmarks(
            id=np.concatenate([p.id for p in parts]).astype(np.int64),
            cls=np.concatenate([p.cls for p in parts]).astype(np.int8),
            position_m=np.concatenate([p.position_m for p in parts]).reshape(-1, 3),
            size_m=np.concatenate([p.size_m for p in parts]).reshape(-1, 3),
        )

    @staticmethod
    def empty() -> "Landmarks":
        return Landmarks(
            id=np.zeros(0, np.int64),
            cls=np.zeros(0, np.int8),
            position_m=np.zeros((0, 3)),
            size_m=np.zeros((0, 3)),
        )


@dataclass(frozen=True, eq=False)
class ImuSeries:
    """IMU samples: specific force and angular rate of B relative to inertial, in B."""

    t_s: np.ndarray  # (N,)
    accel_mps2: np.ndarray  # (N, 3)
    gyro_radps: np.ndarray  # (N, 3)

    def __len__(self) -> int:
        return len(self.t_s)


@dataclass(frozen=True, eq=False)
class Trajectory:
    """Poses of B in G over time (ground truth or an estimate)."""

    t_s: np.ndarray  # (N,)
    p_BinG_m: np.ndarray  # (N, 3)
    q_BtoG: np.ndarray  # (N, 4) x, y, z, w
    v_BinG_mps: np.ndarray | None = None  # (N, 3)

    def __len__(self) -> int:
        return len(self.t_s)


@dataclass(frozen=True, eq=False)
class NavState:
    """Full inertial navigation state at one time."""

    t_s: float
    q_BtoG: np.ndarray  # (4,) x, y, z, w
    p_BinG_m: np.ndarray  # (3,)
    v_BinG_mps: np.ndarray  # (3,)
    bias_gyro_radps: np.ndarray = field(default_factory=lambda: np.zeros(3))
    bias_accel_mps2: np.ndarray = field(default_factory=lambda: np.zeros(3))


@dataclass(frozen=True, eq=False)
class InitialState:
    """The estimators' starting point and its sigmas: for a simulated run the truth perturbed
    by them (``sim.initial``), for a recorded one meta.yaml's or found from the data
    (``estimators.alignment``).

    Attitude sigmas are small rotation-vector errors about the axes of G (rad).
    """

    state: NavState
    sigma_att_rad: np.ndarray  # (3,)
    sigma_pos_m: np.ndarray  # (3,)
    sigma_vel_mps: np.ndarray  # (3,)
    sigma_bias_gyro_radps: np.ndarray  # (3,)
    sigma_bias_accel_mps2: np.ndarray  # (3,)


class Detection(NamedTuple):
    """One detector output in one frame, with stereo range and size (an immutable record:
    a NamedTuple, the lightest one Python has, since a simulated run makes ~200 000).

    ``bbox_px`` is (u_min, v_min, u_max, v_max) in pixels. ``range_m`` is the raw stereo
    range to the landmark (not bias-corrected; see ``stereo.correct_depth``), measured along
    its bearing (``PinholeCamera.box_centre_px``: the bisector of the box's edge rays).
    ``true_id`` is the id of the true landmark (-1 for a false positive);
    it is for evaluation only and never read by the matcher or the estimators.
    """

    cls: LandmarkClass
    bbox_px: tuple[float, float, float, float]
    confidence: float
    range_m: float
    size_m: float
    partial: bool
    true_id: int = -1


class DetectionColumns(NamedTuple):
    """A frame's detections as read-only columns (``Frame.columns``)."""

    bbox_px: np.ndarray  # (n, 4) [px]
    range_m: np.ndarray  # (n,) raw stereo ranges [m]
    size_m: np.ndarray  # (n,) detector sizes [m]
    partial: np.ndarray  # (n,) bool
    cls: np.ndarray  # (n,) class values (intp)
    confidence: np.ndarray  # (n,)
    true_id: np.ndarray  # (n,) int64, -1 for a false positive


_DETECTION_COLUMNS = attrgetter("bbox_px", "range_m", "size_m", "partial", "cls", "confidence", "true_id")


@dataclass(frozen=True, eq=False)
class Frame:
    """One processed camera frame and its detections."""

    t_s: float
    detections: tuple[Detection, ...]

    @cached_property
    def columns(self) -> DetectionColumns:
        """The detections as columns, read in one pass when first asked for; the
        estimators of a run share the frame, so its columns are read-only."""
        dets, n = self.detections, len(self.detections)
        box, rng, size, partial, cls, conf, true_id = zip(*map(_DETECTION_COLUMNS, dets)) if n else ((),) * 7
        cols = DetectionColumns(
            np.fromiter(chain.from_iterable(box), dtype=float, count=4 * n).reshape(n, 4),
            np.fromiter(rng, dtype=float, count=n),
            np.fromiter(size, dtype=float, count=n),
            np.fromiter(partial, dtype=bool, count=n),
            np.fromiter(cls, dtype=np.intp, count=n),
            np.fromiter(conf, dtype=float, count=n),
            np.fromiter(true_id, dtype=np.int64, count=n),
        )
        for a in cols:
            a.flags.writeable = False
        return cols


@dataclass(frozen=True, eq=False)
class VoMeasurement:
    """Relative pose of B between two keyframes, expressed in the earlier body frame.

    ``cov`` is 6x6 over the tangent vector xi = (rotation [rad], translation [m]), GTSAM's
    Pose3 ordering, perturbation on the right: T_meas = T_true * Exp(xi), as in GTSAM's
    BetweenFactorPose3.
    """

    t0_s: float
    t1_s: float
    q_B1toB0: np.ndarray  # (4,)
    p_B1inB0_m: np.ndarray  # (3,)
    cov: np.ndarray  # (6, 6)


@dataclass(frozen=True, eq=False)
class PositionFix:
    """An absolute position of B in G with its covariance (MLLA match or external).

    For an MLLA fix, ``p_LinB_m`` is the measured landmark position in B (lever arm +
    range x bearing) from which the fix was made with the estimated attitude, so that an
    estimator can model the fix's dependence on its attitude error:
    p_fix = p_map - R_BtoG p_LinB. It is None for external fixes (e.g. GNSS), whose
    ``cov_m2`` is the whole error. For an MLLA fix ``cov_m2`` holds the measurement and map
    errors only, not the attitude's.
    """

    t_s: float
    p_BinG_m: np.ndarray  # (3,)
    cov_m2: np.ndarray  # (3, 3)
    source: str = "external"
    landmark_id: int = -1
    p_LinB_m: np.ndarray | None = None


class MatchRow(NamedTuple):
    """One detection's outcome as a flat record (a line of an estimator's matches.csv)."""

    t_s: float
    detection_index: int  # position in Frame.detections (matches.csv's column "index": a field index would hide tuple.index)
    cls: str  # LandmarkClass label
    confidence: float
    range_m: float  # raw stereo range
    outcome: str  # "matched" or a RejectReason value
    landmark_id: int  # matched map id, -1 when rejected
    n_candidates: int
    mahalanobis: float
    likelihood_ratio: float
    reprojection_px: float
    true_id: int  # Detection.true_id (-1: false positive or unknown)


# ---------------------------------------------------------------- a run


@dataclass(frozen=True, eq=False)
class Stream:
    """The samples of one measurement source of the estimators (on disk
    ``streams/NAME.csv``, read by ``data.dataset``; what they mean is the source's,
    ``estimators.state_sources``): the column names, the first one ``t`` [s], and the
    values (n, len(columns)), time strictly increasing."""

    columns: tuple[str, ...]
    values: np.ndarray

    @property
    def t_s(self) -> np.ndarray:
        return self.values[:, 0]

    def column(self, name: str) -> np.ndarray:
        return self.values[:, self.columns.index(name)]


# streams/wheel.csv (docs/dataset.md): the velocity of B in B and its stated sigmas, written
# by the simulator (sim/wheel.py) and the bag importer, read by the wheel state source.
WHEEL_COLUMNS = ("t", "vx", "vy", "vz", "sx", "sy", "sz")


Vec3 = tuple[float, float, float]
Vec4 = tuple[float, float, float, float]


class StrictModel(BaseModel):
    """A pydantic model that refuses unknown keys (the run format's sections)."""

    model_config = ConfigDict(extra="forbid")


class CameraCalibration(StrictModel):
    width_px: int = Field(gt=0)
    height_px: int = Field(gt=0)
    focal_px: float = Field(gt=0)
    cx_px: float
    cy_px: float
    q_CtoB: Vec4
    p_CinB_m: Vec3


class StereoCalibration(StrictModel):
    baseline_m: float = Field(gt=0)
    disparity_sigma_px: float = Field(gt=0)
    min_range_m: float = Field(gt=0)
    max_range_m: float = Field(gt=0)
    bearing_cone_deg: float = Field(gt=0)


class ImuCalibration(StrictModel):
    rate_hz: float = Field(gt=0)
    accel_noise_density: float = Field(ge=0)
    gyro_noise_density: float = Field(ge=0)
    accel_bias_random_walk: float = Field(ge=0)
    gyro_bias_random_walk: float = Field(ge=0)


class Calibration(StrictModel):
    camera: CameraCalibration | None = None  # a run without frames (IMU + GNSS, say) has no camera
    stereo: StereoCalibration | None = None
    imu: ImuCalibration


@dataclass(frozen=True, eq=False)
class Dataset:
    """A run in memory (on disk: docs/dataset.md, read and written by ``data.dataset``).
    ``config``, ``gravity_G``, ``imu_calibration`` and ``imu`` are always there; everything
    else may be None: ``camera`` and ``stereo`` when the run has no frames, ``initial`` when
    meta.yaml has no initial_state (``estimators.alignment.ensure_initial`` then finds one
    from the data before an estimator runs)."""

    seed: int | None
    config: Config  # the simulation config (paper defaults for a recorded run without one)
    gravity_G: np.ndarray
    camera: PinholeCamera | None
    stereo: StereoModel | None
    imu_calibration: ImuCalibration
    initial: InitialState | None
    imu: ImuSeries
    groundtruth: Trajectory | None = None
    groundtruth_nav: np.ndarray | None = None  # (N, 10): data.dataset.NAV_COLUMNS
    frames: list[Frame] | None = None
    vo: list[VoMeasurement] | None = None
    fixes: list[PositionFix] | None = None
    streams: dict[str, Stream] | None = None  # by source name (estimators.state_sources)
    map_landmarks: Landmarks | None = None
    true_landmarks: Landmarks | None = None
    map_model: MapModelConfig | None = None  # what the map states of its error (meta.yaml map_model)
    path: Path | None = None
