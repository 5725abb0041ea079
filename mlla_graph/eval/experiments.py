"""Monte Carlo campaigns at scale: one task per (seed, sweep value), stored as it finishes.

A task simulates the run once and runs every requested estimator on the same
measurements (``montecarlo.run_estimators``), and with ``crb`` the Cramer-Rao bound of the
positions (``eval.crb``, stored as the pseudo-estimator ``"crb"``). The parent process
writes each finished task into ``DIR/results.sqlite`` (``eval.store``) in one transaction,
so killing the campaign loses at most the tasks in flight, and rerunning it skips what is
stored. Tasks run in local processes (``concurrent.futures.ProcessPoolExecutor``; one
worker: in this process) or, given a scheduler address, on a Dask distributed cluster
(``dask.distributed.Client``; imported only then). Either way the task function and its
inputs are the same, so the stored values are too (timing metrics aside: ``TIMING_KEYS``).
Cluster workers need this package installed and, for the same bits, one BLAS thread
(``OPENBLAS_NUM_THREADS=1``, as the CLI sets for its own workers).
"""

from __future__ import annotations

import gc
import hashlib
import json
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from contextlib import contextmanager
from dataclasses import dataclass

from mlla_graph import ConfigError, MllaError, __version__
from mlla_graph.config import Config, config_from_dict, config_to_dict
from mlla_graph.detect.calibration import detector_files
from mlla_graph.eval.montecarlo import ESTIMATORS, run_estimators
from mlla_graph.eval.store import CampaignMeta, ResultStore, RunRecord, open_campaign

# The paper's VINS and SLAM baselines (no VO calibration) and the MLLA estimators.
DEFAULT_ESTIMATORS = (
    "ekf-nocal", "graph-nocal", "graph-nocal+mlla-relative", "ekf+mlla", "graph+mlla-relative", "graph+mlla-absolute",
)
CRB = "crb"  # the pseudo-estimator holding the Cramer-Rao bound of a run
TIMING_KEYS = ("runtime_s", "realtime_factor", "latency_p50_ms", "latency_p99_ms", "latency_max_ms")


def canonical_json(cfg: Config) -> str:
    """The config as canonical JSON (keys sorted, no spaces): what the hash is of."""
    return json.dumps(config_to_dict(cfg), sort_keys=True, separators=(",", ":"))


def config_hash(cfg: Config) -> str:
    return hashlib.sha256(canonical_json(cfg).encode()).hexdigest()


def inputs_json(points: list[tuple[float | None, Config]]) -> str:
    """The files a campaign's runs read beside their config, by SHA-256, as canonical JSON
    (``eval.store``'s ``inputs_json``): ``detect.calibration.detector_files`` of its points'
    configs (``sweep_points``) where they are all the same, else per point by its value."""
    files = [detector_files(c) for _, c in points]
    if all(f == files[0] for f in files):
        return json.dumps(files[0], sort_keys=True, separators=(",", ":"))
    return json.dumps({f"{v:g}": f for (v, _), f in zip(points, files)}, sort_keys=True, separators=(",", ":"))


def check_estimators(names: Sequence[str]) -> tuple[str, ...]:
    unknown = [n for n in names if n not in ESTIMATORS]
    if unknown:
        raise ConfigError(f"--estimators: unknown estimator(s) {', '.join(unknown)}; choose from {', '.join(ESTIMATORS)}")
    return tuple(dict.fromkeys(names))


def with_value(cfg: Config, key: str, value: float) -> Config:
    """``cfg`` with the numeric key at dotted path ``key`` set to ``value`` (a vector key:
    on every axis). ConfigError naming the key when it is unknown or not numeric."""
    data = config_to_dict(cfg)
    node: object = data
    parts = key.split(".")
    for part in parts[:-1]:
        node = node.get(part) if isinstance(node, dict) else None
        if not isinstance(node, dict):
            break
    leaf = parts[-1]
    if not isinstance(node, dict) or leaf not in node:
        raise ConfigError(f"--param: unknown config key '{key}'")
    old = node[leaf]
    numeric = lambda x: isinstance(x, (int, float)) and not isinstance(x, bool)  # noqa: E731
    if isinstance(old, list) and old and all(numeric(x) for x in old):
        node[leaf] = [value] * len(old)
    elif numeric(old) or old is None:
        node[leaf] = value
    else:
        raise ConfigError(f"--param: config key '{key}' is not numeric (it holds {old!r})")
    return config_from_dict(data, f"--param {key}={value:g}")


@dataclass(frozen=True)
class Task:
    """One seed at one sweep value: the estimators still missing there, and whether the CRB is."""

    config: dict  # the effective config (config_to_dict form)
    seed: int
    sweep_value: float | None
    estimators: tuple[str, ...]
    crb: bool


