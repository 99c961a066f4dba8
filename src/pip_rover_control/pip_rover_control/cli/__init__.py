"""Command-line tools of pip_rover_control (no rclpy)."""
