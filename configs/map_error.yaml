# The map-error sweep (paper §4.1, Fig. 16): the paper scenario with an isotropic orbital
# map error, swept over sigma_map by `mlla sweep --param orbital_map.sigma_m` (the same sigma
# on all three axes, simulated and, through the run's stated map model, assumed by the
# matcher and the estimators). Only the key that differs from the defaults.
orbital_map:
  rho_xy: 0.0  # horizontal error correlation [-] (isotropic: the sweep varies sigma alone)
