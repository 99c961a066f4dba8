"""pip_rover_hw: Wheel I/O: shared sample loop and the LabJack U12 backend."""
