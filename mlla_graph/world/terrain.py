"""Terrain: a digital elevation model (DEM) z = h(x, y) over the scene, in G (z up).

The relief is a Gaussian random field made by FFT spectral synthesis (gentle relief plus
small-scale roughness); craters are then carved into the grid. Heights and slopes come
from a bicubic interpolating spline (C2-smooth), built once per terrain; the line-of-sight
test uses a vectorised bilinear lookup on the same grid, which is much faster.

Grid convention: ``heights_m[i, j]`` is the height at ``(x_m[i], y_m[j])`` (numpy
``indexing='ij'``), with uniformly spaced, increasing ``x_m`` and ``y_m``.
"""

from __future__ import annotations

import numpy as np
from scipy.fft import irfft2, next_fast_len, rfft2
from scipy.interpolate import RectBivariateSpline
from scipy.spatial import cKDTree

from mlla_graph.config import CraterConfig, SceneConfig
from mlla_graph.types import LandmarkClass, Landmarks

# Outer edge of a rimmed crater's raised rim (ejecta) fall-off, in crater radii. The rim
# height outside the crest falls off as r^-3 (ejecta thickness law, McGetchin et al. 1973),
# shifted to reach zero at this radius so the profile is continuous.
RIM_EXTENT_RADII = 3.0
# The sight-line test first samples this much of each segment next to the target [m].
_NEAR_TARGET_M = 20.0


