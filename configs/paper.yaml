# mlla_graph configuration. Units are in the key names or the comments; angles in degrees.
# Sources: 'paper ...' values come from the paper; 'chosen' ones replace tables lost in
# the paper's text, with the reason. Regenerate with: mlla config show > configs/paper.yaml
gravity_mps2: [0.0, 0.0, -1.62]  # gravity in G [m/s^2] (lunar)
scene:  # The synthetic 250 m x 250 m lunar scene (paper §3.1).
  size_m: [250.0, 250.0]  # scene extent east x north, centred on the origin [m]
  dem_spacing_m: 0.5  # DEM grid spacing [m]
  relief_rms_m: 1.2  # RMS height of the gentle relief [m]
  relief_corr_length_m: 40.0  # correlation length of the relief [m]
  roughness_rms_m: 0.03  # RMS height of small-scale roughness [m]
  roughness_corr_length_m: 2.0  # correlation length of roughness [m]
craters:  # Craters: power-law size-frequency near the lunar equilibrium density.
  equilibrium_coeff_per_m2: 0.0794  # cumulative density N(>=D) = coeff * D^-slope [1/m^2], D in m (lunar equilibrium: 10^-1.1 per km^2 with D in km)
  density_fraction: 1.0  # fraction of the equilibrium density [-]
  slope_index: 2.0  # cumulative size-frequency slope [-]
  min_diameter_m: 1.0  # smallest crater in the scene [m] (issue: sizes ~1-30 m)
  max_diameter_m: 30.0  # largest crater in the scene [m]
  rimmed_fraction: 0.5  # fraction of craters with a raised rim [-]
  depth_to_diameter: 0.1  # bowl depth over diameter [-]
  rim_height_to_diameter: 0.03  # rim height over diameter, rimmed craters [-]
rocks:  # Rocks: ellipsoids with power-law sizes, clustered in fields.
  density_per_m2: 0.02  # rocks with size >= min_size_m [1/m^2] (chosen: sparse, paper §3.1)
  slope_index: 2.5  # cumulative size-frequency slope [-]
  min_size_m: 0.2  # smallest rock (horizontal extent) [m] (issue: ~0.2-3 m)
  max_size_m: 3.0  # largest rock [m]
  n_fields: 6  # number of rock fields (clusters) [-]
  field_radius_m: 15.0  # 1-sigma radius of a rock field [m]
  fraction_in_fields: 0.7  # fraction of rocks placed in fields [-]
  aspect_y_range: [0.6, 1.0]  # size_y / size_x range [-]
  aspect_z_range: [0.4, 0.8]  # size_z / size_x range [-]
  burial_fraction: 0.3  # fraction of a rock's height below the surface [-]
orbital_map:  # The prior orbital landmark map (1 m GSD) and its correlated error (paper eq. 9).
  min_crater_diameter_m: 2.0  # smallest crater resolved at 1 m GSD [m]
  min_rock_size_m: 1.0  # smallest rock resolved at 1 m GSD, helped by its shadow [m]
  sigma_m: [0.5, 0.5, 0.5]  # per-axis map position error sigma [m] (paper eq. 9, footnote 1)
  rho_xy: 0.7  # horizontal error correlation [-] (paper footnote 1)
  registration_bias_m: [0.0, 0.0, 0.0]  # common map offset [m]
  size_sigma_rel: 0.05  # relative sigma of catalogued sizes [-]
