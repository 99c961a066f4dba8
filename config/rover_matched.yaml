# pip-rover: matched-dynamics variant. The left wheel keeps the paper's LQ design; the right
# wheel gets the same closed-loop poles (core: matched_design), so both wheels answer a
# reference with the same transient and turns end on heading.
# Run each node with:  ros2 run <pkg> <exe> --ros-args -r __node:=<name> --params-file config/rover.yaml
# Models in the eq. (7) convention A = 1 + a1 z^-1 (so a1 = -0.2507 is y_k = 0.2507 y_k-1 + ...),
# y in rpm, u in percent of the drive voltage; topics carry rad/s.

/**/rover_sim:
  ros__parameters:
    sample_rate_hz: 20.0
    fast: false
    seed: 0
    left.a: [-0.25]          # eq. (14), left motor
    left.b: [1.2639]
    right.a: [-0.2507]       # eq. (14), right motor
    right.b: [0.9572]
    tach_noise_std_rad_s: 0.0
    wheel_radius_m: 0.1
    track_m: 0.5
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
    sample_rate_hz: 20.0
    command_timeout_samples: 2
    labjack.left_ai: 0
    labjack.right_ai: 1
    labjack.left_ao: 0
    labjack.right_ao: 1
    # Tachometer 0-12 V reduced to 0-5 V at the U12 (paper section 3.2); 55 rpm full scale.
    tach.left_gain_rad_s_per_v: 1.152
    tach.right_gain_rad_s_per_v: 1.152
    drive.volts_per_percent: 0.05
