"""What a state source is: a measurement of the navigation state at its own time.

A source is a subclass of ``StateSource`` that names its stream's columns and says, in
``observe``, what one sample measures: the residual ``r = z - h(x_hat)`` (a difference the
source defines, an angle wrapped, say), the Jacobian ``J`` of ``h`` with respect to the
error state and the sample's covariance. The error state is the EKF's: the attitude error
a rotation vector in G (``R_BtoG = Exp(dtheta) R_hat``), position and velocity errors in G,
in that order (9 columns). Both estimators use nothing else: the EKF updates with it at the
sample's time, the graph makes a factor on the keyframe's pose and velocity from the same
function (``graph.factors.state_factor``), and both judge it with the source's
``sources.FixJudge`` (its options: ``config.StateSourceConfig``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from mlla_graph import data_error
from mlla_graph.config import StateSourceConfig
from mlla_graph.types import Stream


@dataclass(frozen=True, eq=False)
class Observation:
    """One sample as the estimators use it, at a state estimate."""

    r: np.ndarray  # (m,) z - h(x_hat)
    J: np.ndarray  # (m, 9) dh / d(dtheta_G, dp_G, dv_G)
    cov: np.ndarray  # (m, m) the sample's stated covariance (sigma_scale applied)


class StateSource:
    """A run's stream of one kind of state measurement. Subclasses set ``columns`` (the
    stream's columns after ``t``), ``terms`` (``FixJudge.terms``: the coefficients of the
    polynomial a run-away state leaves in the residuals) and implement ``observe``; they
    may check their samples in ``check`` (raise ``data_error(where, ...)``)."""

    name: ClassVar[str]
    columns: ClassVar[tuple[str, ...]]
    terms: ClassVar[int] = 3

    def __init__(self, stream: Stream, cfg: StateSourceConfig, where: str):
        expected = ("t", *self.columns)
        if tuple(stream.columns) != expected:
            raise data_error(where, f"expected the columns {','.join(expected)}, found {','.join(stream.columns)}", line=1)
        if not len(stream.values):
            raise data_error(where, "no samples")
        self.stream, self.cfg, self.where = stream, cfg, where
        self.t_s = stream.t_s
        self.check()

    def check(self) -> None:
        """Refuse samples the source cannot use (the base accepts any)."""

    def col(self, name: str) -> np.ndarray:
        return self.stream.column(name)

    @property
    def median_interval_s(self) -> float:
        """The stream's median sampling interval (infinite for one sample)."""
        return float(np.median(np.diff(self.t_s))) if len(self.t_s) > 1 else float("inf")

    def nearest(self, t_s: float, tol_s: float) -> int | None:
        """The sample nearest to ``t_s`` when it is within ``tol_s``."""
        i = int(np.searchsorted(self.t_s, t_s))
        j = min((k for k in (i - 1, i) if 0 <= k < len(self.t_s)), key=lambda k: abs(self.t_s[k] - t_s))
        return j if abs(self.t_s[j] - t_s) <= tol_s else None

    def observe(self, i: int, R_BtoG: np.ndarray, p_BinG: np.ndarray, v_BinG: np.ndarray) -> Observation:
        raise NotImplementedError


@dataclass(frozen=True, eq=False)
class StateSample:
    """An event's payload: sample ``index`` of ``source``."""

    source: StateSource
    index: int

    def observe(self, R_BtoG: np.ndarray, p_BinG: np.ndarray, v_BinG: np.ndarray) -> Observation:
        return self.source.observe(self.index, R_BtoG, p_BinG, v_BinG)
