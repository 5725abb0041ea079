"""Benchmark: wall time and peak memory to simulate the paper traverse, and to write it;
the time to render its camera images (the image detector's input).

    .venv/bin/python scripts/bench_sim.py [--config C] [--seed S] [--repeat N]

Prints a markdown table and replaces the "## Simulator" section of BENCHMARKS.md.
"""

from __future__ import annotations

import argparse
import resource
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from benchlib import machine_line, replace_section  # noqa: E402

import numpy as np  # noqa: E402

from mlla_graph.config import load_config  # noqa: E402
from mlla_graph.data.dataset import write_dataset  # noqa: E402
from mlla_graph.data.summary import summarize  # noqa: E402
from mlla_graph.geometry import quat_to_matrix  # noqa: E402
from mlla_graph.sim.render import Renderer  # noqa: E402
from mlla_graph.sim.scenario import simulate  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    cfg = load_config(args.config)

    times = []
    for _ in range(args.repeat):
        t0 = time.perf_counter()
        sim = simulate(cfg, args.seed)
        times.append(time.perf_counter() - t0)
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        write_dataset(sim.dataset, Path(tmp) / "run")
        t_write = time.perf_counter() - t0
        size_mb = sum(f.stat().st_size for f in (Path(tmp) / "run").iterdir()) / 1e6
    tracemalloc.start()
    simulate(cfg, args.seed)
    peak_mb = tracemalloc.get_traced_memory()[1] / 1e6
    tracemalloc.stop()

    ds = sim.dataset
    t0 = time.perf_counter()
    renderer = Renderer(sim.scene, ds.camera, cfg.render, np.random.default_rng(0))
    t_raster = time.perf_counter() - t0
    frame_s = []
    for k in np.linspace(0, len(ds.groundtruth) - 1, 10).astype(int):
        t0 = time.perf_counter()
        renderer.render(quat_to_matrix(ds.groundtruth.q_BtoG[k]), ds.groundtruth.p_BinG_m[k], np.random.default_rng(k))
        frame_s.append(time.perf_counter() - t0)

    s = summarize(ds)
    table = "\n".join(
        [
            "| quantity | value |",
            "|---|---|",
            f"| simulate, best of {args.repeat} | {min(times):.2f} s (median {sorted(times)[len(times) // 2]:.2f} s) |",
            f"| write run directory | {t_write:.2f} s, {size_mb:.1f} MB |",
            f"| peak traced memory (tracemalloc) | {peak_mb:.0f} MB |",
            f"| max resident set size of the process | {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MB |",
            f"| traverse | {s.path_length_m:.1f} m in {s.duration_s:.1f} s, {s.imu_samples} IMU samples |",
            f"| landmarks | {s.true_craters} craters, {s.true_rocks} rocks; map {s.map_craters} + {s.map_rocks} |",
            f"| frames | {s.frames}, {s.detections_per_frame:.1f} detections/frame ({s.full_view_detections_per_frame:.1f} full view) |",
            f"| render: shading raster of the scene | {t_raster:.1f} s |",
            f"| render: one {ds.camera.width_px} x {ds.camera.height_px} frame, median of 10 along the traverse | {np.median(frame_s):.2f} s |",
            "| target | simulate < 10 s |",
        ]
    )
    print(table)
    cmd = "python scripts/bench_sim.py" + (f" --config {args.config}" if args.config else "") + f" --seed {args.seed}"
    replace_section("Simulator", f"Command: `{cmd}`  \nMachine: {machine_line()}\n\n{table}\n")


if __name__ == "__main__":
    main()
