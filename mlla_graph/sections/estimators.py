"""Config sections of the estimator side: the map model, the MLLA matcher, the measurement
sources both estimators share, the EKF and the factor graph (what a recorded run is
processed with; never the simulator's truth sections)."""

from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator

from mlla_graph.sections import Section, Vec3


class MapModelConfig(Section):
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


class MllaConfig(Section):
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
        "size_x, size_y; irregular outlines and the exposed part spread it by ~20%: RESULTS.md, tuning record)",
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
        3.0, ge=1,
        description="reject when best / the other candidates' summed likelihood (or best / unmapped look-alike) is below this [-]",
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
    detector_calibration: str | None = Field(
        "auto",
        description="the detector's calibration (detect/calibration.py): P(true landmark | class, confidence, range) in "
        "the unmapped test's false-positive hypothesis, so a weak box needs a clearer likelihood ratio, and its boxes' "
        "noise (range bias, range, lateral (across the ray: one sigma for both axes, or one each) and size sigmas in "
        "units of the box size) added to each detection's "
        "measurement model: 'auto' (the calibration beside the YOLO weights when the run's detections are YOLO's, the "
        "labels' own, detect/weights/labels.calibration.json, when they are the rendered labels), a calibration JSON file, "
        "or null (none: the boxes are exact, as the semantic camera's)",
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


class ImuSourceConfig(Section):
    """The IMU as the estimators model it: its stated noise, and stretches it did not measure."""
    noise_scale: float = Field(1.0, gt=0, description="inflation of the run's IMU noise densities in both estimators' process models [-]")
    gap_intervals: float = Field(
        4.0, gt=1,
        description="a sample interval longer than this many median intervals is a gap: the IMU measured nothing there [-]",
    )
    filled_min_samples: int = Field(
        10, ge=3,
        description="this many or more consecutive samples on their neighbours' chord in every noisy channel, to a "
        "hundredth of the series' own median noise, are a gap the logger filled by interpolation or hold, not "
        "measurements [-] (a real IMU's noise never repeats a line; the KITTI drive shipped with GTSAM has a 1.5 s "
        "filled stretch at 34 s that hides a stop)",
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


class JudgedSourceConfig(Section):
    """How both estimators judge and fuse one kind of measurement.

    A residual is judged against what it should scatter by: the innovation covariance S
    (the state's prediction + the measurement), not the measurement alone."""
    gate_probability: float | None = Field(
        0.99, gt=0, lt=1,
        description="chi-square gate on the innovation, as many dof as the measurement has (3 for a position fix): a "
        "measurement whose NIS exceeds it is refused by the EKF and kept out of the graph (null: no gate) [-] "
        "(paper §3.6.2: 0.99)",
    )
    gate_in_graph: bool = Field(
        True, description="the graph refuses measurements beyond the gate too (false: only its kernel judges them, as the "
        "paper's graph)"
    )
    kernel: Literal["huber", "none"] = Field("huber", description="robust kernel of the graph factors (paper eq. 15)")
    huber_k: float = Field(1.345, gt=0, description="Huber threshold [sigma] (1.345: 95 % efficiency at the Gaussian)")
    kernel_whitening: Literal["innovation", "measurement"] = Field(
        "innovation",
        description="what the Huber threshold is counted in: 'innovation' sets it so that a measurement is down-weighted "
        "only when its innovation exceeds huber_k sigma of S at insertion (a prediction that drifted a few sigmas does "
        "not turn good measurements into outliers); 'measurement' counts it in the measurement's own sigma, GTSAM's "
        "Robust noise model as is",
    )
    sigma_scale: float = Field(1.0, gt=0, description="inflation of the measurement's stated sigmas [-]")


class FixSourceConfig(JudgedSourceConfig):
    """One kind of absolute position measurement: a JudgedSourceConfig with a floor on its sigmas."""
    sigma_floor_m: float = Field(0.0, ge=0, description="the fix's stated covariance has no sigma below this, along any axis [m]")


class ReacquireConfig(Section):
    """Re-acquisition of a source that refused its measurements: when refused ones in a row
    agree with one another, the state ran away, not the source."""
    reacquire_after: int = Field(
        4, ge=0,
        description="refused measurements in a row that agree with one another (one offset, drift and acceleration "
        "explain them; the drift and offset only, for a velocity) make both estimators re-acquire: the EKF inflates its "
        "covariance to admit the newest one, the graph takes them in [-] (0: never)",
    )
    reacquire_probability: float = Field(
        0.999, gt=0, lt=1,
        description="chi-square probability of the agreement test of the refused measurements about the fitted terms, "
        "m (n - terms) dof for n measurements of m components [-]",
    )

    @model_validator(mode="after")
    def _reacquire(self) -> "ReacquireConfig":
        if 0 < self.reacquire_after < 4:
            raise ValueError("reacquire_after must be 0 (never) or at least 4 (offset, drift and acceleration take 3)")
        return self


class StateSourceConfig(ReacquireConfig, JudgedSourceConfig):
    """A measurement of the navigation state at its time from the run's streams/NAME.csv
    (estimators.state_sources): judged like a fix, and able to re-acquire. The EKF updates
    at each sample; the graph takes, at each keyframe, the sample nearest to it (within half
    the stream's median interval), and a sparse stream's samples become keyframes."""
    enabled: bool = Field(True, description="use the stream when the run has one")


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


class ExternalSourceConfig(ReacquireConfig, FixSourceConfig):
    """External position fixes (GNSS, total station, ...) from the run's fixes.csv: a
    FixSourceConfig that can re-acquire. They enter the graph when they arrive, each at a
    keyframe of its own time."""


class PoseSourceConfig(Section):
    """PnP pose fixes (paper eq. 16) in the EKF."""
    gate_probability: float | None = Field(0.99, gt=0, lt=1, description="chi-square gate, 6 dof [-] (null: no gate)")


class WheelSourceConfig(StateSourceConfig):
    """A wheel odometer's body velocity from the run's streams/wheel.csv
    (estimators/state_sources/wheel.py): a StateSourceConfig."""


class SourcesConfig(Section):
    """Measurement sources shared by the EKF and the graph, each with its own options
    (as OpenVINS gives each updater its own), so both estimators judge a kind of
    measurement the same way."""
    imu: ImuSourceConfig = ImuSourceConfig()
    mlla: MllaSourceConfig = MllaSourceConfig()
    pnp: PoseSourceConfig = PoseSourceConfig()
    external: ExternalSourceConfig = ExternalSourceConfig()
    wheel: WheelSourceConfig = WheelSourceConfig()


class EkfConfig(Section):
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
        "states below; the Monte Carlo's ekf-nocal, without them, sets its own: eval/montecarlo.py "
        "NOCAL_EKF_VO_SIGMA_SCALE; RESULTS.md, tuning record)",
    )
    vo_scale_sigma: float = Field(
        0.1, ge=0,
        description="prior sigma of the VO translation scale error, a filter state (beyond the paper, as an odometer "
        "scale factor; 0: not estimated) [-]",
    )
    vo_heading_sigma_deg: float = Field(
        5.0, ge=0, description="prior sigma of the VO translation direction bias about body z, a filter state (0: not estimated) [deg]"
    )


class GraphConfig(Section):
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
        "which takes up the VO's scale and heading biases; without it the VO errs beyond its stated sigmas by a bias "
        "that grows with every step, and the Monte Carlo's graph-nocal estimators set their own: eval/montecarlo.py "
        "NOCAL_GRAPH_VO_SIGMA_SCALE; RESULTS.md, tuning record)",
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
        "interval, above the second-order scheme's error; a much tighter one leaves Cholesky an indeterminate system: "
        "RESULTS.md, tuning record)",
    )
    isam2_factorization: Literal["CHOLESKY", "QR"] = Field(
        "CHOLESKY",
        description="iSAM2 factorisation (CHOLESKY the faster with landmark variables: RESULTS.md, tuning record; on an "
        "indeterminate system the online solver rebuilds itself once with QR, which works on the square-root information)",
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
        "calibration moves the whole trajectory by decimetres, which a lower threshold relinearises and re-eliminates "
        "whole; RESULTS.md, tuning record)",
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
