"""Shared helpers of the benchmark and Monte Carlo scripts: the machine line and the
sections of BENCHMARKS.md / RESULTS.md."""

from __future__ import annotations

import os
import platform
import re
from pathlib import Path

from mlla_graph import one_blas_thread

one_blas_thread()  # the timings are for one core

ROOT = Path(__file__).resolve().parent.parent
BENCHMARKS = ROOT / "BENCHMARKS.md"
RESULTS = ROOT / "RESULTS.md"


def machine_line() -> str:
    cpu = platform.processor() or "unknown CPU"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{os.cpu_count()} cores, {cpu}, Python {platform.python_version()}"


def replace_section(title: str, body: str, path: Path = BENCHMARKS) -> None:
    """Replace (or append) the section '## title' of BENCHMARKS.md (or ``path``)."""
    heading = "# Benchmarks\n\nWritten by `scripts/bench_*.py`.\n" if path == BENCHMARKS else "# Results\n\nWritten by the `mlla montecarlo` / `sweep` / `report` commands and `scripts/*.py`; each section names its command.\n"
    text = path.read_text() if path.exists() else heading
    section = f"## {title}\n\n{body.rstrip()}\n"
    pattern = re.compile(rf"^## {re.escape(title)}\n.*?(?=^## |\Z)", re.S | re.M)
    text = pattern.sub(lambda _: section + "\n", text) if pattern.search(text) else text.rstrip() + "\n\n" + section
    path.write_text(text.rstrip() + "\n")
