"""Stereo range model (paper §3.1.1 B, eq. 2-4; Sibley et al. 2007).

Depth from disparity: Z = B f / d with baseline B [m], focal length f [px] and disparity d
[px]. With disparity noise sigma_d [px]:

* bias (eq. 2): E[Z_bar] ~ Z (1 + sigma_d^2 / d^2); the correction is
  Z_hat = Z_bar - 1/2 sigma_d^2 d2Z/dd2 = Z_bar (1 - sigma_d^2 / d_bar^2);
* sigma (eq. 3-4): sigma_Z = Z^2 sigma_d / (B f).

The paper writes eq. 4 without a baseline, sigma_zz = Z^2 P / (2 f) with f and the pixel
pitch P in metres, i.e. Z^2 / (2 f_px). That is the formula above with B / sigma_d = 2 m/px;
the default config (B = 1 m, sigma_d = 0.5 px) reproduces it exactly.

Lateral (eq. 8): the bearing lies in a cone of full angle theta (3-sigma), so
sigma_x = sigma_y = Z tan(theta / 2) / 3.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mlla_graph.config import Config


@dataclass(frozen=True)
class StereoModel:
    baseline_m: float
    focal_px: float
    disparity_sigma_px: float
    min_range_m: float
    max_range_m: float
    bearing_cone_rad: float

    @classmethod
    def from_config(cls, cfg: Config) -> "StereoModel":
        return cls(
            baseline_m=cfg.stereo.baseline_m,
            focal_px=cfg.camera.focal_px,
            disparity_sigma_px=cfg.stereo.disparity_sigma_px,
            min_range_m=cfg.stereo.min_range_m,
            max_range_m=cfg.stereo.max_range_m,
            bearing_cone_rad=np.radians(cfg.stereo.bearing_cone_deg),
        )

    @property
    def bf(self) -> float:
        return self.baseline_m * self.focal_px

    def measure_depth(self, depth_m: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Simulated raw stereo depth Z_bar: noise on the disparity, then Z = B f / d."""
        d = self.bf / np.asarray(depth_m, dtype=float)
        d_meas = d + rng.normal(0.0, self.disparity_sigma_px, size=np.shape(d))
        # A disparity at or below zero is no measurement (infinitely far): NaN.
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(d_meas > 0, self.bf / d_meas, np.nan)

    def measure_depth_map(self, depth_m: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """A simulated stereo depth map: ``measure_depth`` at every pixel of a true depth map
        (one draw a pixel, so the noise a pixel reads does not depend on which pixels are
        read); the sky (NaN) and non-positive depths stay NaN."""
        with np.errstate(divide="ignore", invalid="ignore"):
            return self.measure_depth(np.where(np.asarray(depth_m) > 0, depth_m, np.nan), rng)

    def correct_depth(self, depth_raw_m: np.ndarray) -> np.ndarray:
        """Bias-corrected depth Z_hat (eq. 2)."""
        z = np.asarray(depth_raw_m, dtype=float)
        d = self.bf / z
        return z * (1.0 - self.disparity_sigma_px**2 / d**2)

    def sigma_depth(self, depth_m: np.ndarray) -> np.ndarray:
        """Depth standard deviation sigma_Z (eq. 4) [m]."""
        return np.asarray(depth_m, dtype=float) ** 2 * self.disparity_sigma_px / self.bf

    def sigma_lateral(self, range_m: np.ndarray) -> np.ndarray:
        """Lateral standard deviation from the bearing cone (eq. 8) [m]."""
        return np.asarray(range_m, dtype=float) * np.tan(0.5 * self.bearing_cone_rad) / 3.0

    def in_range(self, range_m: np.ndarray) -> np.ndarray:
        r = np.asarray(range_m, dtype=float)
        return (r >= self.min_range_m) & (r <= self.max_range_m)
