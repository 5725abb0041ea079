"""``mlla`` command line. Each command: parse -> config -> call the library. Input errors
(MllaError) become one line on stderr and exit status 2."""

from __future__ import annotations

import argparse
import logging
import sys

from mlla_graph import MllaError, __version__, one_blas_thread

one_blas_thread()


def _cmd_config_show(args: argparse.Namespace) -> None:
    from mlla_graph.config import dump_config, load_config

    sys.stdout.write(dump_config(load_config(args.config)))


def _cmd_simulate(args: argparse.Namespace) -> None:
    from mlla_graph.config import load_config
    from mlla_graph.data.dataset import write_dataset
    from mlla_graph.data.summary import summarize
    from mlla_graph.sim.scenario import simulate

    cfg = load_config(args.config)
    sim = simulate(cfg, args.seed)
    out = write_dataset(sim.dataset, args.out, force=args.force)
    print(f"run written to {out} (seed {args.seed})")
    print(summarize(sim.dataset).format())


def _cmd_info(args: argparse.Namespace) -> None:
    from mlla_graph.data.dataset import load_dataset
    from mlla_graph.data.summary import summarize

    print(summarize(load_dataset(args.dataset)).format())


def _floats(text: str | None, n: int, option: str) -> tuple[float, ...] | None:
    """``'a,b,c'`` -> n floats (None stays None); MllaError naming the option otherwise."""
    if text is None:
        return None
    try:
        values = tuple(float(x) for x in text.split(","))
    except ValueError:
        values = ()
    if len(values) != n:
        raise MllaError(f"{option}: expected {n} comma-separated numbers, got '{text}'")
    return values


def _cmd_import_bag(args: argparse.Namespace) -> None:
    from mlla_graph.data.importers import BagOptions, BagTopics, read_bag, write_imported

    given = {
        "imu_to_body": _floats(args.imu_to_body, 4, "--imu-to-body"),
        "wheel_to_body": _floats(args.wheel_to_body, 4, "--wheel-to-body"),
        "gravity_mps2": args.gravity,
        "fix_sigma_m": args.fix_sigma_m,
        "imu_noise": _floats(args.imu_noise, 4, "--imu-noise"),
        "origin_lla": _floats(args.origin, 3, "--origin"),
    }
    options = BagOptions(**{k: v for k, v in given.items() if v is not None})  # the rest: BagOptions' defaults
    topics = BagTopics(imu=args.imu, fix=args.fix, odom=args.odom, groundtruth=args.groundtruth, wheel=args.wheel)
    imported = read_bag(args.bag, topics, options)
    print(f"run written to {write_imported(imported, args.out, force=args.force)}")
    print(imported.format())


def _cmd_import_euroc(args: argparse.Namespace) -> None:
    from mlla_graph.data.importers import read_euroc, write_imported

    imported = read_euroc(args.folder)
    print(f"run written to {write_imported(imported, args.out, force=args.force)}")
    print(imported.format())


def run_estimator(args: argparse.Namespace, run) -> None:
    """Load ``args.dataset`` (with an initial state found from the data when it has none,
    printing what was chosen), call ``run(ds, cfg)`` and write its outputs to ``args.out``."""
    from mlla_graph.config import load_config
    from mlla_graph.data.dataset import load_dataset
    from mlla_graph.estimators.alignment import ensure_initial
    from mlla_graph.eval.export import write_result
    from mlla_graph.eval.metrics import result_metrics

    cfg = load_config(args.config)
    ds, chosen = ensure_initial(load_dataset(args.dataset), cfg.sources.imu)
    if chosen is not None:
        print(chosen)
    result = run(ds, cfg)
    duration = float(ds.imu.t_s[-1] - ds.imu.t_s[0])
    metrics = result_metrics(result, ds.groundtruth, ds.groundtruth_nav, duration, ds.true_landmarks)
    write_result(args.out, result, metrics, force=args.force)
    keys = ("rmse_pos_m", "rmse_ori_deg", "final_pos_err_m", "nees_pos_mean", "n_fixes_accepted",
            "n_false_fixes_accepted", "n_reacquisitions", "realtime_factor")
    print(f"results written to {args.out}")
    shown = (f"{k}={metrics[k]:.4g}" if isinstance(metrics.get(k), float) else f"{k}={metrics.get(k)}" for k in keys if k in metrics)
    print("  ".join(shown))


def _cmd_ekf(args: argparse.Namespace) -> None:
    from mlla_graph.estimators.ekf import run_ekf

    run_estimator(args, lambda ds, cfg: run_ekf(ds, cfg, use_mlla=args.mlla == "on"))


def _cmd_online(args: argparse.Namespace) -> None:
    from mlla_graph.estimators.graph import run_online

    run_estimator(args, lambda ds, cfg: run_online(ds, cfg, args.mlla))


def _cmd_smooth(args: argparse.Namespace) -> None:
    from mlla_graph.estimators.graph import run_batch

    run_estimator(args, lambda ds, cfg: run_batch(ds, cfg, args.mlla))


def _cmd_plot(args: argparse.Namespace) -> None:
    from pathlib import Path

    from mlla_graph import data_error
    from mlla_graph.data.tum import read_tum
    from mlla_graph.eval.plots import plot_estimates, read_estimate

    gt_path = Path(args.dataset) / "groundtruth.tum"
    if not gt_path.exists():
        raise data_error(gt_path, "missing: the figures compare the estimates with the run's ground truth")
    paths = plot_estimates(read_tum(gt_path), [read_estimate(d) for d in args.estimates], args.out, force=args.force)
    print(f"figures written to {args.out}: {', '.join(p.name for p in paths)}")


