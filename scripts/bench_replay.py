"""Replay benchmark: every estimator and the plain GTSAM reference loop on runs where every
other GNSS fix is given and the rest are held out for scoring (the horizontal error at
the held-out times, against the truth in simulation and against the held-out fixes on
real data).

    .venv/bin/python scripts/bench_replay.py [--seeds 20] [--workers 2] [--no-kitti]

Cases on configs/vehicle_gnss.yaml: clean, 5 % multipath outliers of 5-30 m, a 60 s GNSS
outage (200-260 s, whose dead-reckoned stretch also checks the IMU model's consistency),
and GTSAM's KITTI drive (real data, one run). Writes the section "Replay: vehicle + GNSS"
of RESULTS.md and "Replay" of BENCHMARKS.md.
"""

from __future__ import annotations

import argparse
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from benchlib import RESULTS, ROOT, machine_line, replace_section  # noqa: E402

import numpy as np  # noqa: E402
import yaml  # noqa: E402
from scipy.stats import chi2  # noqa: E402

from mlla_graph.config import Config, config_from_dict  # noqa: E402
from mlla_graph.estimators.alignment import ensure_initial  # noqa: E402
from mlla_graph.estimators.ekf import run_ekf  # noqa: E402
from mlla_graph.estimators.graph import run_batch, run_online  # noqa: E402
from mlla_graph.estimators.graph.reference import run_reference  # noqa: E402
from mlla_graph.eval.heldout import score_heldout, split_fixes  # noqa: E402
from mlla_graph.eval.metrics import nees, position_errors, scored_part  # noqa: E402
from mlla_graph.eval.montecarlo import consistency  # noqa: E402

CASES = {
    "clean": {},
    "5 % outliers": {"gnss": {"outlier_fraction": 0.05}},
    "60 s outage": {"gnss": {"outages": [[200.0, 60.0]]}},
}
OUTAGE = (200.0, 260.0)


def _gnc(cfg: Config) -> Config:
    return cfg.model_copy(update={"graph": cfg.graph.model_copy(update={"batch_robust": "gnc"})})


ESTIMATORS = {
    "reference (plain iSAM2 + GPSFactor)": lambda ds, cfg: run_reference(ds),
    "mlla ekf": lambda ds, cfg: run_ekf(ds, cfg, use_mlla=False),
    "mlla online": lambda ds, cfg: run_online(ds, cfg, "off"),
    "mlla smooth (Huber)": lambda ds, cfg: run_batch(ds, cfg, "off"),
    "mlla smooth (GNC)": lambda ds, cfg: run_batch(ds, _gnc(cfg), "off"),
}
REFERENCE = next(iter(ESTIMATORS))


def case_config(name: str) -> Config:
    data = yaml.safe_load((ROOT / "configs" / "vehicle_gnss.yaml").read_text())
    for key, value in CASES[name].items():
        data[key] = {**data.get(key, {}), **value}
    return config_from_dict(data)


def run_case_seed(case: str, seed: int) -> dict:
    from mlla_graph.sim.scenario import simulate

    cfg = case_config(case)
    full = simulate(cfg, seed).dataset
    given, held = split_fixes(full)
    duration = float(full.imu.t_s[-1] - full.imu.t_s[0])
    out = {}
    for name, run in ESTIMATORS.items():
        res = run(given, cfg)
        score = score_heldout(res.trajectory, held, truth=full.groundtruth)
        res, _ = scored_part(res, full.groundtruth)
        e = nees(position_errors(res, full.groundtruth), res.cov_pos)
        out[name] = {
            "rmse": score["rmse_m"], "max": score["max_m"], "t": res.trajectory.t_s, "nees": e,
            "rtf": duration / res.runtime_s, "reacq": res.health.get("n_reacquisitions", 0),
            "refused": sum(not f.accepted for f in res.fixes), "n_fixes": len(res.fixes),
        }
    return out


