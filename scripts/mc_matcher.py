"""Matcher accuracy on the simulated paper scenario: recall and precision by stereo range
from the true pose, with a 10 m (3 sigma) prior, and the precision-recall trade of the
ambiguity ratio and the unmapped test.

    .venv/bin/python scripts/mc_matcher.py [--seeds 3] [--every 5] [--workers 2]

Every ``every``-th 5 Hz frame of each seed is matched (frames next to each other repeat
nearly the same detections). Prints markdown tables and replaces the section
"## Matcher accuracy" of RESULTS.md.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from functools import partial, reduce
from operator import add
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from benchlib import RESULTS, machine_line, replace_section  # noqa: E402

import numpy as np  # noqa: E402

from mlla_graph.config import Config  # noqa: E402
from mlla_graph.eval.matching import match_from_truth, match_statistics, range_table, scenario_from_dataset  # noqa: E402
from mlla_graph.sim.scenario import simulate  # noqa: E402

EDGES_M = [0.0, 20.0, 35.0, 50.0, 75.0, 100.0, 125.0, 150.0, math.inf]
TIGHT_M = 0.01  # "true pose": position sigma [m]
LOOSE_M, LOOSE_ATT_DEG = 10.0 / 3.0, (0.05, 0.05, 0.2)  # the 3-sigma 10 m prior and its attitude sigma
SWEEP = [(ratio, unmapped) for unmapped in (True, False) for ratio in (1.0, 1.5, 2.0, 3.0, 5.0)]


def one_seed(seed: int, every: int) -> dict:
    sc = scenario_from_dataset(simulate(Config(), seed).dataset, every=every)
    ids = sc.landmarks_map.id
    tight = match_from_truth(sc, TIGHT_M, None, seed=1)
    loose = match_from_truth(sc, LOOSE_M, np.radians(LOOSE_ATT_DEG), seed=2)
    return {
        "bins": [st for *_, st in range_table(tight, ids, EDGES_M)],
        "tight": match_statistics(tight, ids),
        "near": match_statistics(tight, ids, max_range_m=50.0),
        "loose": match_statistics(loose, ids),
        "sweep": [
            match_statistics(match_from_truth(sc, TIGHT_M, None, seed=1, ambiguity_ratio=r, unmapped_test=u), ids)
            for r, u in SWEEP
        ],
    }


def _pct(x: float) -> str:
    return "-" if math.isnan(x) else f"{100 * x:.1f} %"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--every", type=int, default=5)
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    if args.seeds < 1 or args.every < 1 or args.workers < 1:
        ap.error("--seeds, --every and --workers must be positive")
    t0 = time.perf_counter()
    with ProcessPoolExecutor(max_workers=args.workers) as pool:
        runs = list(pool.map(partial(one_seed, every=args.every), range(args.seeds)))
    total = {k: reduce(add, (r[k] for r in runs)) for k in ("tight", "near", "loose")}
    bins = [reduce(add, col) for col in zip(*(r["bins"] for r in runs))]
    sweep = [reduce(add, col) for col in zip(*(r["sweep"] for r in runs))]

    lines = [
        "| prior | full-view mapped | recall | within 50 m | precision | absent rejected |",
        "|---|---|---|---|---|---|",
        f"| true pose (sigma {TIGHT_M} m) | {total['tight'].n_mapped} | {_pct(total['tight'].recall)} | "
        f"{_pct(total['near'].recall)} | {_pct(total['tight'].precision)} | {_pct(total['tight'].absent_rejection_rate)} |",
        f"| 3 sigma = 10 m, attitude sigma {'/'.join(f'{a:g}' for a in LOOSE_ATT_DEG)} deg | {total['loose'].n_mapped} | "
        f"{_pct(total['loose'].recall)} | | {_pct(total['loose'].precision)} | {_pct(total['loose'].absent_rejection_rate)} |",
        "",
        "True pose, by raw stereo range (sigma_Z = Z^2 / 2f: 0.36 m at 20 m, 2.3 m at 50 m, 9 m at 100 m):",
        "",
        "| range [m] | full-view mapped | recall | precision | rejections of all detections |",
        "|---|---|---|---|---|",
    ]
    for (lo, hi), st in zip(zip(EDGES_M, EDGES_M[1:]), bins):
        reasons = ", ".join(f"{k} {v}" for k, v in sorted(st.reasons.items(), key=lambda kv: -kv[1]) if k != "partial")
        lines.append(f"| {lo:g}-{hi:g} | {st.n_mapped} | {_pct(st.recall)} | {_pct(st.precision)} | {reasons} |")
    lines += [
        "",
        "True pose, the ambiguity ratio (best / the other candidates' likelihoods summed) and the unmapped test:",
        "",
        "| ambiguity_ratio | unmapped_test | recall | precision | absent rejected |",
        "|---|---|---|---|---|",
    ]
    for (ratio, unmapped), st in zip(SWEEP, sweep):
        lines.append(f"| {ratio:g} | {'on' if unmapped else 'off'} | {_pct(st.recall)} | {_pct(st.precision)} | "
                     f"{_pct(st.absent_rejection_rate)} |")
    body = "\n".join(lines)
    print(body)
    cmd = f"python scripts/mc_matcher.py --seeds {args.seeds} --every {args.every} --workers {args.workers}"
    replace_section(
        "Matcher accuracy",
        f"Command: `{cmd}`  \nMachine: {machine_line()}; wall time {time.perf_counter() - t0:.0f} s. Seeds 0-{args.seeds - 1} "
        f"of the paper scenario, every {args.every}th frame, counts summed over the seeds. Recall: full-view detections of "
        "mapped landmarks matched to the right landmark; precision: of all matches.\n\n" + body + "\n",
        path=RESULTS,
    )


if __name__ == "__main__":
    main()