trajectory:  # The commanded 241 m traverse at ~1 m/s (paper §4).
  source: spline  # commanded spline over the terrain, a TUM file, or a car on city blocks (the vehicle section)
  tum_file: null  # TUM trajectory file (t x y z qx qy qz qw, SI units) when source = tum
  length_m: 241.0  # horizontal path length [m]
  speed_mps: 1.0  # cruise speed [m/s]
  ramp_s: 3.0  # smooth start/stop duration [s]
  waypoints_m: [[-90.0, -70.0], [-50.0, -30.0], [-30.0, 20.0], [10.0, 40.0], [50.0, 20.0], [80.0, 50.0]]  # commanded path shape in G (x, y) [m]; scaled about its start to length_m
  body_height_m: 0.8  # IMU height above the terrain [m]
  terrain_filter_m: 1.5  # wheelbase: terrain smoothing under the rover [m]
  terrain_filter_samples: 5  # terrain samples per side of the square footprint averaged under the rover [-] (midpoint rule; 0.3 m spacing resolves the 0.5 m DEM)
  sample_rate_hz: 20.0  # knot rate of the time splines [Hz]
  truth_rate_hz: 10.0  # ground-truth sample rate without a camera (with one: the processed-frame times) [Hz]
  vehicle:  # A car on city blocks (trajectory.source = vehicle; mlla_graph/sim/vehicle.py), drawn per seed.
    duration_s: 480.0  # length of the drive [s] (issue: ~450-500 s, as a recorded car run)
    start_heading_deg: 30.0  # direction of the first street, counter-clockwise from east [deg] (chosen: off the G axes, so axis-aligned shortcuts show)
    block_length_m: [80.0, 220.0]  # straight street between two corners, drawn uniformly in [min, max] per block [m] (city blocks)
    corner_radius_m: [10.0, 15.0]  # smallest radius of each rounded 90 deg corner, drawn uniformly in [min, max] [m] (urban intersections)
    cruise_speed_mps: 10.0  # speed on the straights [m/s] (36 km/h, city traffic)
    start_speed_mps: 7.5  # speed at the start of the run [m/s] (a recording begins with the car moving)
    max_lateral_accel_mps2: 2.5  # lateral acceleration limit that sets the corner speed sqrt(a R) [m/s^2] (comfortable driving: 5.5 m/s at R = 12 m)
    max_accel_mps2: 1.5  # forward acceleration limit [m/s^2] (normal driving)
    max_decel_mps2: 2.0  # braking limit [m/s^2] (normal driving)
    speed_smoothing_s: 2.0  # full width of the Hann window smoothing the speed in time [s] (jerk <= 2 (accel + decel) / width: 3.5 m/s^3)
    stop_probability: 0.2  # chance of a full stop before each corner [-] (traffic lights, stop signs)
    stop_duration_s: [3.0, 12.0]  # time at rest of a stop, drawn uniformly in [min, max] [s]
    height_amplitude_m: 3.0  # amplitude of the road height, a sinusoid along the route [m] (mild grade)
    height_wavelength_m: 800.0  # wavelength of the road height [m] (with height_amplitude_m: grade up to 2.4 %, pitch 1.4 deg)
    roll_gain_deg_per_mps2: 0.5  # body roll towards the outside of a turn per lateral acceleration [deg/(m/s^2)] (passenger cars ~0.5)
imu:  # IMU model, paper eq. 1 (Table 1 was lost: noise densities chosen, tactical grade).
  rate_hz: 200.0  # sample rate [Hz] (paper §3.1.1)
  accel_noise_density: 0.00049  # white noise [m/s^2/sqrt(Hz)] (chosen: 50 ug/sqrt(Hz), tactical grade)
  gyro_noise_density: 1.45e-05  # white noise [rad/s/sqrt(Hz)] (chosen: ARW 0.05 deg/sqrt(h))
  accel_bias_random_walk: 1.0e-05  # bias random walk [m/s^3/sqrt(Hz)] (chosen)
  gyro_bias_random_walk: 1.0e-07  # bias random walk [rad/s^2/sqrt(Hz)] (chosen)
  accel_bias_repeatability_mg: 1.0  # initial bias sigma [mg, 1 mg = 9.80665e-3 m/s^2] (paper footnote 2)
  gyro_bias_repeatability_dph: 1.0  # initial bias sigma [deg/h] (paper footnote 2)
  timing_jitter_s: 0.0  # sigma of each sample time about its nominal slot k / rate_hz, clipped to 0.45 / rate_hz [s] (0: regular sampling; intervals then scatter by sqrt(2) times this)
  dropout_fraction: 0.0  # share of samples dropped, never two in a row (each leaves a doubled interval) [-]
