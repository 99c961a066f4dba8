# pip-rover's default job: the paper's wheel controllers on a rover of the project's making.
#
# The paper's (tdc-ground-vehicle paper, sections 3 and 7): the motor models (eq. 14, the
# defaults of rover_sim's left.*/right.* and of each controller's model.*), the LQ gains
# of section 7, the 20 Hz rate, the 0-100 % drive (0-55 rpm) and an obstacle of at most 3 m.
# The project's (the paper gives none of them): the geometry (r 0.1 m, H 0.5 m), the
# speeds and ramps, the obstacle's placement and size, the goal, and the pose tracking
# (tracking.*).  Every value below differs from its parameter's default, or says why it is
# stated anyway ("= default:"); the rest are the defaults, each node's listed in
# docs/nodes/<node>.md.
#
# Run each node with:  ros2 run <pkg> <exe> --ros-args -r __node:=<name> --params-file config/rover.yaml
# The /**/ keys match a node of that name in any namespace (-r __ns:=/rover1 works).
# Models in the eq. (7) convention A = 1 + a1 z^-1 (so a1 = -0.2507 is y_k = 0.2507 y_k-1 + ...),
# y in rpm, u in percent of the drive voltage; topics carry rad/s.

# Shared by every node (a node takes only the parameters it declares).
/**:
  ros__parameters:
    sample_rate_hz: 20.0      # = default: the paper's rate; changed here, every node follows

/**/rover_sim:
  ros__parameters: {}         # the paper's motors, no noise: the defaults

/**/left_pip:
  ros__parameters: {}         # the paper's left motor, LQ with Q = diag[50 1], R = 1: the defaults

/**/right_pip:
  ros__parameters:
    wheel: right
    model.a: [-0.2507]        # eq. (14), the right motor
    model.b: [0.9572]
    design.q: [700.0, 1.0]    # section 7: Q = diag[700 1], R = 10  ->  k = [0.2580 -0.0384]
    design.r: 10.0

/**/path_planner:
  ros__parameters: {}         # a 2 m cube 10 m ahead, 0.3 m left of the line; goal 20 m: the defaults

/**/odometry:
  ros__parameters: {}
