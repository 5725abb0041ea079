"""Measurement sources shared by the EKF and the graph (docs/architecture.md, "How to add a
measurement source").

A run becomes one time-ordered stream of events (``event_stream``): the ends of visual
odometry intervals, IMU gaps, external fixes, and camera frames (each marked to be matched
or only recorded, at the MLLA source's rate). Each kind of absolute measurement has its own
options (``config.SourcesConfig``); ``FixJudge`` applies them to one source's fixes the same
way in both estimators: the stated covariance scaled and floored, a chi-square gate on the
innovation (prediction + measurement), the Huber threshold counted in innovation sigmas,
and re-acquisition when refused fixes agree with one another.

IMU gaps (``imu_gaps``) are the stretches the IMU did not measure: intervals far longer
than its median, and runs of samples a logger filled by interpolation or hold (exactly
collinear in time in all six channels). Over a gap both estimators model the inertial
error with ``gap_densities`` instead of the data sheet's white noise.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from enum import IntEnum
from typing import TypeVar

import numpy as np

from mlla_graph import MllaError
from mlla_graph.config import Config, FixSourceConfig, ImuSourceConfig, JudgedSourceConfig, ReacquireConfig
from mlla_graph.estimators.state_sources import StateSample, StateSource
from mlla_graph.mlla.consistency import chi_square_threshold
from mlla_graph.mlla.measurement import LandmarkMeasurement
from mlla_graph.types import ImuSeries

log = logging.getLogger(__name__)

_TOL_S = 1e-6  # times closer than this are the same instant
_NOISE_FLOOR = 1e-6  # a channel whose median sample noise is below this share of its range is noise-free
_RUNAWAY_STREAK = 10  # refused fixes in a row that are reported (logged) as a possible run-away
_FILLED_RATIO = 0.01  # a sample this much closer to its neighbours' chord than the median is not measured


class Kind(IntEnum):
    """Event kinds, in the order they are handled at one instant."""

    VO_END = 0  # a VO interval closes (payload: VoMeasurement)
    VO_START = 1  # a VO interval opens (EKF: clone the pose)
    GAP_START = 2  # payload: the gap's end time
    GAP_END = 3
    FIX = 4  # external fix (payload: PositionFix)
    STATE = 5  # a state source's sample (payload: StateSample)
    FRAME = 6  # camera frame (payload: Frame; ``match`` says whether MLLA matches it)


@dataclass(frozen=True)
class Event:
    t_s: float
    kind: Kind
    payload: object = None
    match: bool = False


_Payload = TypeVar("_Payload")


def payload_as(payload: object, cls: type[_Payload]) -> _Payload:
    """An event's payload, checked to be the ``cls`` its kind carries (``Kind``)."""
    if not isinstance(payload, cls):
        raise TypeError(f"expected an event payload of type {cls.__name__}, got {type(payload).__name__}")
    return payload


# ---------------------------------------------------------------- IMU gaps


def imu_gaps(imu: ImuSeries, cfg: ImuSourceConfig) -> list[tuple[float, float]]:
    """Spans (t_start, t_end) the IMU did not measure, merged and in time order: intervals
    longer than ``gap_intervals`` median intervals, and runs of at least
    ``filled_min_samples`` samples on one straight line in every noisy channel (within a
    hundredth of the series' median noise: rounding in a file does not hide them)."""
    t = np.asarray(imu.t_s, dtype=float)
    if len(t) < 3:
        return []
    dt = np.diff(t)
    spans = [(t[i], t[i + 1]) for i in np.flatnonzero(dt > cfg.gap_intervals * np.median(dt))]
    x = np.column_stack([imu.accel_mps2, imu.gyro_radps])
    # Each inner sample's distance from the chord of its neighbours, against the series'
    # own median distance per channel: a measured sample's noise puts it about one median
    # away, an interpolated or held one nowhere near (rounding in the file included).
    u = ((t[1:-1] - t[:-2]) / (t[2:] - t[:-2]))[:, None]
    resid = np.abs(x[1:-1] - (x[:-2] + u * (x[2:] - x[:-2])))
    med = np.median(resid, axis=0)
    noisy = med > _NOISE_FLOOR * (np.abs(x).max(axis=0) + 1e-12)
    # A noise-free (simulated) channel tells nothing: filled and measured look the same.
    on_line = np.all(resid[:, noisy] < _FILLED_RATIO * med[noisy], axis=1) if noisy.any() else np.zeros(len(resid), bool)
    run_edges = np.diff(np.concatenate([[0], on_line.astype(np.int8), [0]]))
    for a, b in zip(np.flatnonzero(run_edges == 1), np.flatnonzero(run_edges == -1)):
        # inner samples a+1 .. b lie on the line through samples a .. b+1
        if b - a + 2 >= cfg.filled_min_samples:
            spans.append((t[a], t[b + 1]))
    spans.sort()
    merged: list[tuple[float, float]] = []
    join = 2.0 * float(np.median(dt))  # filled runs a single real sample apart are one gap
    for s in spans:
        if merged and s[0] <= merged[-1][1] + join:
            merged[-1] = (merged[-1][0], max(merged[-1][1], s[1]))
        else:
            merged.append((float(s[0]), float(s[1])))
    for start, end in merged:
        if end - start > cfg.max_gap_s:
            raise MllaError(
                f"the IMU measured nothing from t = {start:.3f} s to {end:.3f} s ({end - start:.2f} s > sources.imu.max_gap_s = "
                f"{cfg.max_gap_s} s): the state after it would be a guess"
            )
    return merged