camera:  # Left camera of the stereo pair (paper §3.1).
  enabled: true  # simulate the lunar scene, its orbital map, frames and visual odometry (false: IMU, GNSS and truth only)
  width_px: 640  # image width [px] (paper §3.1)
  height_px: 480  # image height [px] (paper §3.1)
  hfov_deg: 60.0  # horizontal field of view [deg] (paper §3.1)
  pixel_pitch_m: 2.4e-05  # pixel pitch [m] (paper §3.1)
  p_CinB_m: [0.5, 1.25, 0.075]  # left camera lever arm in B [m] (paper t^B_BC)
  tilt_down_deg: 0.0  # camera pitch below the body x axis [deg]
  frame_rate_hz: 5.0  # processed (detection) frame rate [Hz]
stereo:  # Stereo range model (paper eq. 2-4, 8; see mlla_graph/stereo.py).
  baseline_m: 1.0  # stereo baseline B [m] (chosen: with disparity_sigma_px 0.5 gives the paper's sigma_z = Z^2 P / (2 f))
  disparity_sigma_px: 0.5  # disparity noise sigma_d [px]
  min_range_m: 1.6  # nearest usable stereo range [m] (paper §3.1.1)
  max_range_m: 150.0  # farthest usable stereo range [m] (paper §3.1.1)
  bearing_cone_deg: 1.0  # full angle of the bearing uncertainty cone, 3-sigma [deg] (paper eq. 8)
detector:  # The detector: the semantic camera with error injection, YOLO26n on rendered images, or the rendered images' labels as boxes.
  source: semantic  # 'semantic': the paper's ground-truth detections with the errors below; 'yolo': YOLO26n on frames rendered under the low sun (render section) at the semantic camera's frame times, each box named by the landmark the renderer's instance buffer shows under it (evaluation only); 'labels': every label of those frames (what the image shows, the YOLO training labels' rule) as a box, the bound of a detector trained on them (sim/rendered.py, docs/detector.md)
  yolo_weights: null  # YOLO weights file (null: the shipped mlla_graph/detect/weights/yolo26n_lunar.pt)
  yolo_confidence: 0.25  # smallest YOLO confidence kept [-] (ultralytics' default)
  yolo_imgsz: 768  # YOLO sees each frame resized to this width, a multiple of 32, its height filled up to one [px] (docs/detector.md: upscaled, the small boxes are found more often; its latency: BENCHMARKS.md)
  yolo_skip_sky: true  # YOLO does not run on the rows of black sky above the horizon (a margin of them kept), about 0.4 of a rover's frame: the model's cost falls by about as much, its boxes move a little, the navigation is level over ten seeds (detect/yolo.py, docs/detector.md; latency: BENCHMARKS.md); false: the whole frame
  yolo_backend: auto  # YOLO inference: 'auto' (the float ONNX model exported beside the weights, else its 8-bit copy, else PyTorch), or one of them, an error when it is not exported (detect/yolo.py; latency: BENCHMARKS.md)
  yolo_nms_iou: 0.5  # YOLO's non-maximum suppression, per class: a box overlapping a more confident one of its class at more than this IoU is dropped (detect/yolo.py; ultralytics' default 0.7 leaves two boxes on one landmark) [-]
  truth_iou: 0.3  # a YOLO box names the true landmark whose visible pixels' box (the rendered instance buffer) it overlaps best at this IoU or more: the truth of the calibration and of the false-fix count, not of the estimators (0.5 called far rocks boxed a pixel off no landmark; docs/detector.md) [-]
  omission_rate: 0.0  # probability a visible landmark is missed [-]
  commission_rate: 0.0  # false positives per frame, Poisson mean [-]
  class_confusion: 0.0  # probability a detection gets a wrong class [-]
  size_noise_rel: 0.05  # relative sigma of the box size [-]
  bbox_noise_px: 0.5  # sigma of each box edge [px]
  min_box_px: 3.0  # boxes narrower than this are not detected [px]
  min_crater_view_elevation_deg: 0.5  # a crater is seen only above this elevation of the line of sight over its rim plane [deg]