def run_task(task: Task) -> list[RunRecord]:
    """Simulate the task's seed, run its estimators (and the CRB) on it; the records to store.
    The task runs with Python's cyclic garbage collector paused (``gc_paused``)."""
    from mlla_graph.sim.scenario import simulate

    cfg = config_from_dict(task.config)
    h = config_hash(cfg)
    with gc_paused():
        sim = simulate(cfg, task.seed)
        out = [
            RunRecord(o.seed, o.estimator, task.sweep_value, h, __version__, o.metrics, o.series)
            for o in run_estimators(sim.dataset, cfg, task.estimators, task.seed)
        ]
        if task.crb:
            from mlla_graph.eval.crb import position_crb

            bound = position_crb(sim, cfg)
            out.append(RunRecord(task.seed, CRB, task.sweep_value, h, __version__, bound.metrics(), bound.series()))
    return out


@contextmanager
def gc_paused() -> Iterator[None]:
    """Python's cyclic garbage collector off inside, back as it was after. A task makes
    hundreds of thousands of long-lived acyclic objects (a run's detections, each
    estimator's match rows), and every full collection walks all of them: on the paper
    scenario the collector took ~5 % of a task's CPU time for ~900 cyclic objects, which
    reference counting cannot free and which wait for the next collection after the task."""
    enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if enabled:
            gc.enable()


def sweep_points(cfg: Config, sweep: tuple[str, Sequence[float]] | None) -> list[tuple[float | None, Config]]:
    """(sweep value, effective config) of every point: ``[(None, cfg)]`` without a sweep."""
    return [(None, cfg)] if sweep is None else [(float(v), with_value(cfg, sweep[0], float(v))) for v in sweep[1]]


def plan(points: list[tuple[float | None, Config]], seeds: Sequence[int], estimators: Sequence[str], done: set,
         crb: bool) -> list[Task]:
    """The tasks still to run: per (sweep value, seed), the estimators not in ``done``."""
    tasks = []
    for value, c in points:
        data = config_to_dict(c)
        for seed in seeds:
            todo = tuple(e for e in estimators if (seed, e, value) not in done)
            need_crb = crb and (seed, CRB, value) not in done
            if todo or need_crb:
                tasks.append(Task(data, int(seed), value, todo, need_crb))
    return tasks


def _local(tasks: list[Task], workers: int) -> Iterator[list[RunRecord]]:
    if workers <= 1:
        yield from map(run_task, tasks)
        return
    pool = ProcessPoolExecutor(max_workers=workers)
    try:
        for fut in as_completed([pool.submit(run_task, t) for t in tasks]):
            yield fut.result()
    finally:  # on an error (or an interrupt) the tasks not started are dropped
        pool.shutdown(wait=True, cancel_futures=True)


def _dask(tasks: list[Task], address: str) -> Iterator[list[RunRecord]]:
    """Connect to the scheduler now (MllaError when it cannot be reached); the results as
    the cluster finishes them."""
    from dask.distributed import Client
    from dask.distributed import as_completed as dask_completed

    try:
        client = Client(address, timeout="20s")
    except (OSError, TimeoutError) as err:
        raise MllaError(f"--scheduler {address}: cannot connect ({err})") from None

    def results() -> Iterator[list[RunRecord]]:
        with client:
            for fut in dask_completed([client.submit(run_task, t, pure=False) for t in tasks]):
                yield fut.result()

    return results()


@dataclass(frozen=True)
class CampaignResult:
    tasks_run: int
    tasks_skipped: int  # (seed, sweep value) pairs already complete in the database
    store_path: str


def run_campaign(
    cfg: Config, out_dir, seeds: Sequence[int], estimators: Sequence[str] = DEFAULT_ESTIMATORS, *,
    sweep: tuple[str, Sequence[float]] | None = None, workers: int = 1, scheduler: str | None = None,
    crb: bool = True, progress: Callable[[int, int], object] | None = None,
) -> CampaignResult:
    """Run the campaign into ``out_dir/results.sqlite`` (module doc). ``progress(done, total)``
    (e.g. a tqdm bar's factory) gets the count of finished tasks and returns an object with
    ``update()`` and ``close()``."""
    estimators = check_estimators(estimators)
    points = sweep_points(cfg, sweep)  # refuses a bad key or value before the database exists
    meta = CampaignMeta(canonical_json(cfg), config_hash(cfg), None if sweep is None else sweep[0], inputs_json(points))
    with open_campaign(out_dir, meta) as store:
        tasks = plan(points, seeds, estimators, store.finished(), crb)
        total = len(seeds) * len(points)
        results = _dask(tasks, scheduler) if scheduler else _local(tasks, workers)
        _store_all(store, results, progress(total - len(tasks), total) if progress else None)
        return CampaignResult(len(tasks), total - len(tasks), str(store.path))


def _store_all(store: ResultStore, results: Iterator[list[RunRecord]], bar) -> None:
    """Store each task's records as it arrives, one transaction each; ``bar.update()`` per task."""
    try:
        for records in results:
            store.add(records)
            if bar is not None:
                bar.update()
    finally:
        if bar is not None:
            bar.close()
