"""GTSAM's recorded KITTI car traverse (IMU + GPS, shipped in the gtsam wheel's ``Data``
folder, the data of its ``IMUKittiExampleGPS.py``) as a ``Dataset``.

* ``KittiEquivBiasedImu.txt``: ``Time dt accelX accelY accelZ omegaX omegaY omegaZ``, space
  separated, ~100 Hz at irregular intervals; body x forward, y left, z up (the specific
  force reads +9.8 on z at rest). The ``dt`` column is the time since the previous sample
  and is not used: the times are. The IMU starts at the first sample after the file's last
  gap over ``max_imu_gap_s`` (the file has one, 1.92 s after its first sample).
* ``KittiEquivBiasedImu_metadata.txt``: the IMU noise. ``AccelerometerSigma`` and
  ``GyroscopeSigma`` are continuous white-noise densities; the bias sigmas are per IMU
  sample (the example multiplies them by the square root of the sample count), so their
  random-walk densities are ``sigma * sqrt(rate)`` with ``rate = 1 / AverageDeltaT``.
  The body-to-IMU pose must be the identity (the example requires it too).
* ``KittiGps_converted.txt``: ``Time,X,Y,Z`` in a local metric frame, 1 Hz; every fix
  becomes an external ``PositionFix`` with covariance ``fix_sigma_m^2 I``.

Gravity is ``[0, 0, -9.8]`` m/s^2 (the example's 9.8, z up). The run has no camera, no
ground truth and no initial state (``estimators.alignment`` finds one).
"""

from __future__ import annotations

import math
from pathlib import Path

import gtsam
import numpy as np

from mlla_graph import DataError, data_error
from mlla_graph.config import Config
from mlla_graph.data.csvio import read_table, require_increasing
from mlla_graph.types import Dataset, ImuCalibration, ImuSeries, PositionFix

IMU_FILE, META_FILE, GPS_FILE = "KittiEquivBiasedImu.txt", "KittiEquivBiasedImu_metadata.txt", "KittiGps_converted.txt"
IMU_COLUMNS = ["Time", "dt", "accelX", "accelY", "accelZ", "omegaX", "omegaY", "omegaZ"]
META_COLUMNS = [
    "BodyPtx", "BodyPty", "BodyPtz", "BodyPrx", "BodyPry", "BodyPrz", "AccelerometerSigma", "GyroscopeSigma",
    "IntegrationSigma", "AccelerometerBiasSigma", "GyroscopeBiasSigma", "AverageDeltaT",
]
GPS_COLUMNS = ["Time", "X", "Y", "Z"]
GRAVITY_MPS2 = 9.8


def kitti_data_dir() -> Path:
    """The gtsam wheel's example data folder."""
    try:
        return Path(gtsam.findExampleDataFile(GPS_FILE)).parent
    except (FileNotFoundError, RuntimeError, ValueError) as err:
        raise DataError(f"{GPS_FILE}: not found among gtsam's example data ({err})") from None


def _calibration(path: Path) -> ImuCalibration:
    meta = read_table(path, META_COLUMNS, delimiter=" ")
    if len(meta["AverageDeltaT"]) != 1:
        raise data_error(path, f"expected one line of values, found {len(meta['AverageDeltaT'])}")
    m = {k: float(v[0]) for k, v in meta.items()}
    for key in META_COLUMNS[:6]:
        if m[key] != 0.0:
            raise data_error(path, "the body-to-IMU pose must be the identity (IMU = body frame)", line=2, field=key)
    for key in ("AccelerometerSigma", "GyroscopeSigma", "AccelerometerBiasSigma", "GyroscopeBiasSigma", "AverageDeltaT"):
        if m[key] <= 0:
            raise data_error(path, "must be positive", line=2, field=key)
    rate = 1.0 / m["AverageDeltaT"]
    return ImuCalibration(
        rate_hz=rate,
        accel_noise_density=m["AccelerometerSigma"],
        gyro_noise_density=m["GyroscopeSigma"],
        accel_bias_random_walk=m["AccelerometerBiasSigma"] * math.sqrt(rate),
        gyro_bias_random_walk=m["GyroscopeBiasSigma"] * math.sqrt(rate),
    )


def _imu(path: Path, max_gap_s: float) -> ImuSeries:
    t = read_table(path, IMU_COLUMNS, delimiter=" ")
    require_increasing(path, t["Time"], field="Time")
    gaps = np.flatnonzero(np.diff(t["Time"]) > max_gap_s)
    start = int(gaps[-1]) + 1 if len(gaps) else 0
    if len(t["Time"]) - start < 2:
        raise data_error(path, f"fewer than 2 samples after the last gap over {max_gap_s} s")
    return ImuSeries(
        t_s=t["Time"][start:],
        accel_mps2=np.column_stack([t["accelX"], t["accelY"], t["accelZ"]])[start:],
        gyro_radps=np.column_stack([t["omegaX"], t["omegaY"], t["omegaZ"]])[start:],
    )


def _fixes(path: Path, sigma_m: float) -> list[PositionFix]:
    g = read_table(path, GPS_COLUMNS)
    require_increasing(path, g["Time"], field="Time")
    if not len(g["Time"]):
        raise data_error(path, "no fixes")
    cov = sigma_m**2 * np.eye(3)
    return [
        PositionFix(t_s=float(t), p_BinG_m=np.array([x, y, z]), cov_m2=cov.copy(), source="external")
        for t, x, y, z in zip(g["Time"], g["X"], g["Y"], g["Z"])
    ]


def load_kitti(data_dir: str | Path | None = None, fix_sigma_m: float = 0.3, max_imu_gap_s: float = 0.1) -> Dataset:
    """The KITTI run (module doc) from ``data_dir`` (default: gtsam's example data).
    Raises DataError naming the file, line and field of a missing or malformed input."""
    if not (fix_sigma_m > 0 and math.isfinite(fix_sigma_m)):
        raise DataError(f"fix sigma {fix_sigma_m} m: must be positive and finite")
    folder = Path(data_dir) if data_dir is not None else kitti_data_dir()
    for name in (IMU_FILE, META_FILE, GPS_FILE):
        if not (folder / name).is_file():
            raise DataError(f"{folder / name}: missing (the KITTI run needs {IMU_FILE}, {META_FILE} and {GPS_FILE})")
    return Dataset(
        seed=None,
        config=Config(),
        gravity_G=np.array([0.0, 0.0, -GRAVITY_MPS2]),
        camera=None,
        stereo=None,
        imu_calibration=_calibration(folder / META_FILE),
        initial=None,
        imu=_imu(folder / IMU_FILE, max_imu_gap_s),
        fixes=_fixes(folder / GPS_FILE, fix_sigma_m),
    )