render:  # Rendered camera images for the image detector (mlla_graph/sim/render.py).
  sun_elevation_deg: 7.5  # solar elevation [deg] (paper §3.1: a high-latitude site)
  sun_azimuth_deg: 135.0  # solar azimuth, clockwise from north [deg] (chosen: the paper fixes it but does not give it)
  albedo: 0.12  # mean normal albedo of the regolith [-] (lunar maria ~0.07-0.12)
  albedo_variation: 0.15  # relative RMS of the albedo texture [-]
  albedo_corr_length_m: 1.0  # correlation length of the albedo texture [m]
  shade_spacing_m: 0.25  # spacing of the shading raster (normals, shadows, albedo) [m]
  shadow_step_m: 0.5  # step of the march towards the sun for terrain shadows [m]
  shadow_length_m: 60.0  # longest terrain shadow looked for [m] (8 m of relief at 7.5 deg)
  min_distance_m: 0.5  # first step of the terrain march from the camera [m]
  max_distance_m: 160.0  # last step of the terrain march [m] (beyond the 150 m stereo range)
  step_growth: 0.01  # relative growth of the terrain march steps [-] (1 % of the distance)
  margin_px: 200  # border of the virtual level camera's image, for roll and pitch up to ~20 deg [px]
  exposure: 9.0  # radiance to 8-bit scale [-] (chosen: level ground in sunlight 70-200 DN from near to far)
  noise_dn: 2.0  # sensor noise sigma [DN]
vo:  # Simulated visual odometry standing in for the VINS/SLAM front end.
  keyframe_interval_s: 1.0  # time between visual-odometry keyframes [s]
  trans_sigma_per_m: 0.02  # translation sigma per axis per metre travelled [-] (calibrated later)
  rot_sigma_deg_per_m: 0.02  # rotation sigma per axis per metre travelled [deg/m]
  rot_sigma_floor_deg: 0.005  # rotation sigma per keyframe pair at rest [deg]
  trans_sigma_floor_m: 0.002  # translation sigma per keyframe pair at rest [m]
  scale_error: 0.07  # systematic relative scale error of VO translations [-] (chosen: with heading_error_deg, the paper's ~12 m VINS drift)
  heading_error_deg: 4.3  # systematic bias of the VO translation direction about body z [deg] (chosen, see scale_error)
initial:  # Sigmas of the estimators' initial state (truth perturbed by them).
  sigma_pos_m: [0.05, 0.05, 0.05]  # initial position sigma [m]
  sigma_att_deg: [0.05, 0.05, 0.2]  # initial attitude sigma about G x, y, z [deg]
  sigma_vel_mps: [0.01, 0.01, 0.01]  # initial velocity sigma [m/s]
