"""The simulated scene: terrain (DEM), true landmarks (craters, rocks) and the orbital map."""
