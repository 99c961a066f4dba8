"""pip_rover_planner: Obstacle-avoidance path planner and odometry nodes."""
