"""Ground-truth motion of the body B in G: the commanded traverse or a TUM file, as splines.

``TruthMotion`` is continuous in time: positions are a quintic spline (C4) through knots,
orientations a ``scipy`` ``RotationSpline`` (continuous angular rate and angular
acceleration), so the IMU derived from it by inverse kinematics is smooth.
``commanded_motion`` builds the paper's 241 m traverse over a terrain; ``tum_motion``
splines a recorded trajectory (``t x y z qx qy qz qw``, read by ``data.tum``).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Protocol

import numpy as np
from scipy.integrate import cumulative_simpson
from scipy.interpolate import CubicSpline, make_interp_spline
from scipy.spatial.transform import Rotation, RotationSpline

from mlla_graph import ConfigError, data_error
from mlla_graph.config import TrajectoryConfig
from mlla_graph.data.tum import read_tum
from mlla_graph.types import NavState, Trajectory

_SPLINE_DEGREE = 5
_TIME_TOL_S = 1e-9
_ARC_SAMPLES_PER_M = 100  # dense sampling of the planar path for its arc length


class Terrain(Protocol):
    """What the commanded motion needs of a terrain: vectorised height and gradient."""

    def height(self, x: np.ndarray, y: np.ndarray) -> np.ndarray: ...

    def gradient(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]: ...


class TruthMotion:
    """Continuous-time pose of B in G, interpolated through knots.

    All methods take a time array (s) inside ``[t_start, t_end]`` and are vectorised;
    vectors are in G except ``angular_rate_B`` (angular velocity of B w.r.t. G, in B).
    ``at_rest_ends`` pins velocity and acceleration to zero at both ends of the position
    spline (a traverse that starts and stops at rest); otherwise the spline's default
    not-a-knot end conditions apply.
    """

    def __init__(
        self, t_s: np.ndarray, p_BinG_m: np.ndarray, R_BtoG: Rotation, at_rest_ends: bool = False
    ) -> None:
        t_s = np.asarray(t_s, dtype=float)
        p_BinG_m = np.asarray(p_BinG_m, dtype=float)
        if t_s.ndim != 1 or len(t_s) < _SPLINE_DEGREE + 1:
            raise ValueError(f"TruthMotion needs at least {_SPLINE_DEGREE + 1} knots")
        if p_BinG_m.shape != (len(t_s), 3) or len(R_BtoG) != len(t_s):
            raise ValueError("TruthMotion knots: t (N,), p (N, 3) and N rotations expected")
        if np.any(np.diff(t_s) <= 0):
            raise ValueError("TruthMotion knot times must be strictly increasing")
        bc = ([(1, np.zeros(3)), (2, np.zeros(3))],) * 2 if at_rest_ends else None
        self._p = make_interp_spline(t_s, p_BinG_m, k=_SPLINE_DEGREE, bc_type=bc)
        self._v = self._p.derivative(1)
        self._a = self._p.derivative(2)
        # RotationSpline's first derivative is the body-frame rate of the interpolated
        # R_BtoG (R(t) = R_i Exp(r(t)), rate = J_r(r) r'); tests check it against finite
        # differences of R_BtoG(t).
        self._R = RotationSpline(t_s, R_BtoG)
        self._t_knots = t_s

    @property
    def t_start(self) -> float:
        return float(self._t_knots[0])

    @property
    def t_end(self) -> float:
        return float(self._t_knots[-1])

    @property
    def knot_times(self) -> np.ndarray:
        return self._t_knots.copy()

    def _times(self, t_s) -> np.ndarray:
        t = np.atleast_1d(np.asarray(t_s, dtype=float))
        if t.ndim != 1:
            raise ValueError("times must be a scalar or a 1-D array")
        if t.size and (t.min() < self.t_start - _TIME_TOL_S or t.max() > self.t_end + _TIME_TOL_S):
            raise ValueError(
                f"times [{t.min():.6f}, {t.max():.6f}] s outside the motion "
                f"[{self.t_start:.6f}, {self.t_end:.6f}] s"
            )
        return np.clip(t, self.t_start, self.t_end)

    def position(self, t_s) -> np.ndarray:
        """p_BinG (N, 3) [m]."""
        return self._p(self._times(t_s))

    def velocity(self, t_s) -> np.ndarray:
        """v_BinG (N, 3) [m/s]."""
        return self._v(self._times(t_s))

    def acceleration(self, t_s) -> np.ndarray:
        """a_BinG (N, 3) [m/s^2], kinematic (no gravity)."""
        return self._a(self._times(t_s))

    def rotation(self, t_s) -> Rotation:
        """R_BtoG, a Rotation of length N."""
        return self._R(self._times(t_s))

    def angular_rate_B(self, t_s) -> np.ndarray:
        """omega of B w.r.t. G, in B (N, 3) [rad/s]."""
        return self._R(self._times(t_s), 1)

    def trajectory(self, t_s) -> Trajectory:
        """Sampled poses and velocities (quaternions canonical, w >= 0)."""
        t = self._times(t_s)
        return Trajectory(
            t_s=t,
            p_BinG_m=self.position(t),
            q_BtoG=self.rotation(t).as_quat(canonical=True),
            v_BinG_mps=self.velocity(t),
        )

    def nav_state(self, t_s: float) -> NavState:
        """The true navigation state at one time (biases zero: they belong to the IMU)."""
        t = self._times(t_s)
        return NavState(
            t_s=float(t[0]),
            q_BtoG=self.rotation(t).as_quat(canonical=True)[0],
            p_BinG_m=self.position(t)[0],
            v_BinG_mps=self.velocity(t)[0],
        )


# --- commanded traverse -------------------------------------------------------------


def _smoothstep_distance(u: np.ndarray) -> np.ndarray:
    """Integral from 0 to u of the quintic smoothstep 10u^3 - 15u^4 + 6u^5 (u in [0, 1])."""
    return u**4 * (2.5 - 3.0 * u + u**2)


def arc_length_profile(t_s: np.ndarray, length_m: float, speed_mps: float, ramp_s: float) -> np.ndarray:
    """Distance along the path at times t (s from the start) [m].

    The speed rises from rest to ``speed_mps`` over ``ramp_s`` with a quintic smoothstep
    (speed C2: acceleration and jerk continuous), cruises, and falls back to rest; the
    ramps cover ``speed * ramp_s / 2`` each, so the duration is ``length/speed + ramp_s``.
    """
    duration = length_m / speed_mps + ramp_s
    t = np.clip(np.asarray(t_s, dtype=float), 0.0, duration)
    if ramp_s == 0.0:
        return speed_mps * t
    ramp_m = 0.5 * speed_mps * ramp_s
    up = speed_mps * ramp_s * _smoothstep_distance(np.clip(t / ramp_s, 0.0, 1.0))
    down = length_m - speed_mps * ramp_s * _smoothstep_distance(np.clip((duration - t) / ramp_s, 0.0, 1.0))
    cruise = ramp_m + speed_mps * (t - ramp_s)
    return np.where(t < ramp_s, up, np.where(t > duration - ramp_s, down, cruise))


class _PlanarPath:
    """Waypoint path in (x, y), parametrised by horizontal arc length, scaled about its start.

    A natural cubic spline in the chord-length parameter (C2, zero curvature at the ends),
    reparametrised by arc length (dense Simpson integration, inverted by a cubic spline)
    and scaled about the first waypoint so that its length is ``length_m``.
    """

    def __init__(self, waypoints_m: np.ndarray, length_m: float) -> None:
        chords = np.linalg.norm(np.diff(waypoints_m, axis=0), axis=1)
        if np.any(chords <= 0):
            raise ConfigError("trajectory.waypoints_m: consecutive waypoints must differ")
        u_knots = np.r_[0.0, np.cumsum(chords)]
        self._xy = CubicSpline(u_knots, waypoints_m, bc_type="natural")
        n = max(2001, int(_ARC_SAMPLES_PER_M * u_knots[-1]))
        u = np.linspace(0.0, u_knots[-1], n)
        ds_du = np.linalg.norm(self._xy(u, 1), axis=1)
        arc = np.r_[0.0, cumulative_simpson(ds_du, x=u)]
        self._scale = length_m / arc[-1]
        self._u_of_arc = make_interp_spline(arc * self._scale, u, k=3)
        self._origin = waypoints_m[0]

    def at(self, arc_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(x, y) positions (N, 2) [m] and headings (N,) [rad, from east, CCW] at arc lengths."""
        u = self._u_of_arc(arc_m)
        xy = self._origin + self._scale * (self._xy(u) - self._origin)
        d = self._xy(u, 1)
        return xy, np.arctan2(d[:, 1], d[:, 0])


