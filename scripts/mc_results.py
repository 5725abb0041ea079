"""Copy a campaign's report into RESULTS.md: the section "## TITLE" gets the commands that
made it, the machine, DIR/table.md and DIR/timing.md's table (written by `mlla report DIR`).

    .venv/bin/python scripts/mc_results.py TITLE DIR "COMMAND" ["COMMAND" ...]

A command's first word loses its directory (`.venv/bin/mlla` -> `mlla`).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from benchlib import RESULTS, machine_line, replace_section  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("title")
    ap.add_argument("dir", type=Path)
    ap.add_argument("commands", nargs="+")
    args = ap.parse_args()
    table = (args.dir / "table.md").read_text().split("\n", 2)[2].strip()  # without its "# ..." heading
    timing = (args.dir / "timing.md").read_text().split("\n", 4)[4].strip()  # its table
    commands = []
    for c in args.commands:
        first, _, rest = c.strip().partition(" ")
        commands.append("`" + " ".join([Path(first).name] + ([rest] if rest else [])) + "`")
    body = (f"Commands: {', '.join(commands)}  \nMachine: {machine_line()}; figures in `{args.dir}/`.\n\n{table}\n\n"
            f"Timing (timing.md: wall-clock dependent, mean over runs):\n\n{timing}\n")
    replace_section(args.title, body, path=RESULTS)


if __name__ == "__main__":
    main()
