"""``mlla montecarlo``, ``mlla sweep``, ``mlla report`` and ``mlla compare``: parse -> config ->
library (``eval.experiments``, ``eval.report``, ``eval.compare``)."""

from __future__ import annotations

import argparse
import os
import sys
import time

from mlla_graph import ConfigError


def _progress(done: int, total: int):
    from tqdm import tqdm

    return tqdm(total=total, initial=done, unit="run", desc="runs", file=sys.stderr, dynamic_ncols=True)


def _run(args: argparse.Namespace, sweep) -> None:
    from mlla_graph.config import load_config
    from mlla_graph.eval.experiments import DEFAULT_ESTIMATORS, run_campaign

    if args.runs < 1:
        raise ConfigError(f"--runs: expected at least 1, got {args.runs}")
    cfg = load_config(args.config)
    seeds = list(range(args.first_seed, args.first_seed + args.runs))
    t0 = time.perf_counter()
    res = run_campaign(
        cfg, args.out, seeds, args.estimators or DEFAULT_ESTIMATORS, sweep=sweep, workers=args.workers, scheduler=args.scheduler,
        crb=not args.no_crb, progress=_progress,
    )
    print(f"{res.tasks_run} task(s) run, {res.tasks_skipped} already stored, in {time.perf_counter() - t0:.1f} s: "
          f"{res.store_path}")


def _cmd_montecarlo(args: argparse.Namespace) -> None:
    _run(args, None)


def _parse_values(text: str) -> list[float]:
    try:
        values = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise ConfigError(f"--values: expected comma-separated numbers, got '{text}'") from None
    if not values:
        raise ConfigError("--values: no value given")
    return values


def _cmd_sweep(args: argparse.Namespace) -> None:
    _run(args, (args.param, _parse_values(args.values)))


def _cmd_report(args: argparse.Namespace) -> None:
    from mlla_graph.eval.report import write_report

    files = write_report(args.dir, args.out)
    print(f"{files.table}, {files.timing}; figures: {', '.join(str(p) for p in files.figures)}")


def _cmd_compare(args: argparse.Namespace) -> None:
    from mlla_graph.eval.compare import paired, paired_table

    print(paired_table(paired(args.a, args.b), ", ".join(args.a), ", ".join(args.b)), end="")


def _campaign_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", help="YAML config file (default: the paper scenario)")
    p.add_argument("--runs", type=int, required=True, help="number of seeds")
    p.add_argument("--first-seed", type=int, default=0, help="first seed (default 0)")
    p.add_argument("--estimators", nargs="+", metavar="E",
                   help="estimators (default: the paper's VINS and SLAM baselines ekf-nocal, graph-nocal, "
                   "graph-nocal+mlla-relative and ekf+mlla, graph+mlla-relative, graph+mlla-absolute)")
    p.add_argument("--out", required=True, help="campaign directory: results.sqlite (rerun: finished runs are skipped)")
    p.add_argument("--workers", type=int, default=os.cpu_count() or 1, help="local worker processes (default: the cores)")
    p.add_argument("--scheduler", metavar="ADDRESS", help="Dask scheduler (tcp://HOST:PORT) to run the tasks on instead")
    p.add_argument("--no-crb", action="store_true", help="skip the Cramer-Rao bound of each run")


def add_commands(sub) -> None:
    """Add the Monte Carlo commands to the ``mlla`` subparsers."""
    mc = sub.add_parser("montecarlo", help="Monte Carlo over seeds into DIR/results.sqlite (the paper's Table 3)")
    _campaign_args(mc)
    mc.set_defaults(func=_cmd_montecarlo)

    sw = sub.add_parser("sweep", help="Monte Carlo at each value of one numeric config key (the paper's Fig. 16)")
    _campaign_args(sw)
    sw.add_argument("--param", required=True, metavar="KEY", help="dotted config key, e.g. orbital_map.sigma_m (vectors: every axis)")
    sw.add_argument("--values", required=True, metavar="V1,V2,...", help="comma-separated values of the key")
    sw.set_defaults(func=_cmd_sweep)

    rp = sub.add_parser("report", help="table.md, timing.md and figures of a campaign directory")
    rp.add_argument("dir", help="campaign directory with results.sqlite")
    rp.add_argument("--out", help="directory for the figures (default: DIR)")
    rp.set_defaults(func=_cmd_report)

    cp = sub.add_parser("compare", help="two campaigns paired by seed: B's RMSE less A's, its mean and standard error")
    cp.add_argument("--a", nargs="+", required=True, metavar="DIR", help="campaign directories of A (the baseline), their runs together")
    cp.add_argument("--b", nargs="+", required=True, metavar="DIR", help="campaign directories of B, their runs together")
    cp.set_defaults(func=_cmd_compare)