def footprint_terrain(terrain: Terrain, xy: np.ndarray, size_m: float, n_side: int) -> tuple[np.ndarray, np.ndarray]:
    """Terrain height (N,) and gradient (N, 2) averaged over an axis-aligned square footprint.

    The average uses an ``n_side`` x ``n_side`` midpoint rule over the square of side
    ``size_m`` centred on each point; the averaged gradient is the exact gradient of the
    averaged height (averaging is linear).
    """
    offsets = ((np.arange(n_side) + 0.5) / n_side - 0.5) * size_m
    ox, oy = (g.ravel() for g in np.meshgrid(offsets, offsets))
    x = (xy[:, 0:1] + ox).ravel()
    y = (xy[:, 1:2] + oy).ravel()
    shape = (len(xy), n_side * n_side)

    def mean(values) -> np.ndarray:
        return np.asarray(values, dtype=float).reshape(shape).mean(axis=1)

    gx, gy = terrain.gradient(x, y)
    return mean(terrain.height(x, y)), np.column_stack([mean(gx), mean(gy)])


def terrain_following_rotation(heading_rad: np.ndarray, grad: np.ndarray) -> Rotation:
    """R_BtoG with body z along the terrain normal and body x along the heading on the terrain.

    Body x is the surface tangent above the horizontal heading, ``(cos, sin, grad . (cos, sin))``:
    the direction of motion of a point that follows the terrain along that heading.
    """
    z_B = np.column_stack([-grad[:, 0], -grad[:, 1], np.ones(len(grad))])
    z_B /= np.linalg.norm(z_B, axis=1, keepdims=True)
    c, s = np.cos(heading_rad), np.sin(heading_rad)
    x_B = np.column_stack([c, s, grad[:, 0] * c + grad[:, 1] * s])
    x_B /= np.linalg.norm(x_B, axis=1, keepdims=True)
    y_B = np.cross(z_B, x_B)
    return Rotation.from_matrix(np.stack([x_B, y_B, z_B], axis=2))


