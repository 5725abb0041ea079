"""ROS 1 (``.bag``) and ROS 2 (directory, ``.db3``, ``.mcap``) bags as a run, read with
``rosbags`` (pure Python, no ROS install). docs/recorded-data.md describes the conventions.

* ``sensor_msgs/Imu`` -> ``imu.csv``: header stamps; ``linear_acceleration`` and
  ``angular_velocity`` rotated into B by ``imu_to_body`` (the quaternion that turns the
  IMU's axes into B: ``v_B = R(q) v_IMU``; B's origin is the IMU's, no lever arm). The
  message's orientation and covariances are not used (a covariance[0] of -1, "this field
  is absent", is an error); the noise model is ``imu_noise``.
* ``sensor_msgs/NavSatFix`` -> ``fixes.csv`` in ENU about ``origin_lla`` (default: the
  first valid fix). ``status.status < 0`` (no fix) is dropped and counted; covariance type
  0 (unknown) gets ``fix_sigma_m`` on every axis and is counted, 1 (approximated) and 3
  (known) are used whole, 2 (diagonal known) by its diagonal. The covariance is ENU about
  the fix (REP-145), taken as ENU about the origin (the two differ by the angle the
  distance subtends at the Earth's centre, 1.6e-4 rad per km).
* ``nav_msgs/Odometry`` -> ``vo.csv``: the relative pose of the child frame (taken as B)
  between messages ``odom_interval_s`` apart, with the covariance that both poses'
  covariances give, taken as independent (see ``relative_pose``).
* ``nav_msgs/Odometry`` -> ``streams/wheel.csv``: ``twist.twist.linear`` (the velocity in
  the child frame, REP-105) rotated into B by ``wheel_to_body`` (``v_B = R(q) v_child``,
  no lever arm: it is taken as the velocity of B's origin), the sigmas from the rotated
  linear block of ``twist.covariance`` (all zero: ``DEFAULT_WHEEL_SIGMAS_MPS``, counted).
  The same topic may also be ``odom``.
* ``geometry_msgs/PoseStamped``, ``TransformStamped`` or ``nav_msgs/Odometry`` ->
  ``groundtruth.tum``, the pose as recorded (it is B in G only if the recorder's frame is
  G: give ``origin_lla`` so that the fixes share it).

Every NaN, time going backwards, unknown covariance type or non-positive-definite covariance
is a DataError naming the bag, the topic, the message and the field.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from itertools import pairwise
from pathlib import Path

import numpy as np
import pymap3d  # geodetic <-> ENU: pure Python and small, where pyproj needs PROJ's data files
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore
from scipy.spatial.transform import Rotation

from mlla_graph import MllaError, data_error
from mlla_graph.config import Config
from mlla_graph.data.importers.common import DEFAULT_IMU_NOISE, Imported, imu_calibration, seconds
from mlla_graph.geometry import skew
from mlla_graph.types import WHEEL_COLUMNS, Dataset, ImuSeries, PositionFix, Stream, Trajectory, VoMeasurement

IMU, FIX, ODOM = "sensor_msgs/msg/Imu", "sensor_msgs/msg/NavSatFix", "nav_msgs/msg/Odometry"
POSE, TRANSFORM = "geometry_msgs/msg/PoseStamped", "geometry_msgs/msg/TransformStamped"
ACCEPTED = {"imu": (IMU,), "fix": (FIX,), "odom": (ODOM,), "wheel": (ODOM,), "groundtruth": (POSE, TRANSFORM, ODOM)}
DEFAULT_FIX_SIGMA_M = 5.0  # fix sigma per axis when a receiver states no covariance (type 0) [m]
# Relative-pose sigmas when the odometry states no covariance (all zero): rotation [rad], translation [m].
DEFAULT_ODOM_SIGMAS = (0.01, 0.1)
# Wheel velocity sigmas along B's x (forward), y, z where the odometry states no twist
# covariance (all zero) [m/s]: forward, 5 % slip at the rover's 1 m/s cruise; sideways and
# up, the no-sideslip, no-jump constraint taken to fail by as much as the wheels slip.
DEFAULT_WHEEL_SIGMAS_MPS = (0.05, 0.05, 0.05)
_QUAT_TOL = 1e-3  # |q| - 1 allowed in a message or an option (then normalised)
_IMU_FIELDS = ("linear_acceleration.x", "linear_acceleration.y", "linear_acceleration.z",
               "angular_velocity.x", "angular_velocity.y", "angular_velocity.z",
               "angular_velocity_covariance", "linear_acceleration_covariance")
_FIX_FIELDS = ("status.status", "latitude", "longitude", "altitude", "position_covariance_type") + ("position_covariance",) * 9
_POSE_FIELDS = ("position.x", "position.y", "position.z", "orientation.x", "orientation.y", "orientation.z", "orientation.w")
_TWIST_FIELDS = ("twist.twist.linear.x", "twist.twist.linear.y", "twist.twist.linear.z") + ("twist.covariance",) * 9
_ODOM_FIELDS = tuple(f"pose.pose.{f}" for f in _POSE_FIELDS) + ("pose.covariance",) * 36 + _TWIST_FIELDS
_TWIST_LINEAR = [0, 1, 2, 6, 7, 8, 12, 13, 14]  # the linear 3x3 block of the ROS 6x6 twist covariance
_ROS_TO_TANGENT = [3, 4, 5, 0, 1, 2]  # ROS pose covariance (x y z, rot x y z) -> GTSAM (rot, trans)


@dataclass(frozen=True)
class BagTopics:
    imu: str
    fix: str | None = None
    odom: str | None = None
    groundtruth: str | None = None
    wheel: str | None = None


@dataclass(frozen=True)
class BagOptions:
    imu_to_body: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)  # x, y, z, w: IMU axes -> B
    gravity_mps2: float = 9.80665  # magnitude; G's gravity is [0, 0, -g]
    fix_sigma_m: float = DEFAULT_FIX_SIGMA_M
    imu_noise: tuple[float, float, float, float] = DEFAULT_IMU_NOISE
    origin_lla: tuple[float, float, float] | None = None  # lat [deg], lon [deg], ellipsoidal height [m]
    odom_interval_s: float = 1.0  # odometry pairs at least this far apart (the simulator's VO keyframes)
    wheel_to_body: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)  # x, y, z, w: wheel odometry's child axes -> B


@dataclass(frozen=True)
class _Topic:
    name: str
    msgtype: str
    stamp_ns: np.ndarray  # (n,) int64
    values: np.ndarray  # (n, k): the row function's columns


def _stamp(msg) -> int:
    s = msg.header.stamp
    return s.sec * 1_000_000_000 + s.nanosec


def _pose(p, q) -> tuple:
    return (p.x, p.y, p.z, q.x, q.y, q.z, q.w)


def _imu_row(m) -> tuple:
    a, w = m.linear_acceleration, m.angular_velocity
    return (a.x, a.y, a.z, w.x, w.y, w.z, m.angular_velocity_covariance[0], m.linear_acceleration_covariance[0])


_ROWS = {
    IMU: _imu_row,
    FIX: lambda m: (m.status.status, m.latitude, m.longitude, m.altitude, m.position_covariance_type, *m.position_covariance),
    ODOM: lambda m: (
        *_pose(m.pose.pose.position, m.pose.pose.orientation), *m.pose.covariance,
        m.twist.twist.linear.x, m.twist.twist.linear.y, m.twist.twist.linear.z, *m.twist.covariance[_TWIST_LINEAR],
    ),
    POSE: lambda m: _pose(m.pose.position, m.pose.orientation),
    TRANSFORM: lambda m: _pose(m.transform.translation, m.transform.rotation),
}


def _error(bag: Path, topic: str, what: str, k: int | None = None, field: str | None = None):
    return data_error(f"{bag}, topic {topic}", what if k is None else f"message {k}: {what}", field=field)


def _unreadable(bag: Path, err: Exception):
    return data_error(bag, f"cannot read the bag ({type(err).__name__}: {' '.join(str(err).split())})")


def _read(bag: Path, wanted: dict[str, str]) -> tuple[str, dict[str, _Topic]]:
    """The bag's kind and the wanted topics (role -> topic name) as arrays, in one pass.
    A damaged bag makes rosbags raise whatever it meets (its own errors, but also
    UnicodeDecodeError, struct.error, ...): every such exception is a DataError here."""
    try:
        reader = AnyReader([bag], default_typestore=get_typestore(Stores.ROS2_HUMBLE))
        reader.open()
    except Exception as err:
        raise _unreadable(bag, err) from None
    try:
        info = reader.topics
        types = {}
        for role, topic in wanted.items():
            if topic not in info:
                raise _error(bag, topic, f"not in the bag (its topics: {', '.join(sorted(info)) or 'none'})")
            msgtype = info[topic].msgtype
            if msgtype not in ACCEPTED[role]:
                raise _error(bag, topic, f"is {msgtype}, expected {' or '.join(ACCEPTED[role])} for --{role}")
            types[topic] = msgtype
        rows: dict[str, tuple[list, list]] = {t: ([], []) for t in types}
        for conn, _, raw in reader.messages(connections=[c for c in reader.connections if c.topic in types]):
            msg = reader.deserialize(raw, conn.msgtype)
            stamps, values = rows[conn.topic]
            stamps.append(_stamp(msg))
            values.append(_ROWS[conn.msgtype](msg))
    except MllaError:
        raise
    except Exception as err:
        raise _unreadable(bag, err) from None
    finally:
        reader.close()
    out = {}
    for topic, (stamps, values) in rows.items():
        if not stamps:
            raise _error(bag, topic, "has no messages")
        out[topic] = _Topic(topic, types[topic], np.array(stamps, dtype=np.int64), np.array(values, dtype=float))
    return ("ROS 2 bag" if reader.is2 else "ROS 1 bag"), out


def _require_finite(bag: Path, t: _Topic, cols: slice, fields: tuple[str, ...], rows: np.ndarray | None = None) -> None:
    """DataError at the first non-finite value among ``cols`` (of ``rows``, default all)."""
    idx = np.arange(len(t.values)) if rows is None else rows
    bad = np.argwhere(~np.isfinite(t.values[idx, cols]))
    if len(bad):
        k, j = bad[0]
        raise _error(bag, t.name, f"{t.values[idx[k], cols][j]} is not finite", int(idx[k]), fields[cols][j])


def _require_increasing(bag: Path, t: _Topic, strict: bool = True, rows: np.ndarray | None = None) -> None:
    idx = np.arange(len(t.stamp_ns)) if rows is None else rows
    dt = np.diff(t.stamp_ns[idx])
    bad = np.flatnonzero(dt <= 0 if strict else dt < 0)
    if len(bad):
        k = idx[bad[0] + 1]
        raise _error(bag, t.name, f"time goes backwards or repeats ({t.stamp_ns[k]} ns after {t.stamp_ns[idx[bad[0]]]} ns)",
                     int(k), "header.stamp")


def _unit_quaternions(bag: Path, t: _Topic, cols: slice, field: str) -> np.ndarray:
    q = t.values[:, cols]
    norm = np.linalg.norm(q, axis=1)
    bad = np.flatnonzero(np.abs(norm - 1.0) > _QUAT_TOL)
    if len(bad):
        raise _error(bag, t.name, f"quaternion norm {norm[bad[0]]:.6g}, expected 1", int(bad[0]), field)
    return q / norm[:, None]


def _imu(bag: Path, t: _Topic, origin_ns: int, R_ItoB: np.ndarray) -> ImuSeries:
    _require_finite(bag, t, slice(0, 6), _IMU_FIELDS)
    for col in (6, 7):
        absent = np.flatnonzero(t.values[:, col] == -1.0)
        if len(absent):
            raise _error(bag, t.name, "covariance[0] = -1: the message has no such measurement", int(absent[0]), _IMU_FIELDS[col])
    _require_increasing(bag, t)
    if len(t.stamp_ns) < 2:
        raise _error(bag, t.name, "needs at least 2 messages")
    v = t.values
    return ImuSeries(t_s=seconds(t.stamp_ns, origin_ns), accel_mps2=v[:, 0:3] @ R_ItoB.T, gyro_radps=v[:, 3:6] @ R_ItoB.T)


def _fix_covariances(bag: Path, t: _Topic, rows: np.ndarray, sigma_m: float) -> np.ndarray:
    """(n, 3, 3) ENU covariances of the kept messages ``rows`` by their covariance type."""
    kind = t.values[rows, 4]
    bad = np.flatnonzero(~np.isin(kind, (0, 1, 2, 3)))
    if len(bad):
        raise _error(bag, t.name, f"{kind[bad[0]]:g} is not 0, 1, 2 or 3", int(rows[bad[0]]), "position_covariance_type")
    stated = rows[kind > 0]
    _require_finite(bag, t, slice(5, 14), _FIX_FIELDS, stated)
    C = t.values[rows, 5:14].reshape(-1, 3, 3)
    C = 0.5 * (C + C.transpose(0, 2, 1))
    C[kind == 2] *= np.eye(3)
    C[kind == 0] = sigma_m**2 * np.eye(3)
    not_pd = np.flatnonzero(np.linalg.eigvalsh(C)[:, 0] <= 0)
    if len(not_pd):
        raise _error(bag, t.name, "covariance is not positive definite", int(rows[not_pd[0]]), "position_covariance")
    return C


def _fixes(bag: Path, t: _Topic, origin_ns: int, opts: BagOptions):
    """(fixes, no-fix count, default-covariance count, origin (lat, lon, alt), where it came from)."""
    rows = np.flatnonzero(t.values[:, 0] >= 0)
    if not len(rows):
        raise _error(bag, t.name, f"no valid fix on {t.name}: all {len(t.values)} messages have status < 0 (no fix)")
    _require_finite(bag, t, slice(1, 4), _FIX_FIELDS, rows)
    _require_increasing(bag, t, strict=False, rows=rows)
    cov = _fix_covariances(bag, t, rows, opts.fix_sigma_m)
    lla = t.values[rows, 1:4]
    if opts.origin_lla is None:
        origin, origin_from = tuple(float(x) for x in lla[0]), f"first valid fix on {t.name}"
    else:
        origin, origin_from = tuple(float(x) for x in opts.origin_lla), "given"
    e, n, u = pymap3d.geodetic2enu(lla[:, 0], lla[:, 1], lla[:, 2], *origin)
    p = np.column_stack([e, n, u])
    times = seconds(t.stamp_ns[rows], origin_ns)
    fixes = [PositionFix(t_s=float(tk), p_BinG_m=pk, cov_m2=ck) for tk, pk, ck in zip(times, p, cov)]
    return fixes, len(t.values) - len(rows), int(np.count_nonzero(t.values[rows, 4] == 0)), origin, origin_from


def relative_pose(R0, p0, cov0, R1, p1, cov1) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The pose of frame 1 in frame 0 (R01, p01) and its 6x6 covariance over GTSAM's Pose3
    tangent [rotation, translation], perturbation on the right (``VoMeasurement.cov``).

    ``cov0``, ``cov1`` are ROS pose covariances: ``(x, y, z, rot x, rot y, rot z)`` about the
    parent frame's fixed axes, i.e. ``p = p^ + dp``, ``R = Exp(dtheta) R^``; in B's tangent
    that is ``xi = (R^T dtheta, R^T dp)``. With ``T0^-1 T1 = T01 Exp(xi1 - Ad(T01^-1) xi0)``
    and the two errors independent, ``cov = S1 + Ad S0 Ad^T``. Independence overstates
    the relative error of an integrating odometry whose covariances are correlated, which
    weighs it less, never more, than it deserves."""
    R01, p01 = R0.T @ R1, R0.T @ (p1 - p0)

    def body(R, cov):
        A = np.kron(np.eye(2), R.T)
        c = cov[np.ix_(_ROS_TO_TANGENT, _ROS_TO_TANGENT)]
        return A @ c @ A.T

    Rt = R01.T
    ad = np.block([[Rt, np.zeros((3, 3))], [skew(-Rt @ p01) @ Rt, Rt]])
    return R01, p01, body(R1, cov1) + ad @ body(R0, cov0) @ ad.T