mlla:  # The MLLA matcher (paper §3.2-3.5, Alg. 1-3).
  detectable_area: sector  # sector ahead of the camera, or a full circle (paper §1)
  sector_fov_deg: 60.0  # opening angle of the detectable sector [deg]
  sector_range_m: 150.0  # radius of the detectable area [m]
  ellipse_sigma: 3.0  # confidence ellipse scale [sigma] (paper Alg. 1)
  polygon_vertices: 32  # vertices of the polygonised ellipse and sector arc [-]
  size_gate_rel: 0.5  # size gate: |s_det - s_map| <= size_gate_rel * s_map + size_gate_abs_m + ellipse_sigma * s_det * sigma_r / r (the last term: the stereo range error the size inherits) [-]
  size_gate_abs_m: 0.3  # absolute part of the size gate [m]
  size_sigma_rel_crater: 0.08  # relative sigma of a crater's detected size besides stereo range and box-edge noise, for the size term of the likelihood [-] (chosen: a crater's box width is its diameter; 5% detector size noise + perspective margin)
  size_sigma_rel_rock: 0.2  # the same for a rock [-] (chosen: the matcher predicts the width across the line of sight from size_x, size_y; irregular outlines and the exposed part spread it by ~20%: RESULTS.md, tuning record)
  box_edge_sigma_px: 0.5  # sigma of one box edge [px]; sets the box-width part of the size sigma (detector spec)
  gate_probability: 0.999  # chi-square probability of the gates: position 3 dof (eq. 5), position + size 4 dof, reprojection 2 dof, PnP residual 2n-6 dof [-] (chosen: the gate alone loses 1 - p of the true matches; the ambiguity, unmapped and stage-1 tests keep the false ones out)
  ambiguity_ratio: 3.0  # reject when best / the other candidates' summed likelihood (or best / unmapped look-alike) is below this [-]
  joint_assignment: true  # assign a frame's detections jointly (no landmark used twice)
  refine_pass: true  # when a frame's fixes shrink the horizontal position covariance plus the map's at least twofold, match the frame again from the position fused with them (beyond the paper: recovers matches a loose prior made ambiguous)
  unmapped_test: true  # reject a match unless it is ambiguity_ratio times likelier than the detection showing a landmark too small for the map (the crater/rock size-frequency laws below the orbital map's limits)
  detector_calibration: auto  # the detector's calibration (detect/calibration.py): P(true landmark | class, confidence, range) in the unmapped test's false-positive hypothesis, so a weak box needs a clearer likelihood ratio, and its boxes' noise (range bias, range, lateral (across the ray: one sigma for both axes, or one each) and size sigmas in units of the box size) added to each detection's measurement model: 'auto' (the calibration beside the YOLO weights when the run's detections are YOLO's, the labels' own, detect/weights/labels.calibration.json, when they are the rendered labels), a calibration JSON file, or null (none: the boxes are exact, as the semantic camera's)
  reprojection_gate_px: 20.0  # stage-1 reprojection gate for an exactly known pose and map [px]; the pose and map uncertainty projected to the image widen it (mlla/consistency.py)
  min_pnp_landmarks: 6  # matched landmarks in one frame for a PnP pose fix (paper §3.5)
  map_model: null  # the map model the matcher and the estimators assume (null: the run's own, meta.yaml map_model; the paper's values when the run states none)