def commanded_motion(cfg: TrajectoryConfig, terrain: Terrain) -> TruthMotion:
    """The commanded traverse: waypoint path, smooth speed profile, terrain following.

    Horizontal path length ``cfg.length_m``; starts and stops at rest; z is the terrain
    averaged over the wheelbase footprint plus ``body_height_m``; yaw follows the path
    heading, pitch and roll put body z on the averaged terrain normal. Knots every
    ``1 / sample_rate_hz`` s (the last one exactly at the end).
    """
    if cfg.speed_mps * cfg.ramp_s > cfg.length_m:
        raise ConfigError(
            f"trajectory: speed_mps * ramp_s = {cfg.speed_mps * cfg.ramp_s:g} m exceeds length_m = "
            f"{cfg.length_m:g} m (the start and stop ramps would overlap)"
        )
    path = _PlanarPath(np.asarray(cfg.waypoints_m, dtype=float), cfg.length_m)
    duration = cfg.length_m / cfg.speed_mps + cfg.ramp_s
    n_knots = max(_SPLINE_DEGREE + 1, math.ceil(duration * cfg.sample_rate_hz - 1e-9) + 1)
    t = np.linspace(0.0, duration, n_knots)
    xy, heading = path.at(arc_length_profile(t, cfg.length_m, cfg.speed_mps, cfg.ramp_s))
    h, grad = footprint_terrain(terrain, xy, cfg.terrain_filter_m, cfg.terrain_filter_samples)
    p = np.column_stack([xy, h + cfg.body_height_m])
    return TruthMotion(t, p, terrain_following_rotation(heading, grad), at_rest_ends=True)


# --- TUM files -------------------------------------------------------------------------


def tum_motion(path: str | Path) -> TruthMotion:
    """A TruthMotion splined through the poses of a TUM file (see ``read_tum``)."""
    traj = read_tum(path)
    if len(traj) < _SPLINE_DEGREE + 1:
        raise data_error(path, f"needs at least {_SPLINE_DEGREE + 1} poses for the motion spline, got {len(traj)}")
    return TruthMotion(traj.t_s, traj.p_BinG_m, Rotation.from_quat(traj.q_BtoG))


def build_motion(cfg: TrajectoryConfig, terrain: Terrain | None) -> TruthMotion:
    """The truth motion the config asks for: the commanded traverse over ``terrain`` or a
    TUM file (which needs no terrain). The vehicle source is ``sim.vehicle.vehicle_motion``."""
    if cfg.source == "tum":
        if cfg.tum_file is None:  # TrajectoryConfig refuses source 'tum' without one
            raise ConfigError("trajectory: source 'tum' needs tum_file")
        return tum_motion(cfg.tum_file)
    if terrain is None:  # Config refuses source 'spline' with camera.enabled false, which builds no terrain
        raise ConfigError("trajectory: the commanded traverse follows the lunar terrain, and there is none (camera.enabled false)")
    return commanded_motion(cfg, terrain)
