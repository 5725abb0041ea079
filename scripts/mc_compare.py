"""Monte Carlo comparison of the estimators (the paper's Table 3): RMSE over seeds, NEES
consistency against the 95 % chi-square interval.

    .venv/bin/python scripts/mc_compare.py [--seeds 20] [--first-seed 0] [--workers 2]
        [--estimators ekf-nocal ekf ekf+mlla graph-nocal graph-nocal+mlla-relative graph ...]
        [--config C] [--title T]

Prints a markdown table and replaces the section "## T" of RESULTS.md.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from benchlib import RESULTS, machine_line, replace_section  # noqa: E402

from mlla_graph.config import load_config  # noqa: E402
from mlla_graph.eval.montecarlo import ESTIMATORS, run_monte_carlo, summarize  # noqa: E402

# The paper's VINS and SLAM estimate no odometry calibration: their rows are the -nocal ones.
PAPER = {"ekf-nocal": 12.01, "ekf+mlla": 0.41, "graph-nocal": 6.06, "graph-nocal+mlla-relative": 3.53}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--first-seed", type=int, default=0)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--estimators", nargs="+", default=["ekf-nocal", "ekf", "ekf+mlla", "graph-nocal", "graph-nocal+mlla-relative", "graph",
                             "graph+mlla-relative", "graph+mlla-absolute"],
                    choices=sorted(ESTIMATORS))
    ap.add_argument("--config")
    ap.add_argument("--title", default="Table 3: VINS/SLAM vs. + MLLA")
    args = ap.parse_args()
    cfg = load_config(args.config)
    seeds = list(range(args.first_seed, args.first_seed + args.seeds))
    t0 = time.perf_counter()
    table = summarize(run_monte_carlo(cfg, seeds, args.estimators, workers=args.workers))
    wall = time.perf_counter() - t0
    rows = [
        "| estimator | runs | RMSE pos [m] mean ± std | paper [m] | RMSE ori [deg] | NEES pos (95 % interval, time inside) | NEES ori | false fixes accepted | real-time factor |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for name, r in table.items():
        npos, nori = r["nees_pos"], r["nees_ori"]
        rows.append(
            f"| {name} | {r['runs']} | {r['rmse_pos_m_mean']:.3f} ± {r['rmse_pos_m_std']:.3f} | {PAPER.get(name, '-')} "
            f"| {r['rmse_ori_deg_mean']:.3f} | {npos.mean:.2f} ([{npos.lower:.2f}, {npos.upper:.2f}], {100 * npos.fraction_inside:.0f} %) "
            f"| {nori.mean:.2f} ({100 * nori.fraction_inside:.0f} %) | {r['false_fixes_accepted_mean']:.0f} | {r['realtime_factor_mean']:.0f}x |"
        )
    body = "\n".join(rows)
    print(body)
    cmd = f"python scripts/mc_compare.py --seeds {args.seeds} --first-seed {args.first_seed} --workers {args.workers} --estimators {' '.join(args.estimators)}"
    if args.config:
        cmd += f" --config {args.config}"
    replace_section(
        args.title,
        f"Command: `{cmd}`  \nMachine: {machine_line()}; wall time {wall:.0f} s\n\n{body}\n",
        path=RESULTS,
    )


if __name__ == "__main__":
    main()