def gap_densities(accel_density: float, gyro_density: float, duration_s: float, cfg: ImuSourceConfig) -> tuple[float, float]:
    """White-noise densities (accelerometer, gyro) that carry an unknown error of
    ``gap_*_sigma`` over a gap of ``duration_s``: the velocity error then grows to
    ``sigma * T`` (a constant error's), on top of the sensor's own noise."""
    T = max(duration_s, 0.0)
    return (
        math.sqrt(accel_density**2 + cfg.gap_accel_sigma_mps2**2 * T),
        math.sqrt(gyro_density**2 + cfg.gap_gyro_sigma_radps**2 * T),
    )


def gap_at(gaps: list[tuple[float, float]], t_s: float) -> tuple[float, float] | None:
    """The gap whose span [start, end) holds ``t_s``, if any."""
    for a, b in gaps:
        if a - _TOL_S <= t_s < b - _TOL_S:
            return a, b
    return None


# ---------------------------------------------------------------- the event stream


def matched_frames(times: np.ndarray, rate_hz: float | None) -> np.ndarray:
    """Which of the frame times (ascending) are matched at most ``rate_hz`` times a second:
    a frame is matched when 1 / rate has passed since the last matched one (a microsecond
    of slack for times on a float grid)."""
    out = np.zeros(len(times), dtype=bool)
    min_gap = 0.0 if rate_hz is None else 1.0 / rate_hz - 1e-6
    last = -np.inf
    for i, t in enumerate(times):
        if t - last >= min_gap:
            out[i], last = True, t
    return out


def event_stream(
    ds, cfg: Config, use_mlla: bool, use_vo: bool, t_start: float, t_end: float, gaps: list[tuple[float, float]],
    state_sources: Sequence[StateSource] = (),
) -> list[Event]:
    """The run's events in [t_start, t_end], in time order, ties in ``Kind`` order; ``gaps``
    are the run's IMU gaps (``imu_gaps``), ``state_sources`` the run's enabled state
    sources (``state_sources.run_sources``), each sample an event."""
    ev: list[Event] = []
    if use_vo and ds.vo:
        for m in ds.vo:
            ev.append(Event(m.t0_s, Kind.VO_START, m))
            ev.append(Event(m.t1_s, Kind.VO_END, m))
    for a, b in gaps:
        ev.append(Event(a, Kind.GAP_START, b))
        ev.append(Event(b, Kind.GAP_END))
    ev.extend(Event(f.t_s, Kind.FIX, f) for f in ds.fixes or [])
    for src in state_sources:
        ev.extend(Event(float(t), Kind.STATE, StateSample(src, i)) for i, t in enumerate(src.t_s))
    frames = ds.frames or []
    match = matched_frames(np.array([f.t_s for f in frames]), cfg.sources.mlla.rate_hz)
    ev.extend(Event(f.t_s, Kind.FRAME, f, bool(m) and use_mlla) for f, m in zip(frames, match))
    inside = (e for e in ev if t_start - 1e-9 <= e.t_s <= t_end + 1e-9)
    return sorted(inside, key=lambda e: (e.t_s, e.kind))


# ---------------------------------------------------------------- judging fixes


