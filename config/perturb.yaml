# A robustness study's reality gaps (robustness --perturb config/perturb.yaml): each
# parameter of rover_sim (the true plant) or the planner's obstacle, with its
# distribution: {uniform: [low, high]}, {normal: [mean, std]} or {values: [...]}.
# The controllers keep their models: these are what they do not know.  These are the
# plant-side gaps of the reach-the-goal grid (bench/robustness.py), drawn together:
# the wheel odometry cannot see them, and the pose loop must still reach the goal.
rover_sim:
  left.gain_mismatch: {uniform: [0.9, 1.1]}
  right.gain_mismatch: {uniform: [0.9, 1.1]}
  left.pole_mismatch: {uniform: [0.8, 1.2]}     # the pole 0.25 -> 0.20 .. 0.30
  right.pole_mismatch: {uniform: [0.8, 1.2]}
  dead_zone_percent: {uniform: [0.0, 5.0]}
path_planner:
  obstacle.x: {uniform: [6.0, 12.0]}
  obstacle.y: {uniform: [-0.5, 0.5]}
  obstacle.size: {uniform: [1.0, 2.0]}
