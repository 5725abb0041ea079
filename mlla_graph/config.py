"""Configuration: one pydantic model per component, unknown keys are errors.

Every field's unit is in its name or its description; angles are in degrees here (the
config boundary) and converted once by the ``*_rad`` properties. The defaults are the
paper's scenario; ``configs/paper.yaml`` spells them out with their sources.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from mlla_graph import ConfigError

Vec2 = tuple[float, float]
Vec3 = tuple[float, float, float]


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class SceneConfig(_Section):
    """The synthetic 250 m x 250 m lunar scene (paper §3.1)."""
    size_m: Vec2 = Field((250.0, 250.0), description="scene extent east x north, centred on the origin [m]")
    dem_spacing_m: float = Field(0.5, gt=0, description="DEM grid spacing [m]")
    relief_rms_m: float = Field(1.2, ge=0, description="RMS height of the gentle relief [m]")
    relief_corr_length_m: float = Field(40.0, gt=0, description="correlation length of the relief [m]")
    roughness_rms_m: float = Field(0.03, ge=0, description="RMS height of small-scale roughness [m]")
    roughness_corr_length_m: float = Field(2.0, gt=0, description="correlation length of roughness [m]")


class CraterConfig(_Section):
    """Craters: power-law size-frequency near the lunar equilibrium density."""
    equilibrium_coeff_per_m2: float = Field(
        0.0794, ge=0,
        description="cumulative density N(>=D) = coeff * D^-slope [1/m^2], D in m (lunar equilibrium: 10^-1.1 per km^2 with D in km)",
    )
    density_fraction: float = Field(1.0, ge=0, description="fraction of the equilibrium density [-]")
    slope_index: float = Field(2.0, gt=0, description="cumulative size-frequency slope [-]")
    min_diameter_m: float = Field(1.0, gt=0, description="smallest crater in the scene [m] (issue: sizes ~1-30 m)")
    max_diameter_m: float = Field(30.0, gt=0, description="largest crater in the scene [m]")
    rimmed_fraction: float = Field(0.5, ge=0, le=1, description="fraction of craters with a raised rim [-]")
    depth_to_diameter: float = Field(0.1, ge=0, description="bowl depth over diameter [-]")
    rim_height_to_diameter: float = Field(0.03, ge=0, description="rim height over diameter, rimmed craters [-]")

    @model_validator(mode="after")
    def _range(self) -> "CraterConfig":
        if self.max_diameter_m <= self.min_diameter_m:
            raise ValueError("max_diameter_m must exceed min_diameter_m")
        return self


class RockConfig(_Section):
    """Rocks: ellipsoids with power-law sizes, clustered in fields."""
    density_per_m2: float = Field(0.02, ge=0, description="rocks with size >= min_size_m [1/m^2] (chosen: sparse, paper §3.1)")
    slope_index: float = Field(2.5, gt=0, description="cumulative size-frequency slope [-]")
    min_size_m: float = Field(0.2, gt=0, description="smallest rock (horizontal extent) [m] (issue: ~0.2-3 m)")
    max_size_m: float = Field(3.0, gt=0, description="largest rock [m]")
    n_fields: int = Field(6, ge=0, description="number of rock fields (clusters) [-]")
    field_radius_m: float = Field(15.0, gt=0, description="1-sigma radius of a rock field [m]")
    fraction_in_fields: float = Field(0.7, ge=0, le=1, description="fraction of rocks placed in fields [-]")
    aspect_y_range: Vec2 = Field((0.6, 1.0), description="size_y / size_x range [-]")
    aspect_z_range: Vec2 = Field((0.4, 0.8), description="size_z / size_x range [-]")
    burial_fraction: float = Field(0.3, ge=0, lt=1, description="fraction of a rock's height below the surface [-]")

    @model_validator(mode="after")
    def _range(self) -> "RockConfig":
        if self.max_size_m <= self.min_size_m:
            raise ValueError("max_size_m must exceed min_size_m")
        return self


class OrbitalMapConfig(_Section):
    """The prior orbital landmark map (1 m GSD) and its correlated error (paper eq. 9)."""
    min_crater_diameter_m: float = Field(2.0, gt=0, description="smallest crater resolved at 1 m GSD [m]")
    min_rock_size_m: float = Field(1.0, gt=0, description="smallest rock resolved at 1 m GSD, helped by its shadow [m]")
    sigma_m: Vec3 = Field((0.5, 0.5, 0.5), description="per-axis map position error sigma [m] (paper eq. 9, footnote 1)")
    rho_xy: float = Field(0.7, gt=-1, lt=1, description="horizontal error correlation [-] (paper footnote 1)")
    registration_bias_m: Vec3 = Field((0.0, 0.0, 0.0), description="common map offset [m]")
    size_sigma_rel: float = Field(0.05, ge=0, description="relative sigma of catalogued sizes [-]")


def _require_range(pair: Vec2, name: str) -> None:
    if pair[0] > pair[1]:
        raise ValueError(f"{name}: the first value (min) must not exceed the second (max)")


class VehicleConfig(_Section):
    """A car on city blocks (trajectory.source = vehicle; mlla_graph/sim/vehicle.py), drawn per seed."""
    duration_s: float = Field(480.0, gt=0, description="length of the drive [s] (issue: ~450-500 s, as a recorded car run)")
    start_heading_deg: float = Field(
        30.0,
        description="direction of the first street, counter-clockwise from east [deg] (chosen: off the G axes, so "
        "axis-aligned shortcuts show)"
    )
    block_length_m: Vec2 = Field(
        (80.0, 220.0), description="straight street between two corners, drawn uniformly in [min, max] per block [m] (city blocks)"
    )
    corner_radius_m: Vec2 = Field(
        (10.0, 15.0), description="smallest radius of each rounded 90 deg corner, drawn uniformly in [min, max] [m] (urban intersections)"
    )
    cruise_speed_mps: float = Field(10.0, gt=0, description="speed on the straights [m/s] (36 km/h, city traffic)")
    start_speed_mps: float = Field(7.5, gt=0, description="speed at the start of the run [m/s] (a recording begins with the car moving)")
    max_lateral_accel_mps2: float = Field(
        2.5, gt=0,
        description="lateral acceleration limit that sets the corner speed sqrt(a R) [m/s^2] (comfortable driving: 5.5 "
        "m/s at R = 12 m)"
    )
    max_accel_mps2: float = Field(1.5, gt=0, description="forward acceleration limit [m/s^2] (normal driving)")
    max_decel_mps2: float = Field(2.0, gt=0, description="braking limit [m/s^2] (normal driving)")
    speed_smoothing_s: float = Field(
        2.0, gt=0,
        description="full width of the Hann window smoothing the speed in time [s] (jerk <= 2 (accel + decel) / width: "
        "3.5 m/s^3)"
    )
    stop_probability: float = Field(
        0.2, ge=0, le=1,
        description="chance of a full stop before each corner [-] (traffic lights, stop signs)",
    )
    stop_duration_s: Vec2 = Field((3.0, 12.0), description="time at rest of a stop, drawn uniformly in [min, max] [s]")
    height_amplitude_m: float = Field(3.0, ge=0, description="amplitude of the road height, a sinusoid along the route [m] (mild grade)")
    height_wavelength_m: float = Field(
        800.0, gt=0, description="wavelength of the road height [m] (with height_amplitude_m: grade up to 2.4 %, pitch 1.4 deg)"
    )
    roll_gain_deg_per_mps2: float = Field(
        0.5, ge=0, description="body roll towards the outside of a turn per lateral acceleration [deg/(m/s^2)] (passenger cars ~0.5)"
    )

    @model_validator(mode="after")
    def _ranges(self) -> "VehicleConfig":
        _require_range(self.block_length_m, "block_length_m")
        _require_range(self.corner_radius_m, "corner_radius_m")
        _require_range(self.stop_duration_s, "stop_duration_s")
        if self.block_length_m[0] <= 0 or self.corner_radius_m[0] <= 0 or self.stop_duration_s[0] <= 0:
            raise ValueError("block_length_m, corner_radius_m and stop_duration_s must be positive")
        if self.start_speed_mps > self.cruise_speed_mps:
            raise ValueError("start_speed_mps must not exceed cruise_speed_mps")
        return self


class TrajectoryConfig(_Section):
    """The commanded 241 m traverse at ~1 m/s (paper §4)."""
    source: Literal["spline", "tum", "vehicle"] = Field(
        "spline", description="commanded spline over the terrain, a TUM file, or a car on city blocks (the vehicle section)"
    )
    tum_file: str | None = Field(None, description="TUM trajectory file (t x y z qx qy qz qw, SI units) when source = tum")
    length_m: float = Field(241.0, gt=0, description="horizontal path length [m]")
    speed_mps: float = Field(1.0, gt=0, description="cruise speed [m/s]")
    ramp_s: float = Field(3.0, ge=0, description="smooth start/stop duration [s]")
    waypoints_m: list[Vec2] = Field(
        default_factory=lambda: [(-90.0, -70.0), (-50.0, -30.0), (-30.0, 20.0), (10.0, 40.0), (50.0, 20.0), (80.0, 50.0)],
        description="commanded path shape in G (x, y) [m]; scaled about its start to length_m",
    )
    body_height_m: float = Field(0.8, gt=0, description="IMU height above the terrain [m]")
    terrain_filter_m: float = Field(1.5, gt=0, description="wheelbase: terrain smoothing under the rover [m]")
    terrain_filter_samples: int = Field(
        5, ge=1,
        description="terrain samples per side of the square footprint averaged under the rover [-] (midpoint rule; 0.3 m "
        "spacing resolves the 0.5 m DEM)"
    )
    sample_rate_hz: float = Field(20.0, gt=0, description="knot rate of the time splines [Hz]")
    truth_rate_hz: float = Field(
        10.0, gt=0, description="ground-truth sample rate without a camera (with one: the processed-frame times) [Hz]"
    )
    vehicle: VehicleConfig = VehicleConfig()

    @model_validator(mode="after")
    def _source(self) -> "TrajectoryConfig":
        if self.source == "tum" and not self.tum_file:
            raise ValueError("source 'tum' needs tum_file")
        if self.source == "spline" and len(self.waypoints_m) < 2:
            raise ValueError("waypoints_m needs at least 2 points")
        return self


class ImuConfig(_Section):
    """IMU model, paper eq. 1 (Table 1 was lost: noise densities chosen, tactical grade)."""
    rate_hz: float = Field(200.0, gt=0, description="sample rate [Hz] (paper §3.1.1)")
    accel_noise_density: float = Field(4.9e-4, ge=0, description="white noise [m/s^2/sqrt(Hz)] (chosen: 50 ug/sqrt(Hz), tactical grade)")
    gyro_noise_density: float = Field(1.45e-5, ge=0, description="white noise [rad/s/sqrt(Hz)] (chosen: ARW 0.05 deg/sqrt(h))")
    accel_bias_random_walk: float = Field(1.0e-5, ge=0, description="bias random walk [m/s^3/sqrt(Hz)] (chosen)")
    gyro_bias_random_walk: float = Field(1.0e-7, ge=0, description="bias random walk [rad/s^2/sqrt(Hz)] (chosen)")
    accel_bias_repeatability_mg: float = Field(1.0, ge=0, description="initial bias sigma [mg, 1 mg = 9.80665e-3 m/s^2] (paper footnote 2)")
    gyro_bias_repeatability_dph: float = Field(1.0, ge=0, description="initial bias sigma [deg/h] (paper footnote 2)")
    timing_jitter_s: float = Field(
        0.0, ge=0,
        description="sigma of each sample time about its nominal slot k / rate_hz, clipped to 0.45 / rate_hz [s] "
        "(0: regular sampling; intervals then scatter by sqrt(2) times this)",
    )
    dropout_fraction: float = Field(
        0.0, ge=0, lt=0.5, description="share of samples dropped, never two in a row (each leaves a doubled interval) [-]"
    )

    @model_validator(mode="after")
    def _jitter(self) -> "ImuConfig":
        if self.timing_jitter_s > 0.15 / self.rate_hz:
            raise ValueError("timing_jitter_s must not exceed 0.15 / rate_hz (the 0.45 / rate_hz clip that keeps the order at >= 3 sigma)")
        return self

    @property
    def regular_sampling(self) -> bool:
        """Samples exactly every 1 / rate_hz (no jitter, no dropouts)."""
        return self.timing_jitter_s == 0.0 and self.dropout_fraction == 0.0

    @property
    def accel_bias_repeatability_mps2(self) -> float:
        return self.accel_bias_repeatability_mg * 9.80665e-3

    @property
    def gyro_bias_repeatability_radps(self) -> float:
        return math.radians(self.gyro_bias_repeatability_dph) / 3600.0


class CameraConfig(_Section):
    """Left camera of the stereo pair (paper §3.1)."""
    enabled: bool = Field(
        True, description="simulate the lunar scene, its orbital map, frames and visual odometry (false: IMU, GNSS and truth only)"
    )
    width_px: int = Field(640, gt=0, description="image width [px] (paper §3.1)")
    height_px: int = Field(480, gt=0, description="image height [px] (paper §3.1)")
    hfov_deg: float = Field(60.0, gt=0, lt=180, description="horizontal field of view [deg] (paper §3.1)")
    pixel_pitch_m: float = Field(24e-6, gt=0, description="pixel pitch [m] (paper §3.1)")
    p_CinB_m: Vec3 = Field((0.5, 1.25, 0.075), description="left camera lever arm in B [m] (paper t^B_BC)")
    tilt_down_deg: float = Field(0.0, description="camera pitch below the body x axis [deg]")
    frame_rate_hz: float = Field(5.0, gt=0, description="processed (detection) frame rate [Hz]")

    @property
    def focal_px(self) -> float:
        return 0.5 * self.width_px / math.tan(0.5 * math.radians(self.hfov_deg))


class StereoConfig(_Section):
    """Stereo range model (paper eq. 2-4, 8; see mlla_graph/stereo.py)."""
    baseline_m: float = Field(
        1.0, gt=0,
        description="stereo baseline B [m] (chosen: with disparity_sigma_px 0.5 gives the paper's sigma_z = Z^2 P / (2 "
        "f))",
    )
    disparity_sigma_px: float = Field(0.5, gt=0, description="disparity noise sigma_d [px]")
    min_range_m: float = Field(1.6, gt=0, description="nearest usable stereo range [m] (paper §3.1.1)")
    max_range_m: float = Field(150.0, gt=0, description="farthest usable stereo range [m] (paper §3.1.1)")
    bearing_cone_deg: float = Field(1.0, gt=0, description="full angle of the bearing uncertainty cone, 3-sigma [deg] (paper eq. 8)")

    @model_validator(mode="after")
    def _range(self) -> "StereoConfig":
        if self.max_range_m <= self.min_range_m:
            raise ValueError("max_range_m must exceed min_range_m")
        return self


class RenderConfig(_Section):
    """Rendered camera images for the image detector (mlla_graph/sim/render.py)."""
    sun_elevation_deg: float = Field(7.5, gt=0, lt=90, description="solar elevation [deg] (paper §3.1: a high-latitude site)")
    sun_azimuth_deg: float = Field(
        135.0, ge=0, lt=360, description="solar azimuth, clockwise from north [deg] (chosen: the paper fixes it but does not give it)"
    )
    albedo: float = Field(0.12, gt=0, le=1, description="mean normal albedo of the regolith [-] (lunar maria ~0.07-0.12)")
    albedo_variation: float = Field(0.15, ge=0, description="relative RMS of the albedo texture [-]")
    albedo_corr_length_m: float = Field(1.0, gt=0, description="correlation length of the albedo texture [m]")
    shade_spacing_m: float = Field(0.25, gt=0, description="spacing of the shading raster (normals, shadows, albedo) [m]")
    shadow_step_m: float = Field(0.5, gt=0, description="step of the march towards the sun for terrain shadows [m]")
    shadow_length_m: float = Field(60.0, gt=0, description="longest terrain shadow looked for [m] (8 m of relief at 7.5 deg)")
    min_distance_m: float = Field(0.5, gt=0, description="first step of the terrain march from the camera [m]")
    max_distance_m: float = Field(160.0, gt=0, description="last step of the terrain march [m] (beyond the 150 m stereo range)")
    step_growth: float = Field(0.01, gt=0, description="relative growth of the terrain march steps [-] (1 % of the distance)")
    margin_px: int = Field(200, ge=0, description="border of the virtual level camera's image, for roll and pitch up to ~20 deg [px]")
    exposure: float = Field(
        9.0, gt=0,
        description="radiance to 8-bit scale [-] (chosen: level ground in sunlight 70-200 DN from near to far)",
    )
    noise_dn: float = Field(2.0, ge=0, description="sensor noise sigma [DN]")

    @model_validator(mode="after")
    def _ranges(self) -> "RenderConfig":
        if self.min_distance_m >= self.max_distance_m:
            raise ValueError("min_distance_m must be below max_distance_m")
        if self.shadow_step_m > self.shadow_length_m:
            raise ValueError("shadow_step_m must not exceed shadow_length_m")
        return self


class DetectorConfig(_Section):
    """The detector: the semantic camera with error injection, or YOLO26n on rendered images."""
    source: Literal["semantic", "yolo"] = Field(
        "semantic",
        description="'semantic': the paper's ground-truth detections with the errors below; 'yolo': YOLO26n on frames "
        "rendered under the low sun (render section), the semantic camera kept only to name each box's true landmark",
    )
    yolo_weights: str | None = Field(None, description="YOLO weights file (null: the shipped mlla_graph/detect/weights/yolo26n_lunar.pt)")
    yolo_confidence: float = Field(0.25, gt=0, lt=1, description="smallest YOLO confidence kept [-] (ultralytics' default)")
    truth_iou: float = Field(
        0.5, gt=0, le=1,
        description="a YOLO box names the true landmark whose visible pixels' box (the rendered instance buffer) it "
        "overlaps best at this IoU or more (evaluation only) [-]"
    )
    omission_rate: float = Field(0.0, ge=0, le=1, description="probability a visible landmark is missed [-]")
    commission_rate: float = Field(0.0, ge=0, description="false positives per frame, Poisson mean [-]")
    class_confusion: float = Field(0.0, ge=0, le=1, description="probability a detection gets a wrong class [-]")
    size_noise_rel: float = Field(0.05, ge=0, description="relative sigma of the box size [-]")
    bbox_noise_px: float = Field(0.5, ge=0, description="sigma of each box edge [px]")
    min_box_px: float = Field(3.0, ge=0, description="boxes narrower than this are not detected [px]")
    min_crater_view_elevation_deg: float = Field(
        0.5, ge=0, description="a crater is seen only above this elevation of the line of sight over its rim plane [deg]"
    )


class VoConfig(_Section):
    """Simulated visual odometry standing in for the VINS/SLAM front end."""
    keyframe_interval_s: float = Field(1.0, gt=0, description="time between visual-odometry keyframes [s]")
    trans_sigma_per_m: float = Field(0.02, ge=0, description="translation sigma per axis per metre travelled [-] (calibrated later)")
    rot_sigma_deg_per_m: float = Field(0.02, ge=0, description="rotation sigma per axis per metre travelled [deg/m]")
    rot_sigma_floor_deg: float = Field(0.005, ge=0, description="rotation sigma per keyframe pair at rest [deg]")
    trans_sigma_floor_m: float = Field(0.002, ge=0, description="translation sigma per keyframe pair at rest [m]")
    scale_error: float = Field(
        0.07, gt=-1,
        description="systematic relative scale error of VO translations [-] (chosen: with heading_error_deg, the paper's "
        "~12 m VINS drift)",
    )
    heading_error_deg: float = Field(
        4.3,
        description="systematic bias of the VO translation direction about body z [deg] (chosen, see scale_error)",
    )

    @property
    def rot_sigma_rad_per_m(self) -> float:
        return math.radians(self.rot_sigma_deg_per_m)

    @property
    def rot_sigma_floor_rad(self) -> float:
        return math.radians(self.rot_sigma_floor_deg)


class GnssConfig(_Section):
    """Simulated GNSS position fixes of B (fixes.csv, source 'external'; mlla_graph/sim/gnss.py)."""
    enabled: bool = Field(False, description="simulate GNSS fixes")
    rate_hz: float = Field(1.0, gt=0, description="fix rate, from the run start, no latency [Hz] (typical receiver output)")
    sigma_horizontal_m: float = Field(0.5, gt=0, description="stated and true white error sigma per horizontal axis [m]")
    sigma_vertical_m: float = Field(1.0, gt=0, description="stated and true white error sigma, vertical [m]")
    outlier_fraction: float = Field(0.0, ge=0, le=1, description="share of fixes with a multipath jump added [-]")
    outlier_min_m: float = Field(5.0, gt=0, description="smallest horizontal jump of an outlier [m]")
    outlier_max_m: float = Field(
        30.0, gt=0,
        description="largest horizontal jump, drawn uniformly in [min, max] in a uniform direction [m]",
    )
    outlier_vertical_ratio: float = Field(0.5, ge=0, description="vertical jump sigma over the outlier's horizontal jump [-]")
    outages: list[Vec2] = Field(
        default_factory=list, description="intervals without fixes, [start_s, duration_s] from the run start [s] (tunnels, urban canyons)"
    )

    @model_validator(mode="after")
    def _ranges(self) -> "GnssConfig":
        if self.outlier_max_m <= self.outlier_min_m:
            raise ValueError("outlier_max_m must exceed outlier_min_m")
        for start, duration in self.outages:
            if start < 0 or duration <= 0:
                raise ValueError(f"outage [{start}, {duration}]: start_s must be >= 0 and duration_s > 0")
        return self


class InitialConfig(_Section):
    """Sigmas of the estimators' initial state (truth perturbed by them)."""
    sigma_pos_m: Vec3 = Field((0.05, 0.05, 0.05), description="initial position sigma [m]")
    sigma_att_deg: Vec3 = Field((0.05, 0.05, 0.2), description="initial attitude sigma about G x, y, z [deg]")
    sigma_vel_mps: Vec3 = Field((0.01, 0.01, 0.01), description="initial velocity sigma [m/s]")

    @property
    def sigma_att_rad(self) -> tuple[float, float, float]:
        return tuple(math.radians(a) for a in self.sigma_att_deg)


