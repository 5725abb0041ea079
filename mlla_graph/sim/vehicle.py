"""A car on city blocks (``trajectory.source = vehicle``): the development case for
estimators that must hold on real car data.

* Route: straight streets of random length joined by rounded 90 degree corners that turn
  left or right at random, as curvature along the arc length; each corner ramps its
  curvature up to ``1 / radius`` and back with quintic smoothsteps (clothoid-like, so the
  yaw rate and lateral acceleration are continuous), half of its length in the ramps.
* Speed: the limits (cruise; ``sqrt(a_lat / |curvature|)`` in corners; zero at stops) go
  through a forward and a backward pass over the arc length with the acceleration and
  braking limits, in closed form over squared speeds. In time, each stop holds the car at
  rest, and a Hann window smooths the speed (bounded jerk). Each corner's limit is
  extended along the route by the distance the window can reach, so the smoothed speed
  keeps it.
* Height: a sinusoid along the route (road grade, pitch); attitude: yaw along the road,
  pitch on its grade, roll towards the outside of a turn in proportion to the lateral
  acceleration.
* The route is drawn from the run's ``trajectory`` stream (unused by the other sources),
  so each seed drives a different one; knots at ``sample_rate_hz`` go into ``TruthMotion``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.integrate import cumulative_trapezoid
from scipy.interpolate import make_interp_spline
from scipy.ndimage import minimum_filter1d
from scipy.spatial.transform import Rotation

from mlla_graph.config import TrajectoryConfig, VehicleConfig
from mlla_graph.sim.trajectory import TruthMotion, terrain_following_rotation

_ARC_STEP_M = 0.1  # arc-length grid of the route geometry and the speed passes
_TIME_STEP_S = 0.01  # time grid of the speed smoothing
_RAMP_SHARE = 0.5  # share of a corner's length in its two curvature ramps


@dataclass(frozen=True, eq=False)
class Route:
    """The route on a uniform arc-length grid, and its stops."""

    s_m: np.ndarray  # (M,) arc length, step _ARC_STEP_M
    xy_m: np.ndarray  # (M, 2) position in G
    heading_rad: np.ndarray  # (M,) direction of travel, counter-clockwise from east
    curvature_per_m: np.ndarray  # (M,) signed, left turns positive
    height_m: np.ndarray  # (M,) road height
    grade: np.ndarray  # (M,) dz / ds
    stop_index: np.ndarray  # (K,) grid index of each stop
    stop_duration_s: np.ndarray  # (K,) time at rest


def _smoothstep(u: np.ndarray) -> np.ndarray:
    return u**3 * (10.0 - 15.0 * u + 6.0 * u**2)


def _corner_curvature(radius_m: float, turn: float) -> np.ndarray:
    """Curvature samples of one 90 degree corner turning ``turn`` (+1 left, -1 right).

    Ramps of length ``L_r`` each side of a constant part ``L_c``: the turn angle is
    ``(L_r + L_c) / radius = pi / 2``, with ``2 L_r = _RAMP_SHARE (2 L_r + L_c)``.
    """
    total = 0.5 * math.pi * radius_m
    ramp = total * _RAMP_SHARE / (2.0 - _RAMP_SHARE)
    n = max(2, round((ramp + total) / _ARC_STEP_M))
    s = (np.arange(n) + 0.5) * ((ramp + total) / n)
    up = _smoothstep(np.clip(s / ramp, 0.0, 1.0))
    down = _smoothstep(np.clip((ramp + total - s) / ramp, 0.0, 1.0))
    shape = np.minimum(up, down)
    # Rescale so the sampled curvature turns exactly 90 degrees under the trapezoid rule.
    return turn * shape * (0.5 * math.pi / (shape.sum() * _ARC_STEP_M))


def plan_route(cfg: VehicleConfig, rng: np.random.Generator) -> Route:
    """Draw a route long enough for ``cfg.duration_s`` at cruise speed.

    Draws, for as many blocks as the shortest block length could need: block lengths,
    corner radii, turn directions, stop flags and stop durations, each as one vector in
    that order, then the phase of the road height.
    """
    needed_m = cfg.cruise_speed_mps * cfg.duration_s + cfg.block_length_m[1]
    n = math.ceil(needed_m / cfg.block_length_m[0]) + 1
    blocks = rng.uniform(*cfg.block_length_m, n)
    radii = rng.uniform(*cfg.corner_radius_m, n)
    turns = np.where(rng.random(n) < 0.5, 1.0, -1.0)
    stops = rng.random(n) < cfg.stop_probability
    dwell = rng.uniform(*cfg.stop_duration_s, n)
    phase = rng.uniform(0.0, 2.0 * math.pi)

    pieces: list[np.ndarray] = []
    stop_index: list[int] = []
    stop_duration: list[float] = []
    length = 0
    for k in range(n):
        pieces.append(np.zeros(max(1, round(blocks[k] / _ARC_STEP_M))))
        length += len(pieces[-1])
        if stops[k]:
            stop_index.append(length)
            stop_duration.append(dwell[k])
        pieces.append(_corner_curvature(radii[k], turns[k]))
        length += len(pieces[-1])
        if length * _ARC_STEP_M >= needed_m:
            break
    kappa = np.concatenate(pieces + [np.zeros(1)])
    s = np.arange(len(kappa)) * _ARC_STEP_M
    heading = math.radians(cfg.start_heading_deg) + cumulative_trapezoid(kappa, s, initial=0.0)
    xy = np.column_stack(
        [cumulative_trapezoid(np.cos(heading), s, initial=0.0), cumulative_trapezoid(np.sin(heading), s, initial=0.0)]
    )
    wavenumber = 2.0 * math.pi / cfg.height_wavelength_m
    height = cfg.height_amplitude_m * np.sin(wavenumber * s + phase)
    grade = cfg.height_amplitude_m * wavenumber * np.cos(wavenumber * s + phase)
    return Route(s, xy, heading, kappa, height, grade, np.array(stop_index, dtype=int), np.array(stop_duration))


def speed_over_arc(route: Route, cfg: VehicleConfig) -> np.ndarray:
    """Speed (M,) at the route's grid points [m/s], before the smoothing in time; the start
    speed where the first corner's limit allows it (always, with blocks longer than
    window width x cruise speed).

    The corner limit is eroded over +-(window width x cruise speed), the farthest the
    smoothing can move a speed along the route, so that the smoothed speed keeps it.
    """
    with np.errstate(divide="ignore"):
        corner = np.sqrt(cfg.max_lateral_accel_mps2 / np.abs(route.curvature_per_m))
    limit = np.minimum(corner, cfg.cruise_speed_mps)
    reach = math.ceil(cfg.speed_smoothing_s * cfg.cruise_speed_mps / _ARC_STEP_M)
    limit = minimum_filter1d(limit, 2 * reach + 1, mode="nearest")
    limit[route.stop_index] = 0.0
    # Hold the start speed for half a window, so the smoothed speed starts at it.
    hold = math.ceil(0.5 * cfg.speed_smoothing_s * cfg.start_speed_mps / _ARC_STEP_M) + 1
    limit[:hold] = np.minimum(limit[:hold], cfg.start_speed_mps)
    u = _rate_limited(limit**2, 2.0 * cfg.max_accel_mps2 * _ARC_STEP_M)
    u = _rate_limited(u[::-1], 2.0 * cfg.max_decel_mps2 * _ARC_STEP_M)[::-1]
    return np.sqrt(u)


def _rate_limited(u_limit: np.ndarray, step: float) -> np.ndarray:
    """``u[i+1] = min(u_limit[i+1], u[i] + step)`` from ``u[0] = u_limit[0]``, in closed form:
    ``u - step i`` is the running minimum of ``u_limit - step i``."""
    ramp = step * np.arange(len(u_limit))
    return ramp + np.minimum.accumulate(u_limit - ramp)


def speed_in_time(route: Route, v_arc: np.ndarray, cfg: VehicleConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Time grid (step _TIME_STEP_S over [0, duration_s]), distance and speed on it.

    Between grid points the speed profile has constant acceleration, so a step takes
    ``2 ds / (v_i + v_i+1)`` and the speed is linear in time; each stop adds its time at
    rest plus the window width (the smoothing eats half a width at each end). The speed
    is smoothed by a normalised Hann window (non-negative: the car never backs up, and a
    stop is exactly at rest for its duration) and integrated to the distance.
    """
    dt = 2.0 * _ARC_STEP_M / (v_arc[:-1] + v_arc[1:])
    t_arrive = np.r_[0.0, np.cumsum(dt)]
    rest = route.stop_duration_s + cfg.speed_smoothing_s
    delay = np.zeros(len(t_arrive))
    delay[route.stop_index + 1] = rest
    t_arrive += np.cumsum(delay)
    t_pts = np.insert(t_arrive, route.stop_index + 1, t_arrive[route.stop_index] + rest)
    v_pts = np.insert(v_arc, route.stop_index + 1, 0.0)
    # plan_route's route takes at least duration_s at cruise speed, so t_pts covers t.
    t = np.arange(math.floor(cfg.duration_s / _TIME_STEP_S + 1e-9) + 1) * _TIME_STEP_S
    half = math.ceil(0.5 * cfg.speed_smoothing_s / _TIME_STEP_S)
    window = np.hanning(2 * half + 3)[1:-1]
    window /= window.sum()
    v_raw = np.interp(np.r_[t[0] - _TIME_STEP_S * np.arange(half, 0, -1), t, t[-1] + _TIME_STEP_S * np.arange(1, half + 1)],
                      t_pts, v_pts)
    v = np.convolve(v_raw, window, mode="valid")
    return t, cumulative_trapezoid(v, t, initial=0.0), v