sources:  # Measurement sources shared by the EKF and the graph, each with its own options (as OpenVINS gives each updater its own), so both estimators judge a kind of measurement the same way.
  imu:  # The IMU as the estimators model it: its stated noise, and stretches it did not measure.
    noise_scale: 1.0  # inflation of the run's IMU noise densities in both estimators' process models [-]
    gap_intervals: 4.0  # a sample interval longer than this many median intervals is a gap: the IMU measured nothing there [-]
    filled_min_samples: 10  # this many or more consecutive samples on their neighbours' chord in every noisy channel, to a hundredth of the series' own median noise, are a gap the logger filled by interpolation or hold, not measurements [-] (a real IMU's noise never repeats a line; the KITTI drive shipped with GTSAM has a 1.5 s filled stretch at 34 s that hides a stop)
    gap_accel_sigma_mps2: 1.0  # sigma of the unknown specific force error over a gap [m/s^2] (chosen: a car's manoeuvres and road vibration; the process noise of a gap of length T is that of white noise of density sigma * sqrt(T))
    gap_gyro_sigma_radps: 0.2  # sigma of the unknown angular rate error over a gap [rad/s] (chosen: a car turns at up to ~0.5 rad/s)
    max_gap_s: 10.0  # longest gap the estimators bridge with the gap noise [s]; a run with a longer one is refused (the state after it would be a guess)
  mlla:  # MLLA position fixes (paper §3.5): a FixSourceConfig with the matching rate and the graph's batches.
    gate_probability: 0.99  # chi-square gate on the innovation, as many dof as the measurement has (3 for a position fix): a measurement whose NIS exceeds it is refused by the EKF and kept out of the graph (null: no gate) [-] (paper §3.6.2: 0.99)
    gate_in_graph: false  # the graph refuses MLLA fixes beyond the gate too (false: the paper's graph, whose Huber kernel judges them; the matcher has gated them on the state's covariance already)
    kernel: huber  # robust kernel of the graph factors (paper eq. 15)
    huber_k: 1.345  # Huber threshold [sigma] (1.345: 95 % efficiency at the Gaussian)
    kernel_whitening: innovation  # what the Huber threshold is counted in: 'innovation' sets it so that a measurement is down-weighted only when its innovation exceeds huber_k sigma of S at insertion (a prediction that drifted a few sigmas does not turn good measurements into outliers); 'measurement' counts it in the measurement's own sigma, GTSAM's Robust noise model as is
    sigma_scale: 1.0  # inflation of the measurement's stated sigmas [-]
    sigma_floor_m: 0.0  # the fix's stated covariance has no sigma below this, along any axis [m]
    rate_hz: 1.0  # most frames matched per second, by both estimators: a frame is matched when 1 / rate has passed since the last matched one (null: every frame) [Hz] (chosen: the VO keyframe rate, a frame per metre at 1 m/s; sightings 0.2 s apart share their errors)
    batch_size: 5  # MLLA fixes accumulated before they enter the graph (paper §3.6.1) [-]; a batch enters with the first keyframe update at which at least this many are pending, so a keyframe's fixes enter together
  pnp:  # PnP pose fixes (paper eq. 16) in the EKF.
    gate_probability: 0.99  # chi-square gate, 6 dof [-] (null: no gate)
  external:  # External position fixes (GNSS, total station, ...) from the run's fixes.csv: a FixSourceConfig that can re-acquire. They enter the graph when they arrive, each at a keyframe of its own time.
    gate_probability: 0.99  # chi-square gate on the innovation, as many dof as the measurement has (3 for a position fix): a measurement whose NIS exceeds it is refused by the EKF and kept out of the graph (null: no gate) [-] (paper §3.6.2: 0.99)
    gate_in_graph: true  # the graph refuses measurements beyond the gate too (false: only its kernel judges them, as the paper's graph)
    kernel: huber  # robust kernel of the graph factors (paper eq. 15)
    huber_k: 1.345  # Huber threshold [sigma] (1.345: 95 % efficiency at the Gaussian)
    kernel_whitening: innovation  # what the Huber threshold is counted in: 'innovation' sets it so that a measurement is down-weighted only when its innovation exceeds huber_k sigma of S at insertion (a prediction that drifted a few sigmas does not turn good measurements into outliers); 'measurement' counts it in the measurement's own sigma, GTSAM's Robust noise model as is
    sigma_scale: 1.0  # inflation of the measurement's stated sigmas [-]
    sigma_floor_m: 0.0  # the fix's stated covariance has no sigma below this, along any axis [m]
    reacquire_after: 4  # refused measurements in a row that agree with one another (one offset, drift and acceleration explain them; the drift and offset only, for a velocity) make both estimators re-acquire: the EKF inflates its covariance to admit the newest one, the graph takes them in [-] (0: never)
    reacquire_probability: 0.999  # chi-square probability of the agreement test of the refused measurements about the fitted terms, m (n - terms) dof for n measurements of m components [-]
  wheel:  # A wheel odometer's body velocity from the run's streams/wheel.csv (estimators/state_sources/wheel.py): a StateSourceConfig.
    gate_probability: 0.99  # chi-square gate on the innovation, as many dof as the measurement has (3 for a position fix): a measurement whose NIS exceeds it is refused by the EKF and kept out of the graph (null: no gate) [-] (paper §3.6.2: 0.99)
    gate_in_graph: true  # the graph refuses measurements beyond the gate too (false: only its kernel judges them, as the paper's graph)
    kernel: huber  # robust kernel of the graph factors (paper eq. 15)
    huber_k: 1.345  # Huber threshold [sigma] (1.345: 95 % efficiency at the Gaussian)
    kernel_whitening: innovation  # what the Huber threshold is counted in: 'innovation' sets it so that a measurement is down-weighted only when its innovation exceeds huber_k sigma of S at insertion (a prediction that drifted a few sigmas does not turn good measurements into outliers); 'measurement' counts it in the measurement's own sigma, GTSAM's Robust noise model as is
    sigma_scale: 1.0  # inflation of the measurement's stated sigmas [-]
    reacquire_after: 4  # refused measurements in a row that agree with one another (one offset, drift and acceleration explain them; the drift and offset only, for a velocity) make both estimators re-acquire: the EKF inflates its covariance to admit the newest one, the graph takes them in [-] (0: never)
    reacquire_probability: 0.999  # chi-square probability of the agreement test of the refused measurements about the fitted terms, m (n - terms) dof for n measurements of m components [-]
    enabled: true  # use the stream when the run has one