class MapModelConfig(_Section):
    """The estimators' and the matcher's model of the orbital map: its error (paper eq. 9),
    its resolution limits and the density of look-alikes too small for it. A run states
    its own (meta.yaml ``map_model``: a simulated run writes its map's, a recorded run the
    map provider's); the simulator's truth sections (orbital_map, craters, rocks) are never
    read by the estimators."""
    sigma_m: Vec3 = Field((0.5, 0.5, 0.5), description="per-axis map position error sigma [m] (paper eq. 9)")
    rho_xy: float = Field(0.7, gt=-1, lt=1, description="horizontal error correlation [-]")
    size_sigma_rel: float = Field(0.05, ge=0, description="relative sigma of catalogued sizes [-]")
    min_crater_diameter_m: float = Field(2.0, gt=0, description="smallest crater in the map [m]")
    min_rock_size_m: float = Field(1.0, gt=0, description="smallest rock in the map [m]")
    crater_density_coeff_per_m2: float = Field(
        0.0794, ge=0, description="look-alikes: cumulative crater density N(>=D) = coeff * D^-slope [1/m^2], D in m"
    )
    crater_slope_index: float = Field(2.0, gt=0, description="look-alikes: crater size-frequency slope [-]")
    crater_min_diameter_m: float = Field(1.0, gt=0, description="look-alikes: smallest crater a detector reports [m]")
    rimmed_fraction: float = Field(0.5, ge=0, le=1, description="look-alikes: share of craters with a raised rim [-]")
    rock_density_per_m2: float = Field(0.02, ge=0, description="look-alikes: rocks of at least rock_min_size_m [1/m^2]")
    rock_slope_index: float = Field(2.5, gt=0, description="look-alikes: rock size-frequency slope [-]")
    rock_min_size_m: float = Field(0.2, gt=0, description="look-alikes: smallest rock a detector reports [m]")