def _odometry(bag: Path, t: _Topic, origin_ns: int, interval_s: float) -> tuple[list[VoMeasurement], int]:
    """Relative poses between messages at least ``interval_s`` apart, and how many got the
    default covariance (both poses' covariances all zero)."""
    _require_finite(bag, t, slice(0, 43), _ODOM_FIELDS)
    _require_increasing(bag, t)
    q = _unit_quaternions(bag, t, slice(3, 7), "pose.pose.orientation")
    R, p, cov = Rotation.from_quat(q).as_matrix(), t.values[:, 0:3], t.values[:, 7:43].reshape(-1, 6, 6)
    times = seconds(t.stamp_ns, origin_ns)
    keys = [0]
    for k in range(1, len(times)):
        if times[k] >= times[keys[-1]] + interval_s - 1e-9:
            keys.append(k)
    rot, trans = DEFAULT_ODOM_SIGMAS
    default = np.diag([rot**2] * 3 + [trans**2] * 3)
    out, n_default = [], 0
    for i, j in pairwise(keys):
        R01, p01, c = relative_pose(R[i], p[i], cov[i], R[j], p[j], cov[j])
        if not c.any():
            c, n_default = default, n_default + 1
        elif np.linalg.eigvalsh(c)[0] <= 0:
            raise _error(
                bag, t.name, f"the relative pose from message {i} has a covariance that is not positive definite", j, "pose.covariance"
            )
        q01 = Rotation.from_matrix(R01).as_quat(canonical=True)
        out.append(VoMeasurement(t0_s=float(times[i]), t1_s=float(times[j]), q_B1toB0=q01, p_B1inB0_m=p01, cov=c))
    if not out:
        raise _error(bag, t.name, f"no two messages {interval_s} s apart: no relative pose")
    return out, n_default


