"""The results database of a Monte Carlo campaign: ``DIR/results.sqlite`` (stdlib sqlite3, WAL).

Tables:

* ``meta (key, value)``: ``schema`` (this module's ``SCHEMA``), ``config_hash`` (sha256 of the
  canonical JSON of the campaign's base config), ``config_json`` (that JSON) and
  ``sweep_param`` (the swept dotted config key, '' for a plain Monte Carlo), and
  ``inputs_json``: the SHA-256 of each file the runs read beside the config (a detector's
  weights, exported model and calibration, ``detect.calibration.detector_files``; canonical
  JSON; per sweep value where the values read different files), absent from a database
  written before 2026-12-25. A campaign writes only into a
  database of the same config hash, sweep key and input files (into one without
  ``inputs_json`` only when it reads no such file): the same config with other weights in
  the same file is another campaign.
* ``runs``: one row per finished (seed, estimator, sweep value): ``id``, ``seed``,
  ``estimator``, ``sweep_value`` (NULL without a sweep), ``config_hash`` (of the run's
  effective config: the base with the sweep value applied), ``version``
  (``mlla_graph.__version__``) and ``metrics`` (JSON, keys sorted).
* ``series``: per run, named arrays: ``run_id``, ``name``, ``shape`` (JSON list) and
  ``data`` (the array as float64, little-endian, C order: ``numpy.frombuffer(data, '<f8')
  .reshape(shape)`` reads it back).

``add`` writes all rows of one task (one seed, every estimator) in one transaction, so a
killed campaign leaves whole tasks or nothing of them.
"""

from __future__ import annotations

import json
import sqlite3
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mlla_graph import ConfigError, DataError

SCHEMA = "1"
DB_NAME = "results.sqlite"

_DDL = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS runs (
  id INTEGER PRIMARY KEY, seed INTEGER NOT NULL, estimator TEXT NOT NULL, sweep_value REAL,
  config_hash TEXT NOT NULL, version TEXT NOT NULL, metrics TEXT NOT NULL);
CREATE UNIQUE INDEX IF NOT EXISTS runs_key ON runs (seed, estimator, coalesce(sweep_value, 'none'));
CREATE TABLE IF NOT EXISTS series (
  run_id INTEGER NOT NULL REFERENCES runs (id), name TEXT NOT NULL, shape TEXT NOT NULL, data BLOB NOT NULL,
  PRIMARY KEY (run_id, name));