class MllaConfig(_Section):
    """The MLLA matcher (paper §3.2-3.5, Alg. 1-3)."""
    detectable_area: Literal["sector", "circle"] = Field("sector", description="sector ahead of the camera, or a full circle (paper §1)")
    sector_fov_deg: float = Field(60.0, gt=0, le=360, description="opening angle of the detectable sector [deg]")
    sector_range_m: float = Field(150.0, gt=0, description="radius of the detectable area [m]")
    ellipse_sigma: float = Field(3.0, gt=0, description="confidence ellipse scale [sigma] (paper Alg. 1)")
    polygon_vertices: int = Field(32, ge=8, description="vertices of the polygonised ellipse and sector arc [-]")
    size_gate_rel: float = Field(
        0.5, ge=0,
        description="size gate: |s_det - s_map| <= size_gate_rel * s_map + size_gate_abs_m + ellipse_sigma * s_det * "
        "sigma_r / r (the last term: the stereo range error the size inherits) [-]",
    )
    size_gate_abs_m: float = Field(0.3, ge=0, description="absolute part of the size gate [m]")
    size_sigma_rel_crater: float = Field(
        0.08, ge=0,
        description="relative sigma of a crater's detected size besides stereo range and box-edge noise, for the size term "
        "of the likelihood [-] (chosen: a crater's box width is its diameter; 5% detector size noise + perspective margin)",
    )
    size_sigma_rel_rock: float = Field(
        0.2, ge=0,
        description="the same for a rock [-] (chosen: the matcher predicts the width across the line of sight from "
        "size_x, size_y; irregular outlines and the exposed part spread it by ~20%, p10-p90 0.75-1.25 in the simulator)",
    )
    box_edge_sigma_px: float = Field(
        0.5, ge=0, description="sigma of one box edge [px]; sets the box-width part of the size sigma (detector spec)"
    )
    gate_probability: float = Field(
        0.999, gt=0, lt=1,
        description="chi-square probability of the gates: position 3 dof (eq. 5), position + size 4 dof, reprojection "
        "2 dof, PnP residual 2n-6 dof [-] (chosen: the gate alone loses 1 - p of the true matches; the ambiguity, "
        "unmapped and stage-1 tests keep the false ones out)",
    )
    ambiguity_ratio: float = Field(
        3.0, ge=1, description="reject when best / second-best likelihood (or best / unmapped look-alike) is below this [-]"
    )
    joint_assignment: bool = Field(True, description="assign a frame's detections jointly (no landmark used twice)")
    refine_pass: bool = Field(
        True,
        description="when a frame's fixes shrink the horizontal position covariance plus the map's at least twofold, "
        "match the frame again from the position fused with them (beyond the paper: recovers matches a loose prior "
        "made ambiguous)",
    )
    unmapped_test: bool = Field(
        True,
        description="reject a match unless it is ambiguity_ratio times likelier than the detection showing a landmark "
        "too small for the map (the crater/rock size-frequency laws below the orbital map's limits)",
    )
    reprojection_gate_px: float = Field(
        20.0, gt=0,
        description="stage-1 reprojection gate for an exactly known pose and map [px]; the pose and map uncertainty "
        "projected to the image widen it (mlla/consistency.py)",
    )
    min_pnp_landmarks: int = Field(6, ge=4, description="matched landmarks in one frame for a PnP pose fix (paper §3.5)")
    map_model: MapModelConfig | None = Field(
        None,
        description="the map model the matcher and the estimators assume (null: the run's own, meta.yaml map_model; "
        "the paper's values when the run states none)",
    )