def _wheel(bag: Path, t: _Topic, origin_ns: int, R_WtoB: np.ndarray) -> tuple[Stream, int]:
    """The twists' linear velocities in B (``v_B = R v_W``) with the sigmas of
    ``R C R^T``, and how many got the default sigmas (their linear block all zero)."""
    _require_finite(bag, t, slice(43, 55), _ODOM_FIELDS)
    _require_increasing(bag, t)
    C = t.values[:, 46:55].reshape(-1, 3, 3)
    C = 0.5 * (C + C.transpose(0, 2, 1))
    stated = C.any(axis=(1, 2))
    not_pd = np.flatnonzero(stated & (np.linalg.eigvalsh(C)[:, 0] <= 0))
    if len(not_pd):
        raise _error(bag, t.name, "the linear block of the covariance is not positive definite", int(not_pd[0]), "twist.covariance")
    var_B = np.einsum("ij,njk,ik->ni", R_WtoB, C, R_WtoB)  # diag(R C R^T)
    sigma = np.where(stated[:, None], np.sqrt(var_B), DEFAULT_WHEEL_SIGMAS_MPS)
    values = np.column_stack([seconds(t.stamp_ns, origin_ns), t.values[:, 43:46] @ R_WtoB.T, sigma])
    return Stream(WHEEL_COLUMNS, values), int(np.count_nonzero(~stated))