"""


@dataclass(frozen=True)
class CampaignMeta:
    """What identifies a campaign: its base config (canonical JSON and its sha256), the
    swept key (None: a plain Monte Carlo) and the files its runs read beside the config
    (module doc; None: a database that does not say)."""

    config_json: str
    config_hash: str
    sweep_param: str | None
    inputs_json: str | None


@dataclass(frozen=True, eq=False)
class RunRecord:
    """One finished (seed, estimator, sweep value) with its metrics and series."""

    seed: int
    estimator: str
    sweep_value: float | None
    config_hash: str
    version: str
    metrics: dict
    series: dict[str, np.ndarray] = field(default_factory=dict)

    @property
    def key(self) -> tuple[int, str, float | None]:
        return self.seed, self.estimator, self.sweep_value


def _json_default(value):
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"{type(value).__name__} is not JSON serialisable")


def _blob(a: np.ndarray) -> tuple[str, bytes]:
    a = np.ascontiguousarray(a, dtype="<f8")
    return json.dumps(list(a.shape)), a.tobytes()


class ResultStore:
    """An open results database (use ``open_campaign`` or ``open_results``)."""

    def __init__(self, path: Path, conn: sqlite3.Connection, meta: CampaignMeta):
        self.path, self._conn, self.meta = path, conn, meta

    def close(self) -> None:
        self._conn.close()

    def __enter__(self) -> "ResultStore":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def finished(self) -> set[tuple[int, str, float | None]]:
        """Keys (seed, estimator, sweep value) of the runs stored."""
        return {(int(s), e, v) for s, e, v in self._conn.execute("SELECT seed, estimator, sweep_value FROM runs")}

    def add(self, records: list[RunRecord]) -> None:
        """Store the records of one task in one transaction (a key already stored is kept)."""
        conn = self._conn
        conn.execute("BEGIN IMMEDIATE")
        try:
            for r in records:
                cur = conn.execute(
                    "INSERT OR IGNORE INTO runs (seed, estimator, sweep_value, config_hash, version, metrics) "
                    "VALUES (?, ?, ?, ?, ?, ?)",
                    (r.seed, r.estimator, r.sweep_value, r.config_hash, r.version,
                     json.dumps(r.metrics, sort_keys=True, default=_json_default)),
                )
                if cur.rowcount:
                    conn.executemany(
                        "INSERT INTO series (run_id, name, shape, data) VALUES (?, ?, ?, ?)",
                        [(cur.lastrowid, name, *_blob(a)) for name, a in sorted(r.series.items())],
                    )
            conn.execute("COMMIT")
        except BaseException:
            conn.execute("ROLLBACK")
            raise

    def records(self, series: bool = True) -> list[RunRecord]:
        """Every run, ordered by sweep value, estimator and seed (with its series, or none)."""
        rows = self._query(
            "SELECT id, seed, estimator, sweep_value, config_hash, version, metrics FROM runs "
            "ORDER BY coalesce(sweep_value, 0), estimator, seed"
        )
        arrays: dict[int, dict[str, np.ndarray]] = {}
        if series:
            for run_id, name, shape, data in self._query("SELECT run_id, name, shape, data FROM series"):
                arrays.setdefault(run_id, {})[name] = np.frombuffer(data, dtype="<f8").reshape(json.loads(shape))
        return [
            RunRecord(int(s), e, v, h, ver, json.loads(m), arrays.get(run_id, {}))
            for run_id, s, e, v, h, ver, m in rows
        ]

    def _query(self, sql: str) -> list[tuple]:
        try:
            return self._conn.execute(sql).fetchall()
        except (sqlite3.DatabaseError, ValueError) as err:
            raise DataError(f"{self.path}: not a readable results database ({err})") from None


def _connect(path: Path) -> sqlite3.Connection:
    conn = sqlite3.connect(path, isolation_level=None, timeout=30.0)
    conn.execute("PRAGMA journal_mode=WAL")
    conn.execute("PRAGMA synchronous=NORMAL")
    return conn


def _read_meta(path: Path, conn: sqlite3.Connection) -> dict[str, str]:
    try:
        names = {r[0] for r in conn.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
        if not {"meta", "runs", "series"} <= names:
            raise DataError(f"{path}: not a results database (tables meta, runs, series expected)")
        meta = dict(conn.execute("SELECT key, value FROM meta").fetchall())
    except sqlite3.DatabaseError as err:
        raise DataError(f"{path}: not a readable results database ({err})") from None
    missing = {"schema", "config_hash", "config_json", "sweep_param"} - set(meta)
    if missing:
        raise DataError(f"{path}: not a results database (meta lacks {', '.join(sorted(missing))})")
    if meta["schema"] != SCHEMA:
        raise DataError(f"{path}: results schema {meta['schema']!r}, this version reads {SCHEMA!r}")
    return meta


def _campaign_meta(meta: dict[str, str]) -> CampaignMeta:
    return CampaignMeta(meta["config_json"], meta["config_hash"], meta["sweep_param"] or None, meta.get("inputs_json"))


def open_results(out_dir: str | Path) -> ResultStore:
    """Open ``out_dir/results.sqlite`` to read; DataError when it is missing or not one."""
    path = Path(out_dir) / DB_NAME
    if not path.is_file():
        raise DataError(f"{path}: no results database here (run `mlla montecarlo` or `mlla sweep` first)")
    conn = _connect_checked(path)
    return ResultStore(path, conn, _campaign_meta(_read_meta(path, conn)))


def _connect_checked(path: Path) -> sqlite3.Connection:
    try:
        return _connect(path)
    except sqlite3.DatabaseError as err:
        raise DataError(f"{path}: not a readable results database ({err})") from None


def inputs_of(path: Path, text: str) -> dict:
    """The files of an ``inputs_json`` (module doc) read from ``path``; DataError where it is not one."""
    try:
        files = json.loads(text)
    except ValueError:
        files = None
    if not isinstance(files, dict):
        raise DataError(f"{path}: inputs_json is not a JSON object of files")
    return files


def open_campaign(out_dir: str | Path, meta: CampaignMeta) -> ResultStore:
    """Open (or create) ``out_dir/results.sqlite`` for a campaign; ConfigError when it holds
    a campaign of another config or sweep key, DataError when it is not a results database."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / DB_NAME
    conn = _connect_checked(path)
    try:
        conn.executescript(_DDL)
        new = conn.execute("SELECT count(*) FROM meta").fetchone()[0] == 0
        conn.executemany(
            "INSERT OR IGNORE INTO meta (key, value) VALUES (?, ?)",
            [("schema", SCHEMA), ("config_hash", meta.config_hash), ("config_json", meta.config_json),
             ("sweep_param", meta.sweep_param or "")] + ([("inputs_json", meta.inputs_json or "{}")] if new else []),
        )
    except sqlite3.DatabaseError as err:
        conn.close()
        raise DataError(f"{path}: not a readable results database ({err})") from None
    stored = _campaign_meta(_read_meta(path, conn))
    if stored.config_hash != meta.config_hash:
        conn.close()
        raise ConfigError(
            f"{path}: holds results of another config (sha256 {stored.config_hash[:12]}, this one {meta.config_hash[:12]}); "
            "use another --out directory"
        )
    if stored.sweep_param != meta.sweep_param:
        what = f"a sweep of '{stored.sweep_param}'" if stored.sweep_param else "a plain Monte Carlo"
        conn.close()
        raise ConfigError(f"{path}: holds {what}; use another --out directory")
    if (stored.inputs_json or "{}") != (meta.inputs_json or "{}"):
        conn.close()
        theirs, ours = inputs_of(path, stored.inputs_json or "{}"), inputs_of(path, meta.inputs_json or "{}")
        what = ("was written before campaigns recorded the files their runs read" if stored.inputs_json is None else
                "holds runs of other " + ", ".join(k for k in sorted(set(theirs) | set(ours)) if theirs.get(k) != ours.get(k)))
        raise ConfigError(f"{path}: {what}; use another --out directory")
    return ResultStore(path, conn, stored)
