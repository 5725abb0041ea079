"""The GTSAM reference baseline (mlla_graph/estimators/graph/reference.py: iSAM2, CombinedImuFactor
between fix keyframes, GPSFactor at each fix) over a run, with the same outputs as the
estimator commands (trajectory.tum, covariance.csv, metrics.json).

    .venv/bin/python scripts/gtsam_reference.py RUN --out DIR [--force]

Without an initial_state in the run, one is found from its first fixes (printed).
Input errors end with one line on stderr and exit status 2.
"""

from __future__ import annotations

import argparse
import sys

from mlla_graph import MllaError, one_blas_thread

one_blas_thread()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("dataset", help="run directory (see docs/dataset.md)")
    p.add_argument("--out", required=True, help="output directory: trajectory.tum, covariance.csv, metrics.json")
    p.add_argument("--force", action="store_true", help="replace an existing output directory")
    args = p.parse_args(argv)
    args.config = None  # the reference reads nothing from the estimator config
    from mlla_graph.cli.main import run_estimator
    from mlla_graph.estimators.graph.reference import run_reference

    try:
        run_estimator(args, lambda ds, cfg: run_reference(ds))
    except MllaError as err:
        print(f"gtsam_reference: error: {err}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