def _groundtruth(bag: Path, t: _Topic, origin_ns: int) -> Trajectory:
    fields = _ODOM_FIELDS if t.msgtype == ODOM else _POSE_FIELDS
    _require_finite(bag, t, slice(0, 7), fields)
    _require_increasing(bag, t)
    q = _unit_quaternions(bag, t, slice(3, 7), fields[3].rsplit(".", 1)[0])
    return Trajectory(t_s=seconds(t.stamp_ns, origin_ns), p_BinG_m=t.values[:, 0:3].copy(), q_BtoG=q)


def _rotation(option: str, value: tuple[float, ...]) -> np.ndarray:
    """The rotation matrix of an option's quaternion x, y, z, w (normalised)."""
    q = np.asarray(value, dtype=float)
    if q.shape != (4,) or not np.all(np.isfinite(q)) or abs(np.linalg.norm(q) - 1.0) > _QUAT_TOL:
        raise MllaError(f"{option} {tuple(value)}: expected a unit quaternion x, y, z, w")
    return Rotation.from_quat(q / np.linalg.norm(q)).as_matrix()


def _check(opts: BagOptions) -> tuple[np.ndarray, np.ndarray]:
    """Validate the options; return R_ItoB and R_WtoB (the wheel odometry's child axes -> B)."""
    for name, value in (("gravity", opts.gravity_mps2), ("fix sigma", opts.fix_sigma_m), ("odometry interval", opts.odom_interval_s)):
        if not (math.isfinite(value) and value > 0):
            raise MllaError(f"{name} {value}: must be positive and finite")
    if opts.origin_lla is not None and not (len(opts.origin_lla) == 3 and all(map(math.isfinite, opts.origin_lla))):
        raise MllaError(f"origin {tuple(opts.origin_lla)}: expected finite latitude, longitude, altitude")
    return _rotation("imu-to-body", opts.imu_to_body), _rotation("wheel-to-body", opts.wheel_to_body)