def _quadratic_forms(r: np.ndarray, A: np.ndarray) -> np.ndarray:
    """``r_i^T A_i^-1 r_i`` (n,) of vectors (n, m) and matrices (n, m, m): one stacked
    solve, the products summed in index order (the bits of ``r @ np.linalg.solve(A, r)``)."""
    x = np.linalg.solve(A, r[:, :, None])[:, :, 0]
    out = r[:, 0] * x[:, 0]
    for j in range(1, r.shape[1]):
        out = out + r[:, j] * x[:, j]
    return out


def stated_covariance(cov: np.ndarray, cfg: FixSourceConfig) -> np.ndarray:
    """A fix's covariance as the source models it: scaled by ``sigma_scale``, no sigma
    below ``sigma_floor_m`` along any axis (eigenvalues floored)."""
    return stated_covariances(np.asarray(cov, dtype=float)[None], cfg)[0]


def stated_covariances(cov: np.ndarray, cfg: FixSourceConfig) -> np.ndarray:
    """``stated_covariance`` of a stack (n, 3, 3) at once (the same bits per matrix)."""
    cov = np.asarray(cov, dtype=float)
    cov = cfg.sigma_scale**2 * 0.5 * (cov + cov.transpose(0, 2, 1))
    if cfg.sigma_floor_m <= 0:
        return cov
    w, V = np.linalg.eigh(cov)
    return (V * np.maximum(w, cfg.sigma_floor_m**2)[:, None, :]) @ V.transpose(0, 2, 1)


def stated_measurements(ms: list[LandmarkMeasurement], cfg: FixSourceConfig) -> list[LandmarkMeasurement]:
    """MLLA measurements as their source models them, the same in both estimators: each
    measurement's covariance scaled and floored (``stated_covariance``, one stacked call),
    the part its landmark's sightings share scaled alike, the map point's (Sigma_map)
    unchanged."""
    if not ms:
        return []
    covs = stated_covariances(np.array([m.cov_meas_G_m2 for m in ms]), cfg)
    return [
        LandmarkMeasurement(m.t_s, m.landmark_id, m.p_map_G_m, m.cov_map_m2, m.p_LinB_m, c, m.R_BtoG,
                            None if m.cov_shared_G_m2 is None else cfg.sigma_scale**2 * m.cov_shared_G_m2)
        for m, c in zip(ms, covs)
    ]


@dataclass(frozen=True)
class Verdict:
    """What a source decided about one fix. ``huber_k`` is the Huber threshold of its graph
    factor in measurement-whitened units (None: no kernel); ``reacquired`` lists the
    earlier refused fixes (their indices in the source's order) that agree with this one
    and should be taken in with it."""

    accepted: bool
    nis: float
    huber_k: float | None
    reacquire: bool = False
    reacquired: tuple[int, ...] = ()


@dataclass
class _Refused:
    index: int
    t_s: float
    residual: np.ndarray  # fix - prediction
    cov: np.ndarray  # the fix's stated covariance


