# pip-rover: matched-dynamics variant. The left wheel keeps the paper's LQ design; the right
# wheel gets the same closed-loop poles (core: matched_design), so both wheels answer a
# reference with the same transient and turns end on heading.
# Run each node with:  ros2 run <pkg> <exe> --ros-args -r __node:=<name> --params-file config/rover.yaml
# Models in the eq. (7) convention A = 1 + a1 z^-1 (so a1 = -0.2507 is y_k = 0.2507 y_k-1 + ...),
# y in rpm, u in percent of the drive voltage; topics carry rad/s.

# Shared by every node (a node takes only the parameters it declares).
/**:
  ros__parameters:
    sample_rate_hz: 20.0
    wheel_radius_m: 0.1
    track_m: 0.5

/**/rover_sim:
  ros__parameters:
    seed: 0
    left.a: [-0.25]          # eq. (14), left motor
    left.b: [1.2639]
    right.a: [-0.2507]       # eq. (14), right motor
    right.b: [0.9572]
    tach_noise_std_rad_s: 0.0
    command_timeout_samples: 2

/**/left_pip:
  ros__parameters:
    wheel: left
    model.a: [-0.25]
    model.b: [1.2639]
    model.y_unit: rpm
    design.method: lq
    design.q: [50.0, 1.0]     # section 7: Q = diag[50 1], R = 1  ->  k = [0.1957 -0.1036]
    design.r: 1.0
    limits.u_min: 0.0
    limits.u_max: 100.0

/**/right_pip:
  ros__parameters:
    wheel: right
    model.a: [-0.2507]
    model.b: [0.9572]
    model.y_unit: rpm
    design.method: matched    # the left wheel's LQ design (below), its poles on this model
    match.a: [-0.25]
    match.b: [1.2639]
    design.q: [50.0, 1.0]
    design.r: 1.0
    limits.u_min: 0.0
    limits.u_max: 100.0

/**/wheel_io:
  ros__parameters:
    command_timeout_samples: 2
    labjack.left_ai: 0
    labjack.right_ai: 1
    labjack.left_ao: 0
    labjack.right_ao: 1
    # Tachometer 0-12 V reduced to 0-5 V at the U12 (paper section 3.2); 55 rpm full scale.
    tach.left_gain_rad_s_per_v: 1.152
    tach.right_gain_rad_s_per_v: 1.152
    drive.volts_per_percent: 0.05

/**/path_planner:
  ros__parameters:
    obstacle.x: 10.0          # a 2 m cube, centre 0.3 m left of the line, 10 m ahead
    obstacle.y: 0.3
    obstacle.size: 2.0
    clearance_m: 0.3
    rover_half_width_m: 0.3
    cruise_speed_m_s: 0.4     # 4 rad/s = 38 rpm at the wheels on the straights
    max_accel_m_s2: 0.2
    max_wheel_speed_rad_s: 5.76   # 55 rpm, the top of the paper's range
    min_turn_radius_m: 1.0
    goal_distance_m: 20.0

/**/odometry:
  ros__parameters:
    wheel_speed_noise_std_rad_s: 0.05
