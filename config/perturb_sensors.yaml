# The odometry-side gaps of the reach-the-goal grid, drawn together: wheels and track
# that are not what odometry assumes, and a coarse tachometer.  Wheel odometry cannot
# see them, so run this study with absolute fixes:
#   robustness --perturb config/perturb_sensors.yaml --pose-fixes 1
rover_sim:
  left.radius_m: {uniform: [0.098, 0.102]}      # the nominal wheel: 0.1 m
  right.radius_m: {uniform: [0.098, 0.102]}
  track_m: {uniform: [0.49, 0.51]}              # the nominal track: 0.5 m
  tach_quantum_rad_s: {values: [0.0, 0.05, 0.1]}
