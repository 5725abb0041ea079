"""The simulated scene: terrain plus the true craters and rocks on it."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mlla_graph.config import Config
from mlla_graph.types import LandmarkClass, Landmarks
from mlla_graph.world.landmarks import sample_craters, sample_rocks
from mlla_graph.world.terrain import Terrain, carve_craters, generate_relief


@dataclass(frozen=True, eq=False)
class Scene:
    """Terrain (craters carved in) with the true craters and rocks, positions in G."""

    terrain: Terrain
    craters: Landmarks
    rocks: Landmarks

    def __post_init__(self) -> None:
        if not isinstance(self.terrain, Terrain):
            raise ValueError(f"Scene.terrain must be a Terrain, got {type(self.terrain).__name__}")
        if not np.all(np.isin(self.craters.cls, (LandmarkClass.CRATER_RIMMED, LandmarkClass.CRATER_FLAT))):
            raise ValueError("Scene.craters holds a landmark whose class is not a crater class")
        if not np.all(self.rocks.cls == LandmarkClass.ROCK):
            raise ValueError("Scene.rocks holds a landmark whose class is not ROCK")
        ids = np.concatenate([self.craters.id, self.rocks.id])
        if len(np.unique(ids)) != len(ids):
            raise ValueError("landmark ids must be unique over the scene")

    @property
    def landmarks(self) -> Landmarks:
        """Craters then rocks, one Landmarks set."""
        return Landmarks.concat(self.craters, self.rocks)


def generate_scene(cfg: Config, rngs: dict[str, np.random.Generator]) -> Scene:
    """Build the scene from ``rngs["terrain"]``, ``rngs["craters"]`` and ``rngs["rocks"]``.

    Order: relief; craters (ids 0..Nc-1, on the relief); craters carved into the DEM, each
    crater's rim plane raised or lowered by the craters it lies in; rocks (ids Nc..) on
    the carved terrain.
    """
    missing = [name for name in ("terrain", "craters", "rocks") if name not in rngs]
    if missing:
        raise ValueError(f"generate_scene needs random streams {missing} (see random_streams.spawn_streams)")
    relief = generate_relief(cfg.scene, rngs["terrain"])
    craters = sample_craters(cfg.craters, relief, rngs["craters"], first_id=0)
    terrain, dz_centre = carve_craters(relief, craters, cfg.craters)
    craters = Landmarks(
        id=craters.id,
        cls=craters.cls,
        position_m=craters.position_m + np.column_stack([np.zeros((len(craters), 2)), dz_centre]),
        size_m=craters.size_m,
    )
    rocks = sample_rocks(cfg.rocks, terrain, rngs["rocks"], first_id=len(craters))
    return Scene(terrain=terrain, craters=craters, rocks=rocks)
