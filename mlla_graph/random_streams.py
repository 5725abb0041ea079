"""One random generator per named stream, all spawned from the run's seed (the convention of
docs/architecture.md, "Conventions").

The stream list is fixed and only ever appended to, so switching one stream's use on or
off (say, detector errors) leaves every other stream bit-identical.
"""

from __future__ import annotations

import numpy as np

STREAMS = (
    "terrain",
    "craters",
    "rocks",
    "map_error",
    "trajectory",
    "imu",
    "stereo",
    "detector",
    "vo",
    "initial",
    "render",
    "imu_timing",
    "gnss",
    "wheel",
)


def spawn_streams(seed: int) -> dict[str, np.random.Generator]:
    """Named, independent generators for one run."""
    children = np.random.SeedSequence(seed).spawn(len(STREAMS))
    return {name: np.random.default_rng(ss) for name, ss in zip(STREAMS, children)}