def vehicle_motion(cfg: TrajectoryConfig, rng: np.random.Generator) -> TruthMotion:
    """The car's truth motion from t = 0 to ``vehicle.duration_s``, drawn from ``rng``.

    Knots every ``1 / sample_rate_hz`` s; the IMU is ``body_height_m`` above the road.
    Roll is ``roll_gain * v^2 * curvature`` about body x (positive: left side up, the
    outside of a left turn).
    """
    vc = cfg.vehicle
    route = plan_route(vc, rng)
    t, dist, v = speed_in_time(route, speed_over_arc(route, vc), vc)
    n_knots = max(6, math.ceil(vc.duration_s * cfg.sample_rate_hz - 1e-9) + 1)  # 6: the quintic's least
    t_k = np.linspace(0.0, vc.duration_s, n_knots)
    # Cubic interpolation along the route: the linear one's millimetre kinks, twice
    # differentiated between knots 0.05 s apart, would add ~0.2 m/s^2 of acceleration.
    columns = np.column_stack([route.xy_m, route.height_m, route.heading_rad, route.grade, route.curvature_per_m])
    x, y, height, heading, grade, curvature = make_interp_spline(route.s_m, columns, k=3)(np.interp(t_k, t, dist)).T
    roll = math.radians(vc.roll_gain_deg_per_mps2) * np.interp(t_k, t, v) ** 2 * curvature
    gradient = grade[:, None] * np.column_stack([np.cos(heading), np.sin(heading)])
    R_BtoG = terrain_following_rotation(heading, gradient) * Rotation.from_rotvec(roll[:, None] * np.array([1.0, 0.0, 0.0]))
    p = np.column_stack([x, y, height + cfg.body_height_m])
    return TruthMotion(t_k, p, R_BtoG, at_rest_ends=False)
