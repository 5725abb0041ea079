"""Write ROS 1 / ROS 2 bags with rosbags' own writers, for the import tests and
scripts/bench_import.py: message builders per type, and a run (Dataset) as a bag."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pymap3d
from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import Writer as Writer2
from rosbags.typesys import Stores, get_typestore

EPOCH_NS = 1_700_000_000_123_456_789  # a recorder's clock: stamps since 1970
ORIGIN_LLA = (47.3769, 8.5417, 408.0)  # geodetic origin of the simulated G [deg, deg, m]


class Messages:
    """Message builders of one ROS version's typestore (ROS 1 headers carry ``seq``)."""

    def __init__(self, version: int):
        self.version = version
        self.ts = get_typestore(Stores.ROS1_NOETIC if version == 1 else Stores.ROS2_HUMBLE)
        self.T = self.ts.types

    def header(self, ns: int, frame: str):
        stamp = self.T["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)
        extra = {"seq": 0} if self.version == 1 else {}
        return self.T["std_msgs/msg/Header"](stamp=stamp, frame_id=frame, **extra)

    def _v(self, v):
        return self.T["geometry_msgs/msg/Vector3"](x=float(v[0]), y=float(v[1]), z=float(v[2]))

    def _q(self, q):
        return self.T["geometry_msgs/msg/Quaternion"](x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3]))

    def imu(self, ns: int, accel, gyro):
        z9 = np.zeros(9)
        return self.T["sensor_msgs/msg/Imu"](
            header=self.header(ns, "imu"), orientation=self._q([0, 0, 0, 1]), orientation_covariance=z9,
            angular_velocity=self._v(gyro), angular_velocity_covariance=z9,
            linear_acceleration=self._v(accel), linear_acceleration_covariance=z9,
        )

    def fix(self, ns: int, lla, cov, status: int = 0, cov_type: int = 2):
        st = self.T["sensor_msgs/msg/NavSatStatus"](status=status, service=1)
        return self.T["sensor_msgs/msg/NavSatFix"](
            header=self.header(ns, "gps"), status=st, latitude=float(lla[0]), longitude=float(lla[1]),
            altitude=float(lla[2]), position_covariance=np.asarray(cov, dtype=float).ravel(), position_covariance_type=cov_type,
        )

    def _pose(self, p, q):
        P = self.T["geometry_msgs/msg/Point"](x=float(p[0]), y=float(p[1]), z=float(p[2]))
        return self.T["geometry_msgs/msg/Pose"](position=P, orientation=self._q(q))

    def pose(self, ns: int, p, q):
        return self.T["geometry_msgs/msg/PoseStamped"](header=self.header(ns, "map"), pose=self._pose(p, q))

    def transform(self, ns: int, p, q):
        tf = self.T["geometry_msgs/msg/Transform"](translation=self._v(p), rotation=self._q(q))
        return self.T["geometry_msgs/msg/TransformStamped"](header=self.header(ns, "map"), child_frame_id="base_link", transform=tf)

    def odometry(self, ns: int, p, q, cov, linear=(0.0, 0.0, 0.0), angular=(0.0, 0.0, 0.0), twist_cov=None):
        """``twist_cov``: the 6x6 twist covariance (default zero, none stated)."""
        pwc = self.T["geometry_msgs/msg/PoseWithCovariance"](pose=self._pose(p, q), covariance=np.asarray(cov, dtype=float).ravel())
        tw = self.T["geometry_msgs/msg/Twist"](linear=self._v(linear), angular=self._v(angular))
        tc = np.zeros(36) if twist_cov is None else np.asarray(twist_cov, dtype=float).ravel()
        twc = self.T["geometry_msgs/msg/TwistWithCovariance"](twist=tw, covariance=tc)
        return self.T["nav_msgs/msg/Odometry"](header=self.header(ns, "odom"), child_frame_id="base_link", pose=pwc, twist=twc)


def write_bag(path: Path, version: int, streams: dict[str, list[tuple[int, object]]]) -> Path:
    """Write ``{topic: [(log time ns, message), ...]}`` as a ROS ``version`` bag (ROS 1:
    ``path`` is the .bag file, ROS 2: a directory with a .db3), messages in log-time order."""
    m = Messages(version)
    writer = Writer1(path) if version == 1 else Writer2(path, version=9)
    serialize = m.ts.serialize_ros1 if version == 1 else m.ts.serialize_cdr
    with writer as w:
        conns = {topic: w.add_connection(topic, msgs[0][1].__msgtype__, typestore=m.ts) for topic, msgs in streams.items()}
        events = sorted((ns, k, topic, i) for k, (topic, msgs) in enumerate(streams.items()) for i, (ns, _) in enumerate(msgs))
        for ns, _, topic, i in events:
            msg = streams[topic][i][1]
            w.write(conns[topic], ns, serialize(msg, msg.__msgtype__))
    return path


def stamps_ns(t_s: np.ndarray) -> np.ndarray:
    """Run times [s] as a recorder's integer stamps."""
    return EPOCH_NS + np.round(np.asarray(t_s) * 1e9).astype(np.int64)


def still_imu(m: Messages, t_s: np.ndarray) -> list:
    """An IMU at rest (gravity up, a slow yaw rate) at the run times ``t_s``, as a bag stream."""
    return [(int(n), m.imu(int(n), [0.0, 0.0, 9.8], [0.0, 0.0, 0.01])) for n in stamps_ns(t_s)]


def run_streams(ds, version: int, R_BtoI: np.ndarray | None = None, cov_type: int = 2) -> dict[str, list]:
    """A simulated run (IMU, ENU fixes about ORIGIN_LLA, ground truth) as bag streams on
    /imu, /fix and /groundtruth; the IMU's axes are ``R_BtoI`` B's (default: B's own)."""
    m = Messages(version)
    imu, R_BtoI = ds.imu, np.eye(3) if R_BtoI is None else R_BtoI
    a, w = imu.accel_mps2 @ R_BtoI.T, imu.gyro_radps @ R_BtoI.T
    streams = {"/imu": [(int(ns), m.imu(int(ns), a[k], w[k])) for k, ns in enumerate(stamps_ns(imu.t_s))]}
    p = np.array([f.p_BinG_m for f in ds.fixes])
    lat, lon, alt = pymap3d.enu2geodetic(p[:, 0], p[:, 1], p[:, 2], *ORIGIN_LLA)
    streams["/fix"] = [
        (int(ns), m.fix(int(ns), (lat[k], lon[k], alt[k]), ds.fixes[k].cov_m2, cov_type=cov_type))
        for k, ns in enumerate(stamps_ns([f.t_s for f in ds.fixes]))
    ]
    gt = ds.groundtruth
    streams["/groundtruth"] = [(int(ns), m.pose(int(ns), gt.p_BinG_m[k], gt.q_BtoG[k])) for k, ns in enumerate(stamps_ns(gt.t_s))]
    return streams