class ImuSourceConfig(_Section):
    """The IMU as the estimators model it: its stated noise, and stretches it did not measure."""
    noise_scale: float = Field(1.0, gt=0, description="inflation of the run's IMU noise densities in both estimators' process models [-]")
    gap_intervals: float = Field(
        4.0, gt=1,
        description="a sample interval longer than this many median intervals is a gap: the IMU measured nothing there [-]",
    )
    filled_min_samples: int = Field(
        10, ge=3,
        description="this many or more consecutive samples lying exactly on a straight line in time in all six channels "
        "are a gap the logger filled by interpolation or hold, not measurements [-] (a real IMU's noise never repeats a "
        "line to 1e-9; the KITTI drive shipped with GTSAM has a 1.5 s filled stretch at 34 s that hides a stop)",
    )
    gap_accel_sigma_mps2: float = Field(
        1.0, gt=0,
        description="sigma of the unknown specific force error over a gap [m/s^2] (chosen: a car's manoeuvres and road "
        "vibration; the process noise of a gap of length T is that of white noise of density sigma * sqrt(T))",
    )
    gap_gyro_sigma_radps: float = Field(
        0.2, gt=0,
        description="sigma of the unknown angular rate error over a gap [rad/s] (chosen: a car turns at up to ~0.5 rad/s)",
    )
    max_gap_s: float = Field(
        10.0, gt=0,
        description="longest gap the estimators bridge with the gap noise [s]; a run with a longer one is refused (the "
        "state after it would be a guess)",
    )


