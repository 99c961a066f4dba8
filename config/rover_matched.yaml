# pip-rover: matched-dynamics variant of config/rover.yaml (whose header says which values
# are the paper's and which the project's). The left wheel keeps the paper's LQ design; the
# right wheel gets the same closed-loop poles (core: matched_design), so both wheels answer
# a reference with the same transient and turns end on heading.  Every value below differs
# from its parameter's default, or says why it is stated anyway ("= default:").
#
# Run each node with:  ros2 run <pkg> <exe> --ros-args -r __node:=<name> --params-file config/rover_matched.yaml

/**:
  ros__parameters:
    sample_rate_hz: 20.0      # = default: the paper's rate; changed here, every node follows

/**/rover_sim:
  ros__parameters: {}

/**/left_pip:
  ros__parameters: {}         # the paper's left motor and design: the defaults

/**/right_pip:
  ros__parameters:
    wheel: right
    model.a: [-0.2507]        # eq. (14), the right motor
    model.b: [0.9572]
    design.method: matched    # the left wheel's LQ design, its poles on this model
    match.a: [-0.25]          # the left motor (match.* defaults to the right one)
    match.b: [1.2639]
    design.q: [50.0, 1.0]     # = default: the left wheel's Q, stated as the design matched
    design.r: 1.0             # = default: the left wheel's R

/**/path_planner:
  ros__parameters: {}

/**/odometry:
  ros__parameters: {}
