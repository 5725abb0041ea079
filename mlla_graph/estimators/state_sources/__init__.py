"""State sources: measurements of the navigation state at their times from the run's
``streams/NAME.csv`` (``base``: what a source is). ``SOURCES`` maps a stream's name to its
source; its options are ``sources.NAME`` of the config (docs/architecture.md, "How to add
a measurement source")."""

from __future__ import annotations

from pathlib import Path

from mlla_graph import data_error
from mlla_graph.config import Config, StateSourceConfig
from mlla_graph.estimators.state_sources.base import Observation, StateSample, StateSource
from mlla_graph.estimators.state_sources.wheel import WheelOdometer
from mlla_graph.types import Dataset

SOURCES: dict[str, type[StateSource]] = {WheelOdometer.name: WheelOdometer}

__all__ = ["SOURCES", "Observation", "StateSample", "StateSource", "run_sources"]


def run_sources(ds: Dataset, cfg: Config) -> list[StateSource]:
    """The run's streams as their sources, those enabled in the config; a stream no source
    reads is an error naming its file."""
    out = []
    for name, stream in sorted((ds.streams or {}).items()):
        where = str(Path(ds.path or ".") / "streams" / f"{name}.csv")
        if name not in SOURCES:
            known = ", ".join(sorted(SOURCES)) or "none"
            raise data_error(where, f"no measurement source reads a stream named '{name}' (known: {known})")
        scfg = getattr(cfg.sources, name)
        assert isinstance(scfg, StateSourceConfig)
        if scfg.enabled:
            out.append(SOURCES[name](stream, scfg, where))
    return out