def kitti_rows() -> list[str]:
    from mlla_graph.data.gtsam_kitti import load_kitti as kitti_dataset

    ds, _ = ensure_initial(kitti_dataset())
    given, held = split_fixes(ds)
    cfg = Config(gravity_mps2=tuple(ds.gravity_G))
    rows = []
    for name, run in ESTIMATORS.items():
        t0 = time.perf_counter()
        res = run(given, cfg)
        s = score_heldout(res.trajectory, held)
        rows.append(
            f"| {name} | {s['rmse_m']:.2f} | {s['p50_m']:.2f} | {s['max_m']:.2f} | {sum(f.accepted for f in res.fixes)} / "
            f"{len(res.fixes)} | {time.perf_counter() - t0:.1f} |"
        )
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--no-kitti", action="store_true")
    args = ap.parse_args()
    t0 = time.perf_counter()
    jobs = [(c, s) for c in CASES for s in range(args.seeds)]
    with ProcessPoolExecutor(max_workers=args.workers) as pool:
        done = list(pool.map(run_case_seed, *zip(*jobs)))
    by_case = {c: [d for (cc, _), d in zip(jobs, done) if cc == c] for c in CASES}
    lo, hi = chi2.ppf([0.025, 0.975], 3 * args.seeds) / args.seeds
    rows = [
        "| case | estimator | held-out RMSE [m] (mean over seeds) | / reference | worst max [m] | NEES pos (time inside) "
        "| refused fixes | re-acquisitions |",
        "|---|---|---|---|---|---|---|---|",
    ]
    bench = ["| estimator | real-time factor (mean, clean) |", "|---|---|"]
    outage_rows = ["| estimator | NEES pos over the outage (200-260 s) | its 95 % interval |", "|---|---|---|"]
    for case, runs in by_case.items():
        ref = np.mean([r[REFERENCE]["rmse"] for r in runs])
        for name in ESTIMATORS:
            rm = np.mean([r[name]["rmse"] for r in runs])
            c = consistency([r[name]["nees"] for r in runs], 3)
            rows.append(
                f"| {case} | {name} | {rm:.3f} | {rm / ref:.2f} | {max(r[name]['max'] for r in runs):.2f} "
                f"| {c.mean:.2f} ({100 * c.fraction_inside:.0f} %) | {np.mean([r[name]['refused'] for r in runs]):.1f} "
                f"/ {runs[0][name]['n_fixes']} | {np.mean([r[name]['reacq'] for r in runs]):.2f} |"
            )
            if case == "clean":
                bench.append(f"| {name} | {np.mean([r[name]['rtf'] for r in runs]):.0f}x |")
            if case == "60 s outage":
                inside = [r[name]["nees"][(r[name]["t"] > OUTAGE[0]) & (r[name]["t"] < OUTAGE[1])] for r in runs]
                n = min(len(x) for x in inside)
                avg = np.mean([x[:n] for x in inside], axis=0)
                outage_rows.append(f"| {name} | {avg.mean():.2f} ({100 * np.mean((avg >= lo) & (avg <= hi)):.0f} % inside) | [{lo:.2f}, {hi:.2f}] |")
    wall = time.perf_counter() - t0
    body = [
        f"Command: `python scripts/bench_replay.py --seeds {args.seeds} --workers {args.workers}`  ",
        f"Machine: {machine_line()}; wall time {wall:.0f} s. Vehicle + GNSS scenario (configs/vehicle_gnss.yaml, seeds "
        f"0-{args.seeds - 1}), every other fix given, the horizontal error at the held-out fix times against the truth. "
        f"NEES: position, 3 dof, run-averaged over {args.seeds} runs, 95 % interval [{lo:.2f}, {hi:.2f}].",
        "",
        *rows,
        "",
        "The IMU model over the dead-reckoned stretch of the outage case:",
        "",
        *outage_rows,
    ]
    if not args.no_kitti:
        body += [
            "",
            "Real data: GTSAM's KITTI drive (shipped in the gtsam wheel, `mlla_graph/data/gtsam_kitti.py`; 100 Hz IMU, "
            "1 Hz GNSS stated at 0.3 m, aligned from the data), every other fix given, scored against the held-out fixes:",
            "",
            "| estimator | held-out RMSE [m] | p50 [m] | max [m] | fixes accepted | runtime [s] |",
            "|---|---|---|---|---|---|",
            *kitti_rows(),
        ]
    text = "\n".join(body)
    print(text)
    replace_section("Replay: vehicle + GNSS", text + "\n", path=RESULTS)
    replace_section(
        "Replay",
        f"Command: `python scripts/bench_replay.py --seeds {args.seeds} --workers {args.workers}`  \nMachine: {machine_line()}; "
        f"480 s vehicle runs, {len(ESTIMATORS)} estimators\n\n" + "\n".join(bench) + "\n",
    )


if __name__ == "__main__":
    main()