class FixSourceConfig(_Section):
    """One kind of absolute position measurement: how both estimators judge and fuse it.

    A residual is judged against what it should scatter by: the innovation covariance S
    (the state's prediction + the measurement), not the measurement alone."""
    gate_probability: float | None = Field(
        0.99, gt=0, lt=1,
        description="chi-square gate on the innovation, 3 dof: a fix whose NIS exceeds it is refused by the EKF and kept "
        "out of the graph (null: no gate) [-] (paper §3.6.2: 0.99)",
    )
    gate_in_graph: bool = Field(
        True, description="the graph refuses fixes beyond the gate too (false: only its kernel judges them, as the paper's graph)"
    )
    kernel: Literal["huber", "none"] = Field("huber", description="robust kernel of the fix's graph factors (paper eq. 15)")
    huber_k: float = Field(1.345, gt=0, description="Huber threshold [sigma] (1.345: 95 % efficiency at the Gaussian)")
    kernel_whitening: Literal["innovation", "measurement"] = Field(
        "innovation",
        description="what the Huber threshold is counted in: 'innovation' sets it so that a fix is down-weighted only "
        "when its innovation exceeds huber_k sigma of S at insertion (a prediction that drifted a few fix sigmas does not "
        "turn good fixes into outliers); 'measurement' counts it in the fix's own sigma, GTSAM's Robust noise model as is",
    )
    sigma_scale: float = Field(1.0, gt=0, description="inflation of the fix's stated sigmas [-]")
    sigma_floor_m: float = Field(0.0, ge=0, description="the fix's stated covariance has no sigma below this, along any axis [m]")


