"""Map-error sensitivity (the paper's §4.1, Fig. 16): RMSE over seeds while the isotropic
map error sigma_map (simulated and assumed alike) goes from 0.1 m to 3.0 m.

    .venv/bin/python scripts/mc_map_error.py [--seeds 3] [--workers 2]
        [--sigmas 0.1 0.25 0.5 1.0 1.5 2.0 3.0] [--estimators ekf+mlla graph+mlla-absolute]

Prints a markdown table and replaces the section "## Map-error sensitivity" of RESULTS.md.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from benchlib import RESULTS, machine_line, replace_section  # noqa: E402

from mlla_graph.config import Config  # noqa: E402
from mlla_graph.eval.montecarlo import ESTIMATORS, run_monte_carlo, summarize  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--sigmas", type=float, nargs="+", default=[0.1, 0.25, 0.5, 1.0, 1.5, 2.0, 3.0])
    ap.add_argument("--estimators", nargs="+", default=["ekf+mlla", "graph+mlla-absolute"], choices=sorted(ESTIMATORS))
    args = ap.parse_args()
    t0 = time.perf_counter()
    rows = ["| sigma_map [m] | " + " | ".join(f"{e} RMSE [m]" for e in args.estimators) + " |",
            "|---|" + "---|" * len(args.estimators)]
    for sigma in args.sigmas:
        cfg = Config.model_validate({"orbital_map": {"sigma_m": [sigma] * 3, "rho_xy": 0.0}})
        table = summarize(run_monte_carlo(cfg, list(range(args.seeds)), args.estimators, workers=args.workers))
        rows.append(f"| {sigma:g} | " + " | ".join(
            f"{table[e]['rmse_pos_m_mean']:.3f} ± {table[e]['rmse_pos_m_std']:.3f}" for e in args.estimators) + " |")
        print(rows[-1], flush=True)
    body = "\n".join(rows)
    cmd = (f"python scripts/mc_map_error.py --seeds {args.seeds} --workers {args.workers} --sigmas "
           f"{' '.join(f'{s:g}' for s in args.sigmas)} --estimators {' '.join(args.estimators)}")
    replace_section(
        "Map-error sensitivity",
        f"Command: `{cmd}`  \nMachine: {machine_line()}; wall time {time.perf_counter() - t0:.0f} s. Isotropic "
        "map error (rho_xy = 0), the same sigma simulated and assumed by the matcher and the estimators.\n\n" + body + "\n",
        path=RESULTS,
    )


if __name__ == "__main__":
    main()