class Terrain:
    """A height field over a uniform rectangular grid in G.

    ``x_m`` (nx,) and ``y_m`` (ny,) are the grid axes [m], uniformly spaced and increasing,
    at least 4 points each; ``heights_m`` (nx, ny) are the heights [m], ``heights_m[i, j]``
    at ``(x_m[i], y_m[j])``.
    """

    def __init__(self, x_m: np.ndarray, y_m: np.ndarray, heights_m: np.ndarray) -> None:
        x = _grid_axis(x_m, "x_m")
        y = _grid_axis(y_m, "y_m")
        h = np.array(heights_m, dtype=float)
        if h.shape != (len(x), len(y)):
            raise ValueError(f"heights_m must have shape (len(x_m), len(y_m)) = {(len(x), len(y))}, got {h.shape}")
        if not np.all(np.isfinite(h)):
            raise ValueError("heights_m must be finite")
        for a in (x, y, h):
            a.flags.writeable = False
        self._x, self._y, self._h = x, y, h
        self._dx = float(x[1] - x[0])
        self._dy = float(y[1] - y[0])
        # Per cell, float32, for bilinear lookups: the corner heights h00 and h01 and the
        # steps h10 - h00 and h11 - h01 along x (what every lookup would subtract anew).
        h32 = h.astype(np.float32)
        h00, h10, h01, h11 = h32[:-1, :-1], h32[1:, :-1], h32[:-1, 1:], h32[1:, 1:]
        self._cells = np.stack([h00, h10 - h00, h01, h11 - h01], axis=-1).reshape(-1, 4)
        self._spline = RectBivariateSpline(x, y, h, kx=3, ky=3, s=0)

    @classmethod
    def from_heights(cls, x_grid: np.ndarray, y_grid: np.ndarray, heights: np.ndarray) -> "Terrain":
        """A terrain from explicit grid heights, ``heights[i, j]`` at ``(x_grid[i], y_grid[j])``."""
        return cls(x_grid, y_grid, heights)

    @property
    def x_m(self) -> np.ndarray:
        return self._x

    @property
    def y_m(self) -> np.ndarray:
        return self._y

    @property
    def heights_m(self) -> np.ndarray:
        return self._h

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        """(x_min, x_max, y_min, y_max) of the grid [m]."""
        return float(self._x[0]), float(self._x[-1]), float(self._y[0]), float(self._y[-1])

    def contains(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """True where (x, y) lies inside the grid (bounds included)."""
        x0, x1, y0, y1 = self.bounds
        x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
        return (x >= x0) & (x <= x1) & (y >= y0) & (y <= y1)

    def height(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Terrain height h(x, y) [m] at points in G (any broadcastable shapes)."""
        x, y = self._checked_points(x, y)
        return self._spline.ev(x.ravel(), y.ravel()).reshape(x.shape)

    def gradient(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Slopes (dh/dx, dh/dy) [-] of the same spline as ``height``."""
        x, y = self._checked_points(x, y)
        xf, yf = x.ravel(), y.ravel()
        return (
            self._spline.ev(xf, yf, dx=1, dy=0).reshape(x.shape),
            self._spline.ev(xf, yf, dx=0, dy=1).reshape(x.shape),
        )

    def line_of_sight_clear(
        self,
        p_from: np.ndarray,
        p_to: np.ndarray,
        step_m: float = 1.0,
        clearance_m: float = 0.0,
        end_skip_m: float | np.ndarray = 0.5,
    ) -> np.ndarray:
        """Whether the segments from ``p_from`` (3,) to each ``p_to`` (N, 3) clear the terrain.

        The segment is sampled every ``step_m`` of horizontal distance, starting one step
        from ``p_from`` and stopping ``end_skip_m`` (scalar or (N,)) short of the target, so
        a target lying on the surface does not hide itself. A sample blocks the sight line
        where it lies below the terrain plus ``clearance_m``. Heights come from a bilinear
        lookup on the grid; samples outside the grid take the nearest edge height.
        Returns (N,) bool, True where nothing blocks.
        """
        p_from = np.asarray(p_from, dtype=float)
        p_to = np.asarray(p_to, dtype=float)
        if p_from.shape != (3,):
            raise ValueError(f"p_from must have shape (3,), got {p_from.shape}")
        if p_to.ndim != 2 or p_to.shape[1] != 3:
            raise ValueError(f"p_to must have shape (N, 3), got {p_to.shape}")
        if not step_m > 0:
            raise ValueError(f"step_m must be positive, got {step_m}")
        n_targets = len(p_to)
        skip = np.broadcast_to(np.asarray(end_skip_m, dtype=float), (n_targets,))
        delta = p_to - p_from
        horiz = np.hypot(delta[:, 0], delta[:, 1])
        n_samples = np.floor(np.maximum(horiz - skip, 0.0) / step_m).astype(np.int64)
        with np.errstate(divide="ignore", invalid="ignore"):
            per_sample = np.where(horiz > 0, step_m / horiz, 0.0)
        # Two passes: the part next to the target, where grazing sight lines are most often
        # blocked, then the rest for the sight lines still clear.
        k_split = np.maximum(n_samples - int(np.ceil(_NEAR_TARGET_M / step_m)), 1)
        clear = ~self._any_sample_blocked(p_from, delta, per_sample, k_split, n_samples, clearance_m)
        rest = np.flatnonzero(clear & (k_split > 1))
        if len(rest):
            clear[rest] = ~self._any_sample_blocked(
                p_from, delta[rest], per_sample[rest], np.ones(len(rest), np.int64), k_split[rest] - 1, clearance_m
            )
        return clear

    def _any_sample_blocked(
        self,
        p_from: np.ndarray,
        delta: np.ndarray,
        per_sample: np.ndarray,
        k_first: np.ndarray,
        k_last: np.ndarray,
        clearance_m: float,
    ) -> np.ndarray:
        """(N,) True where a sample p_from + k * per_sample * delta, k = k_first..k_last, lies
        below the terrain plus clearance_m. Works in float32 grid units (fast gathers;
        float32 resolves 1e-4 of a cell and 1e-6 m at these scales)."""
        n = len(delta)
        counts = np.maximum(k_last - k_first + 1, 0)
        total = int(counts.sum())
        if total == 0:
            return np.zeros(n, dtype=bool)
        owner = np.repeat(np.arange(n), counts)
        k = (np.arange(total) - np.repeat(np.cumsum(counts) - counts - k_first, counts)).astype(np.float32)
        # Rows x, y in grid units and z of the ray, all three gathered and stepped at once.
        step = np.stack([delta[:, 0] * per_sample / self._dx, delta[:, 1] * per_sample / self._dy, delta[:, 2] * per_sample])
        start = np.array(
            [(p_from[0] - self._x[0]) / self._dx, (p_from[1] - self._y[0]) / self._dy, p_from[2] - clearance_m], np.float32
        )
        ray = np.take(step.astype(np.float32), owner, axis=1)
        ray *= k
        ray += start[:, None]
        blocked_sample = ray[2] < self._bilinear_grid(ray[0], ray[1])
        return np.bincount(owner[blocked_sample], minlength=n) > 0

    def grid_height(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Bilinear height [m] of the DEM grid at points in G, as ``line_of_sight_clear``
        sees the terrain (float32 precision; points outside take the nearest edge)."""
        x, y = np.broadcast_arrays(np.asarray(x, dtype=float), np.asarray(y, dtype=float))
        fx = ((x.ravel() - self._x[0]) / self._dx).astype(np.float32)
        fy = ((y.ravel() - self._y[0]) / self._dy).astype(np.float32)
        return self._bilinear_grid(fx, fy).astype(float).reshape(x.shape)

    def _bilinear_grid(self, fx: np.ndarray, fy: np.ndarray) -> np.ndarray:
        """Bilinear heights at fractional grid coordinates (float32, modified in place),
        clamped to the grid."""
        nx, ny = self._h.shape
        np.clip(fx, 0.0, nx - 1, out=fx)
        np.clip(fy, 0.0, ny - 1, out=fy)
        ix = np.minimum(fx.astype(np.int32), nx - 2)
        iy = np.minimum(fy.astype(np.int32), ny - 2)
        # ix is fx truncated (or nx - 2), a float32 value itself: the float32 difference is exact.
        fx -= ix.astype(np.float32)
        fy -= iy.astype(np.float32)
        h00, dx0, h01, dx1 = np.take(self._cells, ix * (ny - 1) + iy, axis=0).T
        low = h00 + fx * dx0
        high = h01 + fx * dx1
        high -= low
        high *= fy
        high += low
        return high

    def _checked_points(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        x, y = np.broadcast_arrays(np.asarray(x, dtype=float), np.asarray(y, dtype=float))
        if not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
            raise ValueError("terrain query points must be finite")
        inside = self.contains(x, y)
        if not np.all(inside):
            x0, x1, y0, y1 = self.bounds
            raise ValueError(
                f"{int(np.size(inside) - np.count_nonzero(inside))} terrain query point(s) outside the DEM "
                f"x in [{x0}, {x1}], y in [{y0}, {y1}] m"
            )
        return x, y


def _grid_axis(values: np.ndarray, name: str) -> np.ndarray:
    a = np.array(values, dtype=float)
    if a.ndim != 1 or len(a) < 4:
        raise ValueError(f"{name} must be 1-D with at least 4 points, got shape {a.shape}")
    step = np.diff(a)
    if not np.all(np.isfinite(a)) or step[0] <= 0 or not np.allclose(step, step[0], rtol=1e-6, atol=0.0):
        raise ValueError(f"{name} must be finite, increasing and uniformly spaced")
    return a


def scene_grid_axes(cfg: SceneConfig) -> tuple[np.ndarray, np.ndarray]:
    """Grid axes (x_m, y_m) covering the scene, centred on the origin.

    The spacing is ``dem_spacing_m`` adjusted (at most by half a cell over the extent) so
    the grid ends exactly on the scene edges.
    """
    axes = []
    for extent in cfg.size_m:
        n = int(round(extent / cfg.dem_spacing_m)) + 1
        if n < 4:
            raise ValueError(f"scene extent {extent} m holds fewer than 4 DEM points at {cfg.dem_spacing_m} m spacing")
        axes.append(np.linspace(-0.5 * extent, 0.5 * extent, n))
    return axes[0], axes[1]


def gaussian_random_field(
    shape: tuple[int, int], spacing_m: tuple[float, float], rms_m: float, corr_length_m: float, rng: np.random.Generator
) -> np.ndarray:
    """Zero-mean Gaussian random field with covariance rms^2 exp(-r^2 / L^2), L = corr_length_m.

    Made by filtering white noise in the Fourier domain (spectral synthesis) on a grid
    padded by 2 L on each side, so the FFT's periodic wrap-around does not correlate
    opposite edges; then rescaled so its sample RMS is exactly ``rms_m``. The white noise
    is always drawn, so the generator advances the same way whatever ``rms_m`` is.
    """
    nx, ny = shape
    dx, dy = spacing_m
    pad_x = int(np.ceil(2.0 * corr_length_m / dx))
    pad_y = int(np.ceil(2.0 * corr_length_m / dy))
    big_x, big_y = next_fast_len(nx + 2 * pad_x, real=True), next_fast_len(ny + 2 * pad_y, real=True)
    white = rng.standard_normal((big_x, big_y))
    kx = 2.0 * np.pi * np.fft.fftfreq(big_x, d=dx)
    ky = 2.0 * np.pi * np.fft.rfftfreq(big_y, d=dy)
    # A Gaussian kernel of sigma L/2 gives the covariance exp(-r^2/L^2); its transfer
    # function is exp(-k^2 (L/2)^2 / 2).
    transfer = np.exp(-(kx[:, None] ** 2 + ky[None, :] ** 2) * corr_length_m**2 / 8.0)
    field = irfft2(rfft2(white) * transfer, s=(big_x, big_y))[pad_x : pad_x + nx, pad_y : pad_y + ny]
    field = field - field.mean()
    std = field.std()
    if rms_m == 0.0 or std == 0.0:
        return np.zeros(shape)
    return field * (rms_m / std)


def generate_relief(cfg: SceneConfig, rng: np.random.Generator) -> Terrain:
    """The scene's crater-free relief: gentle relief plus small roughness, from ``rng``."""
    x, y = scene_grid_axes(cfg)
    spacing = (float(x[1] - x[0]), float(y[1] - y[0]))
    shape = (len(x), len(y))
    relief = gaussian_random_field(shape, spacing, cfg.relief_rms_m, cfg.relief_corr_length_m, rng)
    rough = gaussian_random_field(shape, spacing, cfg.roughness_rms_m, cfg.roughness_corr_length_m, rng)
    return Terrain(x, y, relief + rough)


def crater_profile(rho: np.ndarray, depth_m: float, rim_m: float) -> np.ndarray:
    """Height change [m] of a crater at normalised radius rho = r / R (R the rim radius).

    Inside (rho < 1) a parabolic bowl from -depth_m at the centre up to +rim_m at the crest;
    outside, a rim fall-off rim_m (rho^-3 - E^-3) / (1 - E^-3) that reaches zero at
    E = RIM_EXTENT_RADII. A flat (rimless) crater is rim_m = 0. Heights are relative to
    the undisturbed surface, the crater's rim plane.
    """
    rho = np.asarray(rho, dtype=float)
    tail = RIM_EXTENT_RADII**-3.0
    with np.errstate(divide="ignore", invalid="ignore"):
        outside = rim_m * np.clip((rho**-3.0 - tail) / (1.0 - tail), 0.0, None)
    return np.where(rho < 1.0, -depth_m + (depth_m + rim_m) * rho**2, outside)


def crater_shape(craters: Landmarks, cfg: CraterConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per crater: bowl depth, rim height and horizontal reach of its profile [m]."""
    diameter = craters.size_m[:, 0]
    rimmed = craters.cls == LandmarkClass.CRATER_RIMMED
    depth = cfg.depth_to_diameter * diameter
    rim = np.where(rimmed, cfg.rim_height_to_diameter * diameter, 0.0)
    reach = 0.5 * diameter * np.where(rimmed & (rim > 0), RIM_EXTENT_RADII, 1.0)
    return depth, rim, reach


def carve_craters(terrain: Terrain, craters: Landmarks, cfg: CraterConfig) -> tuple[Terrain, np.ndarray]:
    """Carve craters into a terrain; profiles of overlapping craters add up.

    Returns the carved terrain and, per crater, the height change (N,) [m] that the *other*
    craters cause at its centre: a crater's rim plane is the surface it formed on, i.e.
    the relief plus that change (a small crater inside a large one sits on its floor).
    """
    if len(craters) and not np.all(np.isin(craters.cls, (LandmarkClass.CRATER_RIMMED, LandmarkClass.CRATER_FLAT))):
        raise ValueError("carve_craters needs crater landmarks only")
    x, y = terrain.x_m, terrain.y_m
    heights = terrain.heights_m.copy()
    dz_centre = np.zeros(len(craters))
    if len(craters) == 0:
        return Terrain(x, y, heights), dz_centre
    depth, rim, reach = crater_shape(craters, cfg)
    radius = 0.5 * craters.size_m[:, 0]
    centres = craters.position_m[:, :2]
    influenced = cKDTree(centres).query_ball_point(centres, reach)
    i0 = np.searchsorted(x, centres[:, 0] - reach, side="left")
    i1 = np.searchsorted(x, centres[:, 0] + reach, side="right")
    j0 = np.searchsorted(y, centres[:, 1] - reach, side="left")
    j1 = np.searchsorted(y, centres[:, 1] + reach, side="right")
    for k in range(len(craters)):
        cx, cy = centres[k]
        if i1[k] > i0[k] and j1[k] > j0[k]:
            rho = np.hypot(x[i0[k] : i1[k], None] - cx, y[None, j0[k] : j1[k]] - cy) / radius[k]
            heights[i0[k] : i1[k], j0[k] : j1[k]] += crater_profile(rho, depth[k], rim[k])
        others = np.asarray([i for i in influenced[k] if i != k], dtype=np.int64)
        if len(others):
            rho_o = np.hypot(centres[others, 0] - cx, centres[others, 1] - cy) / radius[k]
            dz_centre[others] += crater_profile(rho_o, depth[k], rim[k])
    return Terrain(x, y, heights), dz_centre
