"""A EuRoC MAV (ASL format) folder as a run.

* ``mav0/imu0/data.csv``: ``timestamp [ns], w_RS_S_x, _y, _z [rad/s], a_RS_S_x, _y, _z [m/s^2]``
  -> ``imu.csv``. B is EuRoC's IMU frame S as it is: it is not x forward / z up (on the
  MAV the IMU's x points up), which the estimators do not need when the start is given.
* ``mav0/imu0/sensor.yaml`` (YAML behind a ``%YAML:1.0`` line, stripped): the noise
  densities, random walks and ``rate_hz``; its ``T_BS`` must be the identity (IMU = body).
* ``mav0/state_groundtruth_estimate0/data.csv``: ``timestamp, p_RS_R (m), q_RS (w x y z),
  v_RS_R (m/s), b_w_RS_S (rad/s), b_a_RS_S (m/s^2)``, the pose of S in the gravity-aligned
  world R (z up) -> ``groundtruth.tum`` and ``groundtruth_nav.csv``; G is R.

Gravity 9.81 m/s^2. EuRoC has no GNSS, so the start cannot be aligned from fixes: the run's
``initial_state`` is the ground truth at its first sample within the IMU's span (pose,
velocity and biases) with the sigmas of ``INITIAL_SIGMAS``. The start is then known, as in
a simulated run: such a run is for replay and evaluation of the estimators, not a test of
their alignment.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import yaml

from mlla_graph import DataError, data_error
from mlla_graph.config import Config
from mlla_graph.data.importers.common import Imported, seconds
from mlla_graph.types import Dataset, ImuCalibration, ImuSeries, InitialState, NavState, Trajectory

GRAVITY_MPS2 = 9.81
IMU_CSV, SENSOR_YAML = Path("mav0/imu0/data.csv"), Path("mav0/imu0/sensor.yaml")
GT_CSV = Path("mav0/state_groundtruth_estimate0/data.csv")
IMU_COLUMNS = ["timestamp"] + [f"{q}_RS_S_{a}" for q in "wa" for a in "xyz"]
GT_COLUMNS = (
    ["timestamp"] + [f"p_RS_R_{a}" for a in "xyz"] + [f"q_RS_{a}" for a in "wxyz"] + [f"v_RS_R_{a}" for a in "xyz"]
    + [f"b_w_RS_S_{a}" for a in "xyz"] + [f"b_a_RS_S_{a}" for a in "xyz"]
)
# The start's sigmas (the ground truth is mm- and sub-degree-accurate; its bias columns are
# an estimator's): attitude [rad] about G's axes, position [m], velocity [m/s], gyro bias
# [rad/s], accelerometer bias [m/s^2].
INITIAL_SIGMAS = {"att": 0.005, "pos": 0.01, "vel": 0.02, "bias_gyro": 1e-3, "bias_accel": 0.05}
_SENSOR_KEYS = {
    "accel_noise_density": "accelerometer_noise_density",
    "gyro_noise_density": "gyroscope_noise_density",
    "accel_bias_random_walk": "accelerometer_random_walk",
    "gyro_bias_random_walk": "gyroscope_random_walk",
    "rate_hz": "rate_hz",
}


def _name(header: str) -> str:
    """``'#timestamp [ns]'`` -> ``'timestamp'``, ``' q_RS_w []'`` -> ``'q_RS_w'``."""
    return header.strip().lstrip("#").split("[")[0].strip()


def _read_csv(path: Path, columns: list[str]) -> tuple[np.ndarray, np.ndarray]:
    """(timestamps [int ns], the other columns (n, k)) of an ASL csv whose header names
    ``columns``; DataError naming the line and field of the first bad value."""
    try:
        lines = path.read_text().splitlines()
    except OSError as err:
        raise data_error(path, f"cannot read: {err.strerror}") from None
    except UnicodeDecodeError:
        raise data_error(path, "not a text file") from None
    if not lines or [_name(h) for h in lines[0].split(",")] != columns:
        raise data_error(path, f"expected the header {', '.join(columns)}", line=1)
    stamps, values = np.empty(len(lines) - 1, dtype=np.int64), np.empty((len(lines) - 1, len(columns) - 1))
    for i, line in enumerate(lines[1:]):
        fields = line.split(",")
        if len(fields) != len(columns):
            raise data_error(path, f"expected {len(columns)} fields, found {len(fields)}", line=i + 2)
        try:
            stamps[i] = int(fields[0])
        except ValueError:
            raise data_error(path, f"'{fields[0].strip()}' is not a whole number of ns", line=i + 2, field=columns[0]) from None
        for j, text in enumerate(fields[1:]):
            try:
                x = float(text)
            except ValueError:
                raise data_error(path, f"'{text.strip()}' is not a number", line=i + 2, field=columns[j + 1]) from None
            if not math.isfinite(x):
                raise data_error(path, f"value {text.strip()} is not finite", line=i + 2, field=columns[j + 1])
            values[i, j] = x
    bad = np.flatnonzero(np.diff(stamps) <= 0)
    if len(bad):
        raise data_error(path, "time goes backwards or repeats", line=int(bad[0]) + 3, field=columns[0])
    if len(stamps) < 2:
        raise data_error(path, "needs at least 2 samples")
    return stamps, values


def _calibration(path: Path) -> ImuCalibration:
    try:
        text = path.read_text()
    except OSError as err:
        raise data_error(path, f"cannot read: {err.strerror}") from None
    body = "\n".join("" if line.startswith("%YAML") else line for line in text.splitlines())  # keep line numbers
    try:
        data = yaml.safe_load(body)
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        raise data_error(path, f"invalid YAML: {getattr(err, 'problem', err)}", line=mark.line + 1 if mark else None) from None
    if not isinstance(data, dict):
        raise data_error(path, "expected a mapping")
    t_bs = data.get("T_BS")
    if t_bs is not None:
        try:
            m = np.asarray(t_bs.get("data") if isinstance(t_bs, dict) else t_bs, dtype=float).ravel()
        except (TypeError, ValueError):
            m = np.zeros(0)
        if m.shape != (16,) or not np.allclose(m, np.eye(4).ravel()):
            raise data_error(path, "must be the 4x4 identity (the IMU is the body frame)", field="T_BS")
    values = {}
    for ours, theirs in _SENSOR_KEYS.items():
        x = data.get(theirs)
        if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x) or x < 0 or (theirs == "rate_hz" and x == 0):
            raise data_error(path, f"expected a finite number >= 0 (> 0 for the rate), got {x!r}", field=theirs)
        values[ours] = float(x)
    return ImuCalibration(**values)


def _initial(path: Path, gt: Trajectory, nav: np.ndarray, imu_t: np.ndarray) -> InitialState:
    """The ground truth at its first sample within the IMU's span, with INITIAL_SIGMAS."""
    inside = np.flatnonzero((gt.t_s >= imu_t[0]) & (gt.t_s < imu_t[-1]))
    if not len(inside):
        raise data_error(path, "no ground truth within the IMU's time span: no initial state")
    k = int(inside[0])
    s = INITIAL_SIGMAS
    state = NavState(t_s=float(gt.t_s[k]), q_BtoG=gt.q_BtoG[k], p_BinG_m=gt.p_BinG_m[k], v_BinG_mps=nav[k, 1:4],
                     bias_gyro_radps=nav[k, 4:7], bias_accel_mps2=nav[k, 7:10])
    return InitialState(state, np.full(3, s["att"]), np.full(3, s["pos"]), np.full(3, s["vel"]),
                        np.full(3, s["bias_gyro"]), np.full(3, s["bias_accel"]))