ekf:  # Error-state EKF (paper §3.6.2).
  vo_gate_probability: 0.9999  # chi-square gate of visual-odometry updates, 6 dof [-]
  use_vo: true  # fuse visual odometry between keyframes (the VINS baseline)
  record_interval_s: 0.2  # without camera frames, the estimate is recorded at the measurements and this often [s]
  use_pose_fixes: true  # fuse PnP pose fixes when the matcher returns one (eq. 16); only without map_error_states, whose landmarks the pose would count twice
  map_error_states: true  # carry each matched landmark's map error as 3 states, so repeated sightings share it (beyond the paper; off = the paper's independent fixes)
  landmark_window_s: 60.0  # a landmark state unseen this long is marginalised [s]; a marginalised landmark is not added again, its later fixes are refused (chosen: RESULTS.md, tuning record)
  max_landmarks: 60  # most landmark states kept; the longest unseen go first [-]
  landmark_random_walk: 0.02  # random walk of the landmark states [m/sqrt(s)] (chosen: sighting errors that vary slowly along the traverse, which neither the constant map error nor white noise covers)
  vo_sigma_scale: 1.0  # inflation of the VO sigmas in the filter [-] (1: the VO's systematic errors are the calibration states below; the Monte Carlo's ekf-nocal, without them, sets its own: eval/montecarlo.py NOCAL_EKF_VO_SIGMA_SCALE; RESULTS.md, tuning record)
  vo_scale_sigma: 0.1  # prior sigma of the VO translation scale error, a filter state (beyond the paper, as an odometer scale factor; 0: not estimated) [-]
  vo_heading_sigma_deg: 5.0  # prior sigma of the VO translation direction bias about body z, a filter state (0: not estimated) [deg]