def read_bag(bag: str | Path, topics: BagTopics, options: BagOptions = BagOptions()) -> Imported:
    """The bag's topics as a run (module doc). Times count from the first IMU stamp. Raises
    MllaError for bad options, DataError naming the bag, topic, message and field."""
    bag = Path(bag)
    R_ItoB, R_WtoB = _check(options)
    kind, data = _read(bag, {r: getattr(topics, r) for r in ACCEPTED if getattr(topics, r) is not None})
    origin_ns = int(data[topics.imu].stamp_ns[0])
    imu = _imu(bag, data[topics.imu], origin_ns, R_ItoB)
    fixes = vo = gt = origin = origin_from = streams = None
    no_fix = default_cov = vo_default = wheel_default = 0
    if topics.fix is not None:
        fixes, no_fix, default_cov, origin, origin_from = _fixes(bag, data[topics.fix], origin_ns, options)
    if topics.odom is not None:
        vo, vo_default = _odometry(bag, data[topics.odom], origin_ns, options.odom_interval_s)
    if topics.wheel is not None:
        wheel, wheel_default = _wheel(bag, data[topics.wheel], origin_ns, R_WtoB)
        streams = {"wheel": wheel}
    if topics.groundtruth is not None:
        gt = _groundtruth(bag, data[topics.groundtruth], origin_ns)
    ds = Dataset(
        seed=None, config=Config(), gravity_G=np.array([0.0, 0.0, -options.gravity_mps2]), camera=None, stereo=None,
        imu_calibration=imu_calibration(imu.t_s, options.imu_noise), initial=None, imu=imu, groundtruth=gt,
        vo=vo, fixes=fixes, streams=streams,
    )
    return Imported(
        dataset=ds, source=bag, kind=kind, time_origin_ns=origin_ns, imu_from=topics.imu,
        fixes_from=topics.fix, fixes_no_fix=no_fix, fixes_default_cov=default_cov, fix_sigma_m=options.fix_sigma_m,
        origin_lla=origin, origin_from=origin_from, vo_from=topics.odom, vo_default_cov=vo_default,
        wheel_from=topics.wheel, wheel_default_sigma=wheel_default, groundtruth_from=topics.groundtruth,
    )
