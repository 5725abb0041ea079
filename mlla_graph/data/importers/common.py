"""What the importers share: the IMU's timing and calibration, the import's account of
itself (``Imported``, printed as the import summary) and writing the run with its
``origin.yaml``.

Times: a recorder stamps in integer nanoseconds since an epoch (~1.7e18 ns today), where
float64 seconds resolve only 0.24 us and the estimators' absolute time tolerances (1e-9 s)
no longer hold (a drive stamped at 1.7e9 s stopped ``mlla online`` with GTSAM's
"integrateMeasurement: dt <= 0"). An imported run therefore counts its time from its first IMU sample:
``t = (stamp_ns - time_origin_ns) / 1e9``, exact to the nanosecond, and ``origin.yaml``
records ``time_origin_ns`` (and, with fixes, the geodetic origin of G).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from mlla_graph import MllaError
from mlla_graph.config import ImuSourceConfig
from mlla_graph.data.dataset import write_dataset
from mlla_graph.types import Dataset, ImuCalibration

GAP_FACTOR = ImuSourceConfig().gap_intervals  # an interval this many times the median is a gap, as the estimators' rule
# Automotive MEMS (as configs/vehicle_gnss.yaml): accel [m/s^2/sqrt(Hz)], gyro [rad/s/sqrt(Hz)],
# accel bias random walk [m/s^3/sqrt(Hz)], gyro bias random walk [rad/s^2/sqrt(Hz)].
DEFAULT_IMU_NOISE = (1e-3, 1e-4, 1e-4, 2e-6)


def seconds(stamp_ns: np.ndarray, origin_ns: int) -> np.ndarray:
    """Stamps [int ns] as float64 seconds after ``origin_ns`` (integer difference first)."""
    return (np.asarray(stamp_ns, dtype=np.int64) - np.int64(origin_ns)) / 1e9


@dataclass(frozen=True)
class ImuTiming:
    """Sample count, median interval, gaps (intervals over GAP_FACTOR x the median) and the
    longest interval of an IMU's time series."""

    samples: int
    median_dt_s: float
    gaps: int
    longest_dt_s: float

    @property
    def rate_hz(self) -> float:
        return 1.0 / self.median_dt_s

    @staticmethod
    def of(t_s: np.ndarray) -> ImuTiming:
        dt = np.diff(t_s)
        median = float(np.median(dt))
        return ImuTiming(len(t_s), median, int(np.count_nonzero(dt > GAP_FACTOR * median)), float(dt.max()))


def imu_calibration(t_s: np.ndarray, noise: tuple[float, float, float, float]) -> ImuCalibration:
    """The IMU calibration: ``noise`` (accel, gyro, accel and gyro bias random walks, the
    units of DEFAULT_IMU_NOISE) and the rate of the median sample interval."""
    if len(noise) != 4 or not all(math.isfinite(x) and x >= 0 for x in noise):
        raise MllaError(f"IMU noise {noise}: expected 4 finite values >= 0 (accel, gyro, accel RW, gyro RW)")
    a, g, arw, grw = (float(x) for x in noise)
    return ImuCalibration(
        rate_hz=ImuTiming.of(t_s).rate_hz, accel_noise_density=a, gyro_noise_density=g,
        accel_bias_random_walk=arw, gyro_bias_random_walk=grw,
    )


def _rate_hz(t_s) -> float:
    t = np.asarray(t_s, dtype=float)
    return (len(t) - 1) / (t[-1] - t[0]) if len(t) > 1 and t[-1] > t[0] else float("nan")


