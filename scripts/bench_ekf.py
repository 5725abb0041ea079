"""Benchmark: real-time factor of the EKF on the paper traverse (one core), without MLLA,
with MLLA at its default rate and on every frame, and the share of the matcher.

    .venv/bin/python scripts/bench_ekf.py [--seed S] [--repeat N]

Prints a markdown table and replaces the "## EKF" section of BENCHMARKS.md.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from benchlib import machine_line, replace_section  # noqa: E402

from mlla_graph.config import Config  # noqa: E402
from mlla_graph.estimators.ekf import run_ekf  # noqa: E402
from mlla_graph.eval.metrics import result_metrics  # noqa: E402
from mlla_graph.mlla.matcher import Matcher  # noqa: E402
from mlla_graph.sim.scenario import simulate  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    cfg = Config()
    ds = simulate(cfg, args.seed).dataset
    duration = float(ds.imu.t_s[-1] - ds.imu.t_s[0])

    # Time spent inside the matcher, measured by wrapping its entry point for this benchmark.
    spent = [0.0]
    match_frame = Matcher.match_frame

    def timed(self, *a, **k):
        t0 = time.perf_counter()
        try:
            return match_frame(self, *a, **k)
        finally:
            spent[0] += time.perf_counter() - t0

    Matcher.match_frame = timed
    rows = ["| mode | runtime [s] (best of %d) | real-time factor | matcher [s] | filter without matcher: real-time factor "
            "| RMSE [m] | NEES pos |" % args.repeat, "|---|---|---|---|---|---|---|"]
    # Every frame, with the inflation the config's fix_sigma_scale documents for it.
    every_frame = cfg.model_copy(
        update={"sources": cfg.sources.model_copy(update={"mlla": cfg.sources.mlla.model_copy(update={"rate_hz": None, "sigma_scale": 2.5})})}
    )
    modes = (
        ("VINS (IMU + VO)", cfg, False),
        (f"VINS + MLLA, default (frames matched at {cfg.sources.mlla.rate_hz:g} Hz)", cfg, True),
        (f"VINS + MLLA, every frame ({cfg.camera.frame_rate_hz:g} Hz, fix sigma x2.5)", every_frame, True),
    )
    for name, mode_cfg, mlla in modes:
        best, best_matcher, res = float("inf"), 0.0, None
        for _ in range(args.repeat):
            spent[0] = 0.0
            res = run_ekf(ds, mode_cfg, use_mlla=mlla)
            if res.runtime_s < best:
                best, best_matcher = res.runtime_s, spent[0]
        m = result_metrics(res, ds.groundtruth, ds.groundtruth_nav, duration)
        rows.append(
            f"| {name} | {best:.2f} | {duration / best:.0f}x | {best_matcher:.2f} "
            f"| {duration / (best - best_matcher):.0f}x | {m['rmse_pos_m']:.3f} | {m['nees_pos_mean']:.2f} |"
        )
    rows.append("| target | | >= 200x | | | | |")
    table = "\n".join(rows)
    print(table)
    replace_section("EKF", f"Command: `python scripts/bench_ekf.py --seed {args.seed}`  \nMachine: {machine_line()}; one BLAS "
                    f"thread; traverse {duration:.0f} s, {len(ds.frames)} frames\n\n{table}\n")


if __name__ == "__main__":
    main()
