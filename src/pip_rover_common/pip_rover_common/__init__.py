"""pip_rover_common: what every pip-rover package shares, and nothing package-specific.

The bottom of the dependency order (common, control, hw, planner, sim: each package
imports only those to its left):

* ``validate``: input checks, one place (no rclpy);
* ``kinematics``: the paper's eqs. (1)-(5) for a differential drive (no rclpy);
* ``fileio``: atomic file writes (no rclpy);
* ``cli``: one-line errors for every command line (no rclpy);
* ``msgs``: message conversion (poses, odometry, paths, the stamped wheel samples);
* ``ros_util``: parameter declaration, diagnostics, the one ``main`` of every node;
* ``procs``: start an executable as ``ros2 run`` does.
"""