class MllaSourceConfig(FixSourceConfig):
    """MLLA position fixes (paper §3.5): a FixSourceConfig with the matching rate and the graph's batches."""
    rate_hz: float | None = Field(
        1.0, gt=0,
        description="most frames matched per second, by both estimators: a frame is matched when 1 / rate has passed "
        "since the last matched one (null: every frame) [Hz] (chosen: the VO keyframe rate, a frame per metre at 1 m/s; "
        "sightings 0.2 s apart share their errors)",
    )
    batch_size: int = Field(
        5, ge=1,
        description="MLLA fixes accumulated before they enter the graph (paper §3.6.1) [-]; a batch enters with the "
        "first keyframe update at which at least this many are pending, so a keyframe's fixes enter together",
    )
    gate_in_graph: bool = Field(
        False,
        description="the graph refuses MLLA fixes beyond the gate too (false: the paper's graph, whose Huber kernel "
        "judges them; the matcher has gated them on the state's covariance already)",
    )


class ExternalSourceConfig(FixSourceConfig):
    """External position fixes (GNSS, total station, ...) from the run's fixes.csv: a
    FixSourceConfig that can re-acquire. They enter the graph when they arrive, each at a
    keyframe of its own time."""
    reacquire_after: int = Field(
        4, ge=0,
        description="refused fixes in a row that agree with one another (one offset, drift and acceleration explain them) make both "
        "estimators re-acquire: the EKF inflates its covariance to admit the newest one, the graph takes them in [-] "
        "(0: never)",
    )
    reacquire_probability: float = Field(
        0.999, gt=0, lt=1,
        description="chi-square probability of the agreement test of the refused fixes about a fitted offset, drift and "
        "acceleration, 3 (n - 3) dof [-]",
    )

    @model_validator(mode="after")
    def _reacquire(self) -> "ExternalSourceConfig":
        if 0 < self.reacquire_after < 4:
            raise ValueError("reacquire_after must be 0 (never) or at least 4 (offset, drift and acceleration take 3 fixes)")
        return self


class PoseSourceConfig(_Section):
    """PnP pose fixes (paper eq. 16) in the EKF."""
    gate_probability: float | None = Field(0.99, gt=0, lt=1, description="chi-square gate, 6 dof [-] (null: no gate)")


class SourcesConfig(_Section):
    """Measurement sources shared by the EKF and the graph, each with its own options
    (as OpenVINS gives each updater its own), so both estimators judge a kind of
    measurement the same way."""
    imu: ImuSourceConfig = ImuSourceConfig()
    mlla: MllaSourceConfig = MllaSourceConfig()
    pnp: PoseSourceConfig = PoseSourceConfig()
    external: ExternalSourceConfig = ExternalSourceConfig()