graph:  # GTSAM factor graph (paper §3.6.1).
  keyframe_interval_s: 1.0  # time between keyframes [s]; with visual odometry its keyframes are the graph's, and gaps longer than this are filled at this interval (VO spans them)
  keyframe_distance_m: null  # also start a keyframe when the predicted distance since the last one reaches this [m] (None: off; at the paper's 1 m/s and 1 s VO keyframes time alone suffices)
  absolute_form: landmarks  # absolute mode: map landmarks as variables with the map position as prior (a landmark's map error shared by all its sightings, as in the data), or each (keyframe, landmark) as a position factor on the fixed map point (map error counted once per sighting: overconfident when a landmark is seen often)
  use_vo: true  # visual odometry between keyframes as BetweenFactorPose3 (the SLAM baseline)
  vo_sigma_scale: 1.0  # inflation of the visual odometry's stated sigmas in its factors [-] (1 with the VO calibration, which takes up the VO's scale and heading biases; without it the VO errs beyond its stated sigmas by a bias that grows with every step, and the Monte Carlo's graph-nocal estimators set their own: eval/montecarlo.py NOCAL_GRAPH_VO_SIGMA_SCALE; RESULTS.md, tuning record)
  vo_scale_sigma: 0.1  # prior sigma of the VO translation scale error, as ekf.vo_scale_sigma, on the first keyframe's VO calibration variable C(0) (beyond the paper; 0 with vo_heading_sigma_deg 0: plain BetweenFactorPose3, the SLAM baseline) [-]
  vo_heading_sigma_deg: 5.0  # prior sigma of the VO translation direction bias about body z, beside vo_scale_sigma [deg]
  vo_scale_random_walk: 0.0002  # random walk of the VO scale error between keyframes, one calibration variable C(k) per keyframe [1/sqrt(s)] (chosen: a chain keeps iSAM2's updates local, as the IMU bias chain does; 0.3 % over the paper's 244 s; RESULTS.md, tuning record)
  vo_heading_random_walk_deg: 0.005  # random walk of the VO heading bias between keyframes [deg/sqrt(s)] (with vo_scale_random_walk; 0.08 deg over 244 s)
  integration_sigma: 0.001  # position integration noise of the preintegration [m/s/sqrt(Hz)] (chosen: 1 mm per 1 s keyframe interval, above the second-order scheme's error; a much tighter one leaves Cholesky an indeterminate system: RESULTS.md, tuning record)
  isam2_factorization: CHOLESKY  # iSAM2 factorisation (CHOLESKY the faster with landmark variables: RESULTS.md, tuning record; on an indeterminate system the online solver rebuilds itself once with QR, which works on the square-root information)
  isam2_relinearize_threshold: 0.1  # iSAM2 relinearises a variable whose delta exceeds this [rad, m/s, bias units, VO calibration units] (GTSAM's default; with the partial check, only cliques whose variables moved that much); positions have their own threshold
  isam2_relinearize_threshold_position_m: 0.5  # the same for keyframe and landmark positions [m] (chosen: with the calibrated VO a better calibration moves the whole trajectory by decimetres, which a lower threshold relinearises and re-eliminates whole; RESULTS.md, tuning record)
  isam2_relinearize_skip: 1  # iSAM2 checks relinearisation every this many updates [-]
  batch_robust: huber  # outliers in the batch smoother: the fixes' Huber kernels as the online pass made them, or graduated non-convexity (gtsam.GncOptimizer, truncated least squares) over the fix factors without kernels, every other factor a known inlier, fixes of weight < 0.5 left out of the marginals
  gnc_inlier_probability: 0.99  # GNC: a fix factor is an inlier below the chi-square of its dimension at this probability [-]
  lm_max_iterations: 100  # Levenberg-Marquardt iteration limit of the batch smoother [-]
  lm_relative_error_tol: 1.0e-08  # batch smoother stops when the error falls by less than this fraction [-]
gnss:  # Simulated GNSS position fixes of B (fixes.csv, source 'external'; mlla_graph/sim/gnss.py).
  enabled: false  # simulate GNSS fixes
  rate_hz: 1.0  # fix rate, from the run start, no latency [Hz] (typical receiver output)
  sigma_horizontal_m: 0.5  # stated and true white error sigma per horizontal axis [m]
  sigma_vertical_m: 1.0  # stated and true white error sigma, vertical [m]
  outlier_fraction: 0.0  # share of fixes with a multipath jump added [-]
  outlier_min_m: 5.0  # smallest horizontal jump of an outlier [m]
  outlier_max_m: 30.0  # largest horizontal jump, drawn uniformly in [min, max] in a uniform direction [m]
  outlier_vertical_ratio: 0.5  # vertical jump sigma over the outlier's horizontal jump [-]
  outages: []  # intervals without fixes, [start_s, duration_s] from the run start [s] (tunnels, urban canyons)
wheel:  # Simulated wheel odometer, the velocity of B in B (streams/wheel.csv; mlla_graph/sim/wheel.py).
  enabled: false  # simulate a wheel odometer
  rate_hz: 10.0  # sample rate, from the run start, no latency [Hz]
  sigma_forward_mps: 0.02  # stated and true white error sigma, forward [m/s] (2 % of the rover's 1 m/s)
  sigma_lateral_mps: 0.02  # stated and true white error sigma, sideways (sideslip) [m/s]
  sigma_vertical_mps: 0.02  # stated and true white error sigma, up [m/s]
  slip_fraction: 0.0  # share of samples that over-read forward by a slip [-]
  slip_min_mps: 0.1  # smallest slip [m/s]
  slip_max_mps: 0.5  # largest slip, drawn uniformly in [min, max] [m/s]