@dataclass(frozen=True)
class Imported:
    """An imported run and what the import did (the ``*_from`` fields name the topic or
    file each stream came from; None: the run has no such stream)."""

    dataset: Dataset
    source: Path
    kind: str  # "ROS 1 bag", "ROS 2 bag", "EuRoC folder"
    time_origin_ns: int  # stamp of t = 0 s
    imu_from: str
    fixes_from: str | None = None
    fixes_no_fix: int = 0  # NavSatFix dropped: status < 0
    fixes_default_cov: int = 0  # kept with covariance type 0 (unknown): fix_sigma_m assumed
    fix_sigma_m: float | None = None
    origin_lla: tuple[float, float, float] | None = None  # geodetic origin of G: lat, lon [deg], ellipsoidal height [m]
    origin_from: str | None = None
    vo_from: str | None = None
    vo_default_cov: int = 0  # relative poses with the default covariance (the odometry stated none)
    wheel_from: str | None = None
    wheel_default_sigma: int = 0  # wheel samples with the default sigmas (the twist stated no covariance)
    groundtruth_from: str | None = None
    initial_from: str | None = None  # None: no initial_state written

    def origin_yaml(self) -> str:
        """``origin.yaml``: the source, the time origin and, with fixes, G's geodetic origin."""
        meta = {"source": str(self.source), "time_origin_ns": int(self.time_origin_ns)}
        head = "# Origin of this run (mlla import, docs/recorded-data.md): t = 0 s is the stamp time_origin_ns.\n"
        if self.origin_lla is not None:
            lat, lon, alt = self.origin_lla
            meta |= {"latitude_deg": lat, "longitude_deg": lon, "altitude_m": alt, "geodetic_origin_from": self.origin_from}
            head += "# G is ENU (WGS 84) about latitude_deg, longitude_deg, altitude_m (ellipsoidal height).\n"
        return head + yaml.safe_dump(meta, sort_keys=False)

    def format(self) -> str:
        """The import summary, one line per stream."""
        ds = self.dataset
        t = ds.imu.t_s
        timing = ImuTiming.of(t)
        lines = [
            f"source            {self.source} ({self.kind})",
            f"time              {t[0]:.3f} .. {t[-1]:.3f} s ({t[-1] - t[0]:.1f} s); t = 0 at stamp {self.time_origin_ns} ns",
            f"imu               {self.imu_from}: {timing.samples} samples at {timing.rate_hz:.1f} Hz (median interval);"
            f" {timing.gaps} gaps over {GAP_FACTOR:g}x it, longest interval {1e3 * timing.longest_dt_s:.1f} ms",
        ]
        if ds.fixes is not None:
            lines.append(
                f"fixes             {self.fixes_from}: {len(ds.fixes)} kept ({_rate_hz([f.t_s for f in ds.fixes]):.2f} Hz);"
                f" dropped {self.fixes_no_fix} (no fix); {self.fixes_default_cov} with unknown covariance"
                f" (sigma {self.fix_sigma_m:g} m assumed)"
            )
        if self.origin_lla is not None:
            lat, lon, alt = self.origin_lla
            lines.append(f"origin            lat {lat:.8f} deg, lon {lon:.8f} deg, alt {alt:.3f} m ({self.origin_from})")
        if ds.vo is not None:
            lines.append(
                f"odometry          {self.vo_from}: {len(ds.vo)} relative poses;"
                f" {self.vo_default_cov} with unknown covariance (default assumed)"
            )
        if (wheel := (ds.streams or {}).get("wheel")) is not None:
            lines.append(
                f"wheel             {self.wheel_from}: {len(wheel.t_s)} samples ({_rate_hz(wheel.t_s):.1f} Hz);"
                f" {self.wheel_default_sigma} with unknown covariance (default sigma assumed)"
            )
        if ds.groundtruth is not None:
            gt = ds.groundtruth
            lines.append(f"ground truth      {self.groundtruth_from}: {len(gt)} poses ({_rate_hz(gt.t_s):.1f} Hz)")
        if self.initial_from is None and ds.fixes:
            lines.append("initial state     none: the estimators align from the first fixes (docs/dataset.md)")
        elif self.initial_from is None:
            lines.append("initial state     none, and no fixes to align from: add an initial_state to meta.yaml before an estimator runs")
        elif ds.initial is None:
            raise ValueError(f"import summary: initial_from is {self.initial_from!r}, but the run has no initial state")
        else:
            lines.append(f"initial state     written, t = {ds.initial.state.t_s:.3f} s, from {self.initial_from}")
        return "\n".join(lines)


def write_imported(imported: Imported, out: str | Path, force: bool = False) -> Path:
    """Write the imported run and its ``origin.yaml`` (atomically, as ``write_dataset``)."""
    return write_dataset(imported.dataset, out, force=force, extra={"origin.yaml": imported.origin_yaml()})