def read_euroc(folder: str | Path) -> Imported:
    """The EuRoC folder (the one holding ``mav0/``) as a run (module doc); times count from
    the first IMU stamp. DataError names the file, line and field of a bad input."""
    folder = Path(folder)
    for rel in (IMU_CSV, SENSOR_YAML, GT_CSV):
        if not (folder / rel).is_file():
            raise DataError(f"{folder / rel}: missing (a EuRoC import needs {IMU_CSV}, {SENSOR_YAML} and {GT_CSV})")
    imu_ns, imu_v = _read_csv(folder / IMU_CSV, IMU_COLUMNS)
    origin_ns = int(imu_ns[0])
    imu = ImuSeries(t_s=seconds(imu_ns, origin_ns), accel_mps2=imu_v[:, 3:6], gyro_radps=imu_v[:, 0:3])
    gt_ns, g = _read_csv(folder / GT_CSV, GT_COLUMNS)
    q = g[:, [4, 5, 6, 3]]  # w x y z -> x y z w
    norm = np.linalg.norm(q, axis=1)
    bad = np.flatnonzero(np.abs(norm - 1.0) > 1e-3)
    if len(bad):
        raise data_error(folder / GT_CSV, f"quaternion norm {norm[bad[0]]:.6g}, expected 1", line=int(bad[0]) + 2, field="q_RS_w")
    t_gt = seconds(gt_ns, origin_ns)
    gt = Trajectory(t_s=t_gt, p_BinG_m=g[:, 0:3], q_BtoG=q / norm[:, None], v_BinG_mps=g[:, 7:10])
    nav = np.column_stack([t_gt, g[:, 7:16]])
    ds = Dataset(
        seed=None, config=Config(), gravity_G=np.array([0.0, 0.0, -GRAVITY_MPS2]), camera=None, stereo=None,
        imu_calibration=_calibration(folder / SENSOR_YAML), initial=_initial(folder / GT_CSV, gt, nav, imu.t_s), imu=imu,
        groundtruth=gt, groundtruth_nav=nav,
    )
    return Imported(
        dataset=ds, source=folder, kind="EuRoC folder", time_origin_ns=origin_ns, imu_from=str(IMU_CSV),
        groundtruth_from=str(GT_CSV), initial_from=f"the ground truth's first pose ({GT_CSV}; replay and evaluation: the start is known)",
    )
