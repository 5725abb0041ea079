# The paper scenario with a wheel odometer beside the IMU, the stereo VO and MLLA: the
# velocity of B in B at 10 Hz, 2 cm/s white errors, and 5 % of the samples slipping
# forward by 0.1-0.5 m/s (the wheel state source refuses what its gate finds; docs/
# architecture.md, "How to add a measurement source"). Every key not named here is
# configs/paper.yaml's. Use: mlla montecarlo --config configs/paper_wheel.yaml --runs 10 --out DIR
wheel:
  enabled: true  # simulate a wheel odometer (streams/wheel.csv)
  slip_fraction: 0.05  # share of samples that over-read forward by a slip [-]
