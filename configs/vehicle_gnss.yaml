# A car with an automotive MEMS IMU and GNSS on city blocks: the development case for
# estimators that must hold on real car data (README, "Vehicle + GNSS scenario").
# Only the keys that differ from the defaults; `mlla config show --config
# configs/vehicle_gnss.yaml` prints all of them, with units. The route is the defaults of
# trajectory.vehicle (480 s, 10 m/s cruise, 10-15 m corners, stops), drawn per seed.
gravity_mps2: [0.0, 0.0, -9.80665]  # gravity in G [m/s^2] (Earth, standard gravity)
trajectory:
  source: vehicle  # a car on city blocks (trajectory.vehicle), no terrain needed
imu:  # chosen: automotive MEMS (consumer-automotive 6-axis parts, e.g. ST ASM330, Bosch SMI, after factory calibration)
  rate_hz: 100.0  # nominal sample rate [Hz] (a car logger's IMU stream)
  timing_jitter_s: 0.0012  # sigma of each sample time about its slot [s] (shortest intervals ~3 ms, as in recorded car data: 2.6-20 ms)
  dropout_fraction: 0.01  # share of samples lost, each leaving a 20 ms interval [-] (logger drops)
  accel_noise_density: 1.0e-3  # white noise [m/s^2/sqrt(Hz)] (chosen: automotive MEMS, 100 ug/sqrt(Hz))
  gyro_noise_density: 1.0e-4  # white noise [rad/s/sqrt(Hz)] (chosen: automotive MEMS, 0.0057 deg/s/sqrt(Hz), ARW 0.34 deg/sqrt(h))
  accel_bias_random_walk: 1.0e-4  # bias random walk [m/s^3/sqrt(Hz)] (chosen: automotive MEMS, the bias wanders ~0.2 mg over the 480 s drive)
  gyro_bias_random_walk: 2.0e-6  # bias random walk [rad/s^2/sqrt(Hz)] (chosen: automotive MEMS, ~9 deg/h over the drive, its bias instability)
  accel_bias_repeatability_mg: 5.0  # turn-on bias sigma [mg] (chosen: automotive MEMS, several mg)
  gyro_bias_repeatability_dph: 100.0  # turn-on bias sigma [deg/h] (chosen: automotive MEMS, tens to hundreds of deg/h)
camera:
  enabled: false  # no lunar scene, map, frames or VO; truth at trajectory.truth_rate_hz (10 Hz) over the whole IMU span
gnss:  # defaults kept: 1 Hz, sigma 0.5 m horizontal, 1.0 m vertical, no outliers, no outages (the clean case)
  enabled: true  # simulate GNSS fixes (fixes.csv); add outlier_fraction / outages for the hard cases
initial:  # what a car's alignment gives (GNSS position and velocity, levelling, GNSS course)
  sigma_pos_m: [1.0, 1.0, 1.0]  # initial position sigma [m] (a GNSS fix)
  sigma_vel_mps: [0.2, 0.2, 0.2]  # initial velocity sigma [m/s] (GNSS velocity / odometry)
  sigma_att_deg: [0.5, 0.5, 2.0]  # initial attitude sigma about G x, y, z [deg] (roll and pitch from levelling, yaw from the GNSS course)