def _estimator_parser(sub, name: str, help_text: str, mlla_choices: list[str], default: str):
    p = sub.add_parser(name, help=help_text)
    p.add_argument("dataset", help="run directory (see docs/dataset.md)")
    p.add_argument("--out", required=True, help="output directory: trajectory.tum, covariance.csv, metrics.json, matches.csv")
    p.add_argument("--mlla", choices=mlla_choices, default=default, help=f"MLLA fixes (default {default})")
    p.add_argument("--config", help="YAML config file (default: the paper values)")
    p.add_argument("--force", action="store_true", help="replace an existing output directory")
    return p


def _import_parsers(sub) -> None:
    imp = sub.add_parser("import", help="convert recorded data into a run directory (docs/recorded-data.md)")
    imp_sub = imp.add_subparsers(dest="import_command", required=True, metavar="SOURCE")
    bag = imp_sub.add_parser("bag", help="ROS 1 .bag or ROS 2 bag (directory, .db3, .mcap)")
    bag.add_argument("bag", help="the bag")
    bag.add_argument("--imu", required=True, help="sensor_msgs/Imu topic")
    bag.add_argument("--fix", help="sensor_msgs/NavSatFix topic -> fixes.csv (ENU about --origin)")
    bag.add_argument("--odom", help="nav_msgs/Odometry topic -> vo.csv (relative poses about 1 s apart)")
    bag.add_argument("--groundtruth", help="geometry_msgs/PoseStamped, TransformStamped or nav_msgs/Odometry topic -> groundtruth.tum")
    bag.add_argument("--wheel", help="nav_msgs/Odometry topic -> streams/wheel.csv (twist.twist.linear in B, no lever arm)")
    bag.add_argument("--imu-to-body", metavar="QX,QY,QZ,QW", help="quaternion turning the IMU's axes into B (default identity)")
    bag.add_argument(
        "--wheel-to-body", metavar="QX,QY,QZ,QW", help="quaternion turning the --wheel odometry's child axes into B (default identity)"
    )
    bag.add_argument("--gravity", type=float, metavar="G", help="gravity magnitude [m/s^2] (default 9.80665)")
    bag.add_argument(
        "--fix-sigma-m", type=float, metavar="S", help="fix sigma per axis where a NavSatFix states no covariance [m] (default 5)"
    )
    bag.add_argument("--imu-noise", metavar="ACCEL,GYRO,ACCEL_RW,GYRO_RW",
                     help="IMU noise densities and bias random walks, SI (default automotive MEMS 1e-3,1e-4,1e-4,2e-6)")
    bag.add_argument("--origin", metavar="LAT,LON,ALT", help="geodetic origin of G [deg, deg, m] (default: the first valid fix)")
    bag.add_argument("--out", required=True, help="run directory to write")
    bag.add_argument("--force", action="store_true", help="replace an existing run directory")
    bag.set_defaults(func=_cmd_import_bag)
    euroc = imp_sub.add_parser("euroc", help="EuRoC MAV (ASL) folder, the one holding mav0/")
    euroc.add_argument("folder", help="the EuRoC folder")
    euroc.add_argument("--out", required=True, help="run directory to write")
    euroc.add_argument("--force", action="store_true", help="replace an existing run directory")
    euroc.set_defaults(func=_cmd_import_euroc)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="mlla", description="MLLA lunar rover navigation: simulate, match, fuse, evaluate.")
    p.add_argument("--version", action="version", version=f"mlla_graph {__version__}")
    p.add_argument("-v", "--verbose", action="store_true", help="log progress to stderr")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    cfg = sub.add_parser("config", help="configuration tools")
    cfg_sub = cfg.add_subparsers(dest="config_command", required=True, metavar="SUBCOMMAND")
    show = cfg_sub.add_parser("show", help="print the full effective configuration (YAML)")
    show.add_argument("--config", help="YAML config file (default: the paper scenario)")
    show.set_defaults(func=_cmd_config_show)

    sim = sub.add_parser("simulate", help="simulate a traverse and write a run directory")
    sim.add_argument("--config", help="YAML config file (default: the paper scenario)")
    sim.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    sim.add_argument("--out", required=True, help="run directory to write")
    sim.add_argument("--force", action="store_true", help="replace an existing run directory")
    sim.set_defaults(func=_cmd_simulate)

    ekf = _estimator_parser(sub, "ekf", "error-state EKF (OpenVINS style) with MLLA position updates", ["on", "off"], "on")
    ekf.set_defaults(func=_cmd_ekf)
    graph_modes = ["off", "relative", "absolute"]
    online = _estimator_parser(sub, "online", "GTSAM factor graph, iSAM2 online (one update per keyframe)", graph_modes, "absolute")
    online.set_defaults(func=_cmd_online)
    smooth = _estimator_parser(sub, "smooth", "GTSAM factor graph, batch smoother over the whole traverse", graph_modes, "absolute")
    smooth.set_defaults(func=_cmd_smooth)

    plot = sub.add_parser("plot", help="figures of estimator outputs against the run's ground truth")
    plot.add_argument("dataset", help="run directory with groundtruth.tum")
    plot.add_argument("estimates", nargs="+", help="estimator output directories (from ekf / online / smooth)")
    plot.add_argument("--out", required=True, help="directory to write: trajectory.png, position_error.png, nees.png")
    plot.add_argument("--force", action="store_true", help="replace an existing output directory")
    plot.set_defaults(func=_cmd_plot)

    _import_parsers(sub)

    info = sub.add_parser("info", help="validate a run directory and print its summary")
    info.add_argument("dataset", help="run directory")
    info.set_defaults(func=_cmd_info)
    from mlla_graph.cli.experiments import add_commands
    add_commands(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    try:
        args.func(args)
    except MllaError as err:
        print(f"mlla: error: {err}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