class EkfConfig(_Section):
    """Error-state EKF (paper §3.6.2)."""
    vo_gate_probability: float = Field(0.9999, gt=0, lt=1, description="chi-square gate of visual-odometry updates, 6 dof [-]")
    use_vo: bool = Field(True, description="fuse visual odometry between keyframes (the VINS baseline)")
    record_interval_s: float = Field(
        0.2, gt=0, description="without camera frames, the estimate is recorded at the measurements and this often [s]"
    )
    use_pose_fixes: bool = Field(
        True,
        description="fuse PnP pose fixes when the matcher returns one (eq. 16); only without map_error_states, whose "
        "landmarks the pose would count twice",
    )
    map_error_states: bool = Field(
        True,
        description="carry each matched landmark's map error as 3 states, so repeated sightings share it (beyond the "
        "paper; off = the paper's independent fixes)",
    )
    landmark_window_s: float = Field(
        60.0, gt=0,
        description="a landmark state unseen this long is marginalised [s]; a marginalised landmark is not added again, "
        "its later fixes are refused (chosen: RESULTS.md, tuning record)",
    )
    max_landmarks: int = Field(60, ge=1, description="most landmark states kept; the longest unseen go first [-]")
    landmark_random_walk: float = Field(
        0.02, ge=0,
        description="random walk of the landmark states [m/sqrt(s)] (chosen: sighting errors that vary slowly along the "
        "traverse, which neither the constant map error nor white noise covers)",
    )
    vo_sigma_scale: float = Field(
        1.0, gt=0,
        description="inflation of the VO sigmas in the filter [-] (1: the VO's systematic errors are the calibration "
        "states below; without them, ekf-nocal, the Monte Carlo uses 4; RESULTS.md, tuning record)",
    )
    vo_scale_sigma: float = Field(
        0.1, ge=0,
        description="prior sigma of the VO translation scale error, a filter state (beyond the paper, as an odometer "
        "scale factor; 0: not estimated) [-]",
    )
    vo_heading_sigma_deg: float = Field(
        5.0, ge=0, description="prior sigma of the VO translation direction bias about body z, a filter state (0: not estimated) [deg]"
    )


class GraphConfig(_Section):
    """GTSAM factor graph (paper §3.6.1)."""
    keyframe_interval_s: float = Field(
        1.0, gt=0,
        description="time between keyframes [s]; with visual odometry its keyframes are the graph's, and gaps longer "
        "than this are filled at this interval (VO spans them)",
    )
    keyframe_distance_m: float | None = Field(
        None, gt=0,
        description="also start a keyframe when the predicted distance since the last one reaches this [m] (None: off; "
        "at the paper's 1 m/s and 1 s VO keyframes time alone suffices)",
    )
    absolute_form: Literal["landmarks", "fixes"] = Field(
        "landmarks",
        description="absolute mode: map landmarks as variables with the map position as prior (a landmark's map error "
        "shared by all its sightings, as in the data), or each (keyframe, landmark) as a position factor on the fixed "
        "map point (map error counted once per sighting: overconfident when a landmark is seen often)",
    )
    use_vo: bool = Field(True, description="visual odometry between keyframes as BetweenFactorPose3 (the SLAM baseline)")
    vo_sigma_scale: float = Field(
        1.0, gt=0,
        description="inflation of the visual odometry's stated sigmas in its factors [-] (1 with the VO calibration, "
        "which takes up the VO's scale and heading biases; without it the VO states 2 cm/m per axis but errs ~10 cm/m "
        "horizontally, a bias that grows with every step, and x8 was best for the Monte Carlo's graph-nocal "
        "estimators: RESULTS.md, tuning record)",
    )
    vo_scale_sigma: float = Field(
        0.1, ge=0,
        description="prior sigma of the VO translation scale error, as ekf.vo_scale_sigma, on the first keyframe's "
        "VO calibration variable C(0) (beyond the paper; 0 with vo_heading_sigma_deg 0: plain BetweenFactorPose3, "
        "the SLAM baseline) [-]",
    )
    vo_heading_sigma_deg: float = Field(
        5.0, ge=0, description="prior sigma of the VO translation direction bias about body z, beside vo_scale_sigma [deg]"
    )
    vo_scale_random_walk: float = Field(
        2e-4, gt=0,
        description="random walk of the VO scale error between keyframes, one calibration variable C(k) per keyframe "
        "[1/sqrt(s)] (chosen: a chain keeps iSAM2's updates local, as the IMU bias chain does; 0.3 % over the paper's "
        "244 s; RESULTS.md, tuning record)",
    )
    vo_heading_random_walk_deg: float = Field(
        0.005, gt=0,
        description="random walk of the VO heading bias between keyframes [deg/sqrt(s)] (with vo_scale_random_walk; "
        "0.08 deg over 244 s)",
    )
    integration_sigma: float = Field(
        1e-3, gt=0,
        description="position integration noise of the preintegration [m/s/sqrt(Hz)] (chosen: 1 mm per 1 s keyframe "
        "interval, above the second-order scheme's error; with 1e-4 the inertial position block is so tight that "
        "Cholesky finds the stationary end of the paper traverse indeterminate)",
    )
    isam2_factorization: Literal["CHOLESKY", "QR"] = Field(
        "CHOLESKY",
        description="iSAM2 factorisation (CHOLESKY ~8x faster with landmark variables; on an indeterminate system the "
        "online solver rebuilds itself once with QR, which works on the square-root information)",
    )
    isam2_relinearize_threshold: float = Field(
        0.1, gt=0,
        description="iSAM2 relinearises a variable whose delta exceeds this [rad, m/s, bias units, VO calibration "
        "units] (GTSAM's default; with the partial check, only cliques whose variables moved that much); positions "
        "have their own threshold",
    )
    isam2_relinearize_threshold_position_m: float = Field(
        0.5, gt=0,
        description="the same for keyframe and landmark positions [m] (chosen: with the calibrated VO a better "
        "calibration moves the whole trajectory by decimetres, and at 0.1 m iSAM2 relinearised and re-eliminated "
        "all of it; RESULTS.md, tuning record)",
    )
    isam2_relinearize_skip: int = Field(1, ge=1, description="iSAM2 checks relinearisation every this many updates [-]")
    batch_robust: Literal["huber", "gnc"] = Field(
        "huber",
        description="outliers in the batch smoother: the fixes' Huber kernels as the online pass made them, or graduated "
        "non-convexity (gtsam.GncOptimizer, truncated least squares) over the fix factors without kernels, every other "
        "factor a known inlier, fixes of weight < 0.5 left out of the marginals",
    )
    gnc_inlier_probability: float = Field(
        0.99, gt=0, lt=1, description="GNC: a fix factor is an inlier below the chi-square of its dimension at this probability [-]"
    )
    lm_max_iterations: int = Field(100, ge=1, description="Levenberg-Marquardt iteration limit of the batch smoother [-]")
    lm_relative_error_tol: float = Field(1e-8, gt=0, description="batch smoother stops when the error falls by less than this fraction [-]")

    @model_validator(mode="after")
    def _vo_calibration(self) -> "GraphConfig":
        if (self.vo_scale_sigma > 0) != (self.vo_heading_sigma_deg > 0):
            raise ValueError("vo_scale_sigma and vo_heading_sigma_deg must be both positive (VO calibration) or both 0")
        return self

    @property
    def vo_calibrated(self) -> bool:
        return self.use_vo and self.vo_scale_sigma > 0


