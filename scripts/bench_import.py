"""Benchmark: `mlla import bag` on a 10-minute drive, 200 Hz IMU and 1 Hz GNSS fixes, as a
ROS 2 (sqlite3) and a ROS 1 bag written here with rosbags' own writers.

    .venv/bin/python scripts/bench_import.py [--minutes 10] [--repeat 3]

Times the import (reading and converting the bag, writing the run directory), best and
median of ``--repeat``; prints a markdown table and replaces the "## Import" section of
BENCHMARKS.md. Target: < 10 s per bag.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from benchlib import ROOT, machine_line, replace_section  # noqa: E402

sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402
import pymap3d  # noqa: E402

from mlla_graph.data.importers import BagTopics, read_bag, write_imported  # noqa: E402
from tests.bags import ORIGIN_LLA, Messages, stamps_ns, write_bag  # noqa: E402

IMU_HZ, FIX_HZ = 200.0, 1.0


def drive_streams(version: int, minutes: float) -> dict[str, list]:
    """A car on a 200 m circle at 10 m/s: IMU (noisy, 200 Hz) and fixes (1 Hz, 0.5 m)."""
    rng = np.random.default_rng(0)
    m = Messages(version)
    t = np.arange(0.0, 60.0 * minutes, 1.0 / IMU_HZ)
    accel = np.array([0.0, 0.5, 9.80665]) + 1e-2 * rng.standard_normal((len(t), 3))
    gyro = np.array([0.0, 0.0, 0.05]) + 1e-3 * rng.standard_normal((len(t), 3))
    imu = [(int(n), m.imu(int(n), accel[k], gyro[k])) for k, n in enumerate(stamps_ns(t))]
    tf = np.arange(0.0, 60.0 * minutes, 1.0 / FIX_HZ)
    lat, lon, alt = pymap3d.enu2geodetic(200 * np.cos(0.05 * tf), 200 * np.sin(0.05 * tf), 0 * tf, *ORIGIN_LLA)
    cov = np.diag([0.25, 0.25, 1.0])
    fixes = [(int(n), m.fix(int(n), (lat[k], lon[k], alt[k]), cov)) for k, n in enumerate(stamps_ns(tf))]
    return {"/imu": imu, "/fix": fixes}


def _size_mb(path: Path) -> float:
    files = [path] if path.is_file() else list(path.rglob("*"))
    return sum(f.stat().st_size for f in files if f.is_file()) / 1e6


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for version, name in ((2, "drive_ros2"), (1, "drive.bag")):
            streams = drive_streams(version, args.minutes)
            t0 = time.perf_counter()
            bag = write_bag(Path(tmp) / name, version, streams)
            t_write = time.perf_counter() - t0
            del streams
            times = []
            for k in range(args.repeat):
                t0 = time.perf_counter()
                imported = read_bag(bag, BagTopics(imu="/imu", fix="/fix"))
                write_imported(imported, Path(tmp) / f"run{version}-{k}")
                times.append(time.perf_counter() - t0)
            ds = imported.dataset
            rows.append(
                f"| ROS {version} ({_size_mb(bag):.0f} MB) | {len(ds.imu)} + {len(ds.fixes)} | {t_write:.1f} s"
                f" | {min(times):.2f} s (median {sorted(times)[len(times) // 2]:.2f} s) |"
            )
    table = "\n".join(
        [
            f"{args.minutes:g}-minute drive, IMU {IMU_HZ:g} Hz and NavSatFix {FIX_HZ:g} Hz (`sensor_msgs/Imu`, `sensor_msgs/NavSatFix`).",
            "",
            f"| bag | IMU + fix messages | writing the bag (rosbags) | `mlla import bag` (read, convert, write the run), best of {args.repeat} |",
            "|---|---|---|---|",
            *rows,
            "",
            "Target: < 10 s per bag.",
        ]
    )
    print(table)
    cmd = "python scripts/bench_import.py" + (f" --minutes {args.minutes:g}" if args.minutes != 10 else "")
    replace_section("Import", f"Command: `{cmd}`  \nMachine: {machine_line()}\n\n{table}\n")


if __name__ == "__main__":
    main()
