"""Config sections of the simulator: the trajectory (rover or car), the IMU, camera, stereo
model, renderer, detector, visual odometry, GNSS and the initial-state sigmas."""

from __future__ import annotations

import math
from typing import Literal

from pydantic import Field, model_validator

from mlla_graph.sections import Section, Vec2, Vec3


def _require_range(pair: Vec2, name: str) -> None:
    if pair[0] > pair[1]:
        raise ValueError(f"{name}: the first value (min) must not exceed the second (max)")


class VehicleConfig(Section):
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


class TrajectoryConfig(Section):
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


class ImuConfig(Section):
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


class CameraConfig(Section):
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


class StereoConfig(Section):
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
        self.require_above("max_range_m", "min_range_m")
        return self


class RenderConfig(Section):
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


YoloBackend = Literal["auto", "onnxruntime-int8", "onnxruntime", "pytorch"]  # detect/yolo.py


class DetectorConfig(Section):
    """The detector: the semantic camera with error injection, YOLO26n on rendered images, or the rendered images'
    labels as boxes."""
    source: Literal["semantic", "yolo", "labels"] = Field(
        "semantic",
        description="'semantic': the paper's ground-truth detections with the errors below; 'yolo': YOLO26n on frames "
        "rendered under the low sun (render section) at the semantic camera's frame times, each box named by the landmark "
        "the renderer's instance buffer shows under it (evaluation only); "
        "'labels': every label of those frames (what the image shows, the YOLO training labels' rule) as a box, the bound "
        "of a detector trained on them (sim/rendered.py, docs/detector.md)",
    )
    yolo_weights: str | None = Field(None, description="YOLO weights file (null: the shipped mlla_graph/detect/weights/yolo26n_lunar.pt)")
    yolo_confidence: float = Field(0.25, gt=0, lt=1, description="smallest YOLO confidence kept [-] (ultralytics' default)")
    yolo_imgsz: int = Field(
        768, gt=0,
        description="YOLO sees each frame resized to this width, a multiple of 32, its height filled up to one [px] (docs/detector.md: "
        "upscaled, the small boxes are found more often; its latency: BENCHMARKS.md)",
    )
    yolo_skip_sky: bool = Field(
        True,
        description="YOLO does not run on the rows of black sky above the horizon (a margin of them kept), about 0.4 of "
        "a rover's frame: the model's cost falls by about as much, its boxes move a little, the navigation is level "
        "over ten seeds (detect/yolo.py, docs/detector.md; latency: BENCHMARKS.md); false: the whole frame",
    )
    yolo_backend: YoloBackend = Field(
        "auto",
        description="YOLO inference: 'auto' (the float ONNX model exported beside the weights, else its 8-bit copy, else "
        "PyTorch), or one of them, an error when it is not exported (detect/yolo.py; latency: BENCHMARKS.md)",
    )
    yolo_nms_iou: float = Field(
        0.5, gt=0, le=1,
        description="YOLO's non-maximum suppression, per class: a box overlapping a more confident one of its class at "
        "more than this IoU is dropped (detect/yolo.py; ultralytics' default 0.7 leaves two boxes on one landmark) [-]",
    )
    truth_iou: float = Field(
        0.3, gt=0, le=1,
        description="a YOLO box names the true landmark whose visible pixels' box (the rendered instance buffer) it "
        "overlaps best at this IoU or more: the truth of the calibration and of the false-fix count, not of the "
        "estimators (0.5 called far rocks boxed a pixel off no landmark; docs/detector.md) [-]"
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


class VoConfig(Section):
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


class GnssConfig(Section):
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
        self.require_above("outlier_max_m", "outlier_min_m")
        for start, duration in self.outages:
            if start < 0 or duration <= 0:
                raise ValueError(f"outage [{start}, {duration}]: start_s must be >= 0 and duration_s > 0")
        return self


class WheelConfig(Section):
    """Simulated wheel odometer, the velocity of B in B (streams/wheel.csv; mlla_graph/sim/wheel.py)."""
    enabled: bool = Field(False, description="simulate a wheel odometer")
    rate_hz: float = Field(10.0, gt=0, description="sample rate, from the run start, no latency [Hz]")
    sigma_forward_mps: float = Field(
        0.02, gt=0, description="stated and true white error sigma, forward [m/s] (2 % of the rover's 1 m/s)"
    )
    sigma_lateral_mps: float = Field(0.02, gt=0, description="stated and true white error sigma, sideways (sideslip) [m/s]")
    sigma_vertical_mps: float = Field(0.02, gt=0, description="stated and true white error sigma, up [m/s]")
    slip_fraction: float = Field(0.0, ge=0, le=1, description="share of samples that over-read forward by a slip [-]")
    slip_min_mps: float = Field(0.1, gt=0, description="smallest slip [m/s]")
    slip_max_mps: float = Field(0.5, gt=0, description="largest slip, drawn uniformly in [min, max] [m/s]")

    @model_validator(mode="after")
    def _slips(self) -> "WheelConfig":
        self.require_above("slip_max_mps", "slip_min_mps")
        return self


class InitialConfig(Section):
    """Sigmas of the estimators' initial state (truth perturbed by them)."""
    sigma_pos_m: Vec3 = Field((0.05, 0.05, 0.05), description="initial position sigma [m]")
    sigma_att_deg: Vec3 = Field((0.05, 0.05, 0.2), description="initial attitude sigma about G x, y, z [deg]")
    sigma_vel_mps: Vec3 = Field((0.01, 0.01, 0.01), description="initial velocity sigma [m/s]")

    @property
    def sigma_att_rad(self) -> tuple[float, float, float]:
        x, y, z = self.sigma_att_deg
        return math.radians(x), math.radians(y), math.radians(z)