@dataclass
class FixJudge:
    """One source's decisions over a run (state: the streak of refused measurements).
    ``terms``: the polynomial in time whose coefficients a run-away state leaves in the
    residuals (3 for a position: offset, drift, acceleration; 2 for a velocity)."""

    cfg: JudgedSourceConfig
    terms: int = 3
    n_reacquisitions: int = 0
    longest_refusal_streak: int = 0
    n_accepted: int = 0
    n_refused: int = 0
    _streak: list[_Refused] = field(default_factory=list)
    _count: int = 0

    def gate(self, dof: int = 3) -> float:
        p = self.cfg.gate_probability
        return np.inf if p is None else chi_square_threshold(p, dof)

    def kernel_threshold(self, d2_meas: float, d2_innov: float) -> float | None:
        """The Huber threshold in the fix's own sigma: ``huber_k``, or with innovation
        whitening ``huber_k * d_R / d_S`` (the fix is on the kernel's quadratic part when its
        innovation is within huber_k sigma of S)."""
        c = self.cfg
        if c.kernel == "none":
            return None
        if c.kernel_whitening == "measurement" or d2_innov <= 0:
            return c.huber_k
        return c.huber_k * max(1.0, math.sqrt(d2_meas / d2_innov))

    def judge(self, t_s: float, residual: np.ndarray, cov: np.ndarray, S: np.ndarray, gate: bool = True) -> Verdict:
        """Judge a fix with ``residual`` = fix - prediction, its stated covariance ``cov``
        and the innovation covariance ``S`` (prediction + ``cov``); ``gate=False`` accepts
        it whatever its NIS (a graph whose kernel alone judges the source)."""
        r = np.asarray(residual, dtype=float)
        return self.judge_all(t_s, r[None], np.asarray(cov, dtype=float)[None], np.asarray(S, dtype=float)[None], gate)[0]

    def judge_all(self, t_s: float, residual: np.ndarray, cov: np.ndarray, S: np.ndarray, gate: bool = True) -> list[Verdict]:
        """``judge`` of the fixes of one instant in their order: residuals (n, 3),
        covariances and innovation covariances (n, 3, 3), their NIS in one stacked solve."""
        r = np.asarray(residual, dtype=float)
        d2s = _quadratic_forms(r, S).tolist()
        d2s_meas = _quadratic_forms(r, cov).tolist()
        return [self._verdict(t_s, r[i], cov[i], d2, d2s_meas[i], gate) for i, d2 in enumerate(d2s)]

    def _verdict(self, t_s: float, r: np.ndarray, cov: np.ndarray, d2: float, d2_meas: float, gate: bool) -> Verdict:
        index, self._count = self._count, self._count + 1
        if not gate or d2 <= self.gate(len(r)):
            self._streak.clear()
            self.n_accepted += 1
            return Verdict(True, d2, self.kernel_threshold(d2_meas, d2))
        self._streak.append(_Refused(index, t_s, r, cov))
        self.longest_refusal_streak = max(self.longest_refusal_streak, len(self._streak))
        n = self.cfg.reacquire_after if isinstance(self.cfg, ReacquireConfig) else 0
        if n and len(self._streak) >= n and self._agree(self._streak[-n:]):
            earlier = tuple(x.index for x in self._streak[-n:-1])
            self._streak.clear()
            self.n_reacquisitions += 1
            self.n_accepted += 1
            log.info("source re-acquired at t = %.3f s after %d agreeing refused fixes", t_s, n)
            # Quadratic at insertion: the kernel threshold covers this residual.
            k = None if self.cfg.kernel == "none" else max(self.cfg.huber_k, math.sqrt(d2_meas))
            return Verdict(True, d2, k, reacquire=True, reacquired=earlier)
        if len(self._streak) == _RUNAWAY_STREAK:
            log.warning(
                "%d fixes refused in a row by t = %.3f s and they do not agree with one another: the state may have "
                "run away, or the fixes are bad (metrics.json: longest_refusal_streak, refusing_at_end)",
                _RUNAWAY_STREAK, t_s,
            )
        self.n_refused += 1
        return Verdict(False, d2, None)

    def _agree(self, refused: list[_Refused]) -> bool:
        """Whether one polynomial of ``terms`` coefficients per component (a state that ran
        away: for a position an offset, drift rate and acceleration) explains the residuals
        within their stated covariances (weighted least squares, chi-square with
        m (n - terms) dof)."""
        cfg = self.cfg
        assert isinstance(cfg, ReacquireConfig)  # _verdict asks only a source that can re-acquire
        t_ref, m = refused[-1].t_s, len(refused[0].residual)
        dt = np.array([x.t_s - t_ref for x in refused])
        A = np.kron(np.column_stack([dt**k / math.factorial(k) for k in range(self.terms)]), np.eye(m))
        W = np.zeros((len(A), len(A)))
        for i, x in enumerate(refused):
            W[m * i : m * i + m, m * i : m * i + m] = np.linalg.inv(x.cov)
        y = np.concatenate([x.residual for x in refused])
        beta = np.linalg.solve(A.T @ W @ A, A.T @ W @ y)
        e = y - A @ beta
        dof = m * (len(refused) - self.terms)
        return bool(e @ W @ e <= chi_square_threshold(cfg.reacquire_probability, dof))

    def health(self) -> dict:
        return {
            "n_reacquisitions": self.n_reacquisitions,
            "longest_refusal_streak": self.longest_refusal_streak,
            "refusing_at_end": len(self._streak),
        }


def sources_health(external: FixJudge, state_judges: dict[str, FixJudge]) -> dict:
    """An estimator's health record: the external source's under its own keys, each state
    source's counts and re-acquisitions under ``NAME_...``."""
    out = external.health()
    for name, judge in state_judges.items():
        out.update({f"{name}_{key}": value for key, value in judge.health().items()})
        out[f"{name}_accepted"], out[f"{name}_refused"] = judge.n_accepted, judge.n_refused
    return out
