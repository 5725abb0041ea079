"""Two campaigns paired by seed (``mlla compare --a DIR... --b DIR...``): per estimator (and sweep value), the
runs both hold, B's position RMSE less A's seed by seed, its mean and standard error, in how
many seeds B is better, and beside them the mean RMSE, position NEES, accepted fixes a run
and their false share of each.

Paired by seed, two configurations see the same simulated worlds and noise wherever their
difference does not reach the simulation (a detector's weights or its calibration, a matcher
or estimator setting): the seed-to-seed scatter of the RMSE, several times the difference
such a change makes, then cancels, and the standard error of the mean difference is what
judges it. This is the rule by which docs/detector.md ships a detector's weights.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mlla_graph import DataError
from mlla_graph.eval.store import RunRecord, open_results


@dataclass(frozen=True)
class PairedRow:
    """One estimator (at one sweep value) over the seeds both campaigns hold."""

    estimator: str
    sweep_value: float | None
    seeds: tuple[int, ...]
    rmse_a: float  # mean position RMSE over the seeds [m]
    rmse_b: float
    diff_mean: float  # mean of B - A over the seeds [m]
    diff_se: float  # its standard error [m] (NaN with one seed)
    n_better: int  # seeds where B's RMSE is below A's
    nees_a: float  # mean position NEES over the seeds
    nees_b: float
    fixes_a: float  # accepted fixes a run
    fixes_b: float
    false_a: float  # accepted false fixes over accepted fixes, all seeds together (NaN without fixes)
    false_b: float


def _runs(dirs: Sequence[str | Path]) -> dict[tuple[str, float | None, int], RunRecord]:
    """The scored runs of one side's campaign directories, by (estimator, sweep value, seed);
    DataError where two of them hold the same run."""
    out: dict[tuple[str, float | None, int], RunRecord] = {}
    for d in dirs:
        with open_results(d) as store:
            for r in store.records(series=False):
                if "rmse_pos_m" not in r.metrics:  # the CRB's rows
                    continue
                key = (r.estimator, r.sweep_value, r.seed)
                if key in out:
                    raise DataError(f"compare: {d} holds {r.estimator} on seed {r.seed} a second time on its side")
                out[key] = r
    return out


def _mean(runs: list[RunRecord], key: str, missing: float) -> float:
    return float(np.mean([r.metrics.get(key, missing) for r in runs]))


def _false_share(runs: list[RunRecord]) -> float:
    fixes = sum(r.metrics.get("n_fixes_accepted", 0) for r in runs)
    false = sum(r.metrics.get("n_false_fixes_accepted", 0) for r in runs)
    return false / fixes if fixes else math.nan


def paired(a_dirs: Sequence[str | Path], b_dirs: Sequence[str | Path]) -> list[PairedRow]:
    """The rows of the module doc, each side the runs of its campaign directories together
    (seeds 70-74 in one, 75-79 in another); DataError when a directory holds no results
    database or the two sides hold no run of the same estimator, seed and sweep value."""
    a, b = _runs(a_dirs), _runs(b_dirs)
    common = sorted(set(a) & set(b), key=lambda k: (k[0], -math.inf if k[1] is None else k[1], k[2]))
    if not common:
        raise DataError(f"compare: {', '.join(map(str, a_dirs))} and {', '.join(map(str, b_dirs))} hold no run of the "
                        "same estimator, seed and sweep value")
    groups: dict[tuple[str, float | None], list[int]] = {}
    for est, value, seed in common:
        groups.setdefault((est, value), []).append(seed)
    rows = []
    for (est, value), seeds in groups.items():
        ra, rb = [a[(est, value, s)] for s in seeds], [b[(est, value, s)] for s in seeds]
        xa = np.array([r.metrics["rmse_pos_m"] for r in ra])
        xb = np.array([r.metrics["rmse_pos_m"] for r in rb])
        d = xb - xa
        rows.append(PairedRow(
            est, value, tuple(seeds), float(xa.mean()), float(xb.mean()), float(d.mean()),
            float(d.std(ddof=1) / math.sqrt(len(d))) if len(d) > 1 else math.nan, int((d < 0).sum()),
            _mean(ra, "nees_pos_mean", math.nan), _mean(rb, "nees_pos_mean", math.nan),
            _mean(ra, "n_fixes_accepted", 0), _mean(rb, "n_fixes_accepted", 0), _false_share(ra), _false_share(rb),
        ))
    return rows


def _seeds(seeds: tuple[int, ...]) -> str:
    """``0-4`` for a run of consecutive seeds, else the list."""
    if len(seeds) > 2 and seeds == tuple(range(seeds[0], seeds[-1] + 1)):
        return f"{seeds[0]}-{seeds[-1]}"
    return ", ".join(map(str, seeds))


def _pct(x: float) -> str:
    return "-" if math.isnan(x) else f"{100 * x:.1f} %"


def paired_table(rows: list[PairedRow], a_name: str, b_name: str) -> str:
    """The rows as a markdown table, A's figures before B's."""
    sweep = any(r.sweep_value is not None for r in rows)
    head = ["estimator"] + (["value"] if sweep else []) + [
        "seeds", "RMSE pos [m] A -> B", "B - A [m] (mean +- s.e.)", "B better", "NEES pos A -> B", "fixes a run A -> B",
        "false A -> B"]
    lines = [f"A: {a_name}  ", f"B: {b_name}", "", "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        se = "" if math.isnan(r.diff_se) else f" +- {r.diff_se:.3f}"
        cells = [r.estimator] + ([f"{r.sweep_value:g}" if r.sweep_value is not None else "-"] if sweep else []) + [
            _seeds(r.seeds), f"{r.rmse_a:.3f} -> {r.rmse_b:.3f}", f"{r.diff_mean:+.3f}{se}", f"{r.n_better} of {len(r.seeds)}",
            f"{r.nees_a:.2f} -> {r.nees_b:.2f}", f"{r.fixes_a:.0f} -> {r.fixes_b:.0f}", f"{_pct(r.false_a)} -> {_pct(r.false_b)}"]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"
