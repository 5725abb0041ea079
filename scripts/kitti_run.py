"""Write GTSAM's recorded KITTI drive (IMU + GPS, shipped in the gtsam wheel) as a run
directory (docs/dataset.md), for the estimators and scripts/gtsam_reference.py.

    .venv/bin/python scripts/kitti_run.py --out runs/kitti [--fix-sigma 0.3] [--force]

See mlla_graph/data/gtsam_kitti.py for what is read and how. The run has no camera, no
ground truth and no initial_state: the estimators find one from the first fixes.
Input errors end with one line on stderr and exit status 2.
"""

from __future__ import annotations

import argparse
import sys

from mlla_graph import MllaError


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", required=True, help="run directory to write")
    p.add_argument("--fix-sigma", type=float, default=0.3, help="GPS sigma per axis [m] (default 0.3)")
    p.add_argument("--force", action="store_true", help="replace an existing run directory")
    args = p.parse_args(argv)
    from mlla_graph.data.dataset import write_dataset
    from mlla_graph.data.gtsam_kitti import load_kitti
    from mlla_graph.data.summary import summarize

    try:
        ds = load_kitti(fix_sigma_m=args.fix_sigma)
        out = write_dataset(ds, args.out, force=args.force)
    except MllaError as err:
        print(f"kitti_run: error: {err}", file=sys.stderr)
        return 2
    print(f"run written to {out} (GTSAM's KITTI IMU + GPS, fix sigma {args.fix_sigma} m)")
    print(summarize(ds).format())
    return 0


if __name__ == "__main__":
    sys.exit(main())
