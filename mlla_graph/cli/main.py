"""``mlla`` command line. Each command: parse -> config -> call the library. Input errors
(MllaError) become one line on stderr and exit status 2."""

from __future__ import annotations

import argparse
import logging
import sys

from mlla_graph import MllaError, __version__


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

    info = sub.add_parser("info", help="validate a run directory and print its summary")
    info.add_argument("dataset", help="run directory")
    info.set_defaults(func=_cmd_info)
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
