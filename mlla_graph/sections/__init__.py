"""The config's sections, grouped by the layer they configure: ``world`` (the simulated
scene and its orbital map), ``sim`` (trajectory, sensors, detector: the rest of the
simulator's truth), ``estimators`` (the matcher's and the estimators' model: map model,
mlla, sources, ekf, graph). ``mlla_graph.config`` assembles them into ``Config`` and
re-exports every one; import them from there.
"""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict

Vec2 = tuple[float, float]
Vec3 = tuple[float, float, float]


class Section(BaseModel):
    """A config section: unknown keys are errors, values cannot be reassigned."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    def require_above(self, high: str, low: str) -> None:
        """A validator's check that field ``high`` exceeds field ``low`` (ValueError naming both)."""
        if getattr(self, high) <= getattr(self, low):
            raise ValueError(f"{high} must exceed {low}")