class Config(_Section):
    gravity_mps2: Vec3 = Field((0.0, 0.0, -1.62), description="gravity in G [m/s^2] (lunar)")
    scene: SceneConfig = SceneConfig()
    craters: CraterConfig = CraterConfig()
    rocks: RockConfig = RockConfig()
    orbital_map: OrbitalMapConfig = OrbitalMapConfig()
    trajectory: TrajectoryConfig = TrajectoryConfig()
    imu: ImuConfig = ImuConfig()
    camera: CameraConfig = CameraConfig()
    stereo: StereoConfig = StereoConfig()
    detector: DetectorConfig = DetectorConfig()
    render: RenderConfig = RenderConfig()
    vo: VoConfig = VoConfig()
    initial: InitialConfig = InitialConfig()
    mlla: MllaConfig = MllaConfig()
    sources: SourcesConfig = SourcesConfig()
    ekf: EkfConfig = EkfConfig()
    graph: GraphConfig = GraphConfig()
    gnss: GnssConfig = GnssConfig()

    @model_validator(mode="after")
    def _scene(self) -> "Config":
        if self.trajectory.source == "spline" and not self.camera.enabled:
            raise ValueError("trajectory.source 'spline' follows the lunar terrain, which camera.enabled false does not build")
        if self.trajectory.source == "vehicle" and self.camera.enabled:
            raise ValueError("trajectory.source 'vehicle' has no lunar scene under its road: set camera.enabled false")
        return self


def _format_validation_error(source: str, err: ValidationError) -> str:
    first = err.errors()[0]
    key = ".".join(str(p) for p in first["loc"]) or "(top level)"
    msg = first["msg"]
    if first["type"] == "extra_forbidden":
        msg = "unknown key"
    extra = f" (and {err.error_count() - 1} more)" if err.error_count() > 1 else ""
    return f"{source}: key '{key}': {msg}{extra}"


def config_from_dict(data: dict, source: str = "<config>") -> Config:
    """Validate a nested dict into a Config; errors name the source and the key path."""
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: expected a mapping at the top level, got {type(data).__name__}")
    try:
        return Config.model_validate(data)
    except ValidationError as err:
        raise ConfigError(_format_validation_error(source, err)) from None


def load_config(path: str | Path | None = None) -> Config:
    """Load a YAML config file; ``None`` gives the paper defaults."""
    if path is None:
        return Config()
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as err:
        raise ConfigError(f"{path}: cannot read config: {err.strerror}") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        where = f"{path}:{mark.line + 1}" if mark is not None else str(path)
        raise ConfigError(f"{where}: invalid YAML: {getattr(err, 'problem', err)}") from None
    return config_from_dict(data, str(path))


def config_to_dict(cfg: Config) -> dict:
    """Plain nested dict (lists, not tuples), the form written to meta.yaml and shown."""
    return cfg.model_dump(mode="json")


def _yaml_scalar(value) -> str:
    return yaml.safe_dump(value, default_flow_style=True, width=10**6).strip().removesuffix("\n...").strip()


def dump_config(cfg: Config, comments: bool = True) -> str:
    """YAML of the full config; with ``comments`` every key carries its description
    (unit and source) as a trailing comment, the form of ``configs/paper.yaml``."""
    if not comments:
        return yaml.safe_dump(config_to_dict(cfg), sort_keys=False, default_flow_style=None)
    lines: list[str] = [
        "# mlla_graph configuration. Units are in the key names or the comments; angles in degrees.",
        "# Sources: 'paper ...' values come from the paper; 'chosen' ones replace tables lost in",
        "# the paper's text, with the reason. Regenerate with: mlla config show > configs/paper.yaml",
    ]

    def emit(model: BaseModel, indent: str) -> None:
        for name, info in type(model).model_fields.items():
            value = getattr(model, name)
            if isinstance(value, BaseModel):
                doc = (type(value).__doc__ or "").strip().splitlines()
                lines.append(f"{indent}{name}:" + (f"  # {doc[0]}" if doc else ""))
                emit(value, indent + "  ")
                continue
            text = _yaml_scalar(_jsonable(value))
            desc = f"  # {info.description}" if info.description else ""
            lines.append(f"{indent}{name}: {text}{desc}")

    emit(cfg, "")
    return "\n".join(lines) + "\n"


def _jsonable(value):
    if isinstance(value, tuple):
        return [_jsonable(v) for v in value]
    if isinstance(value, list):
        return [_jsonable(v) for v in value]
    return value
