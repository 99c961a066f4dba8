"""pip_rover_sim: Simulated rover plant node."""
