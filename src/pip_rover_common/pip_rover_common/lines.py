"""What a core has to say, for its node to log: ``(level, text)`` lines.

A core imports no rclpy, so it logs nothing itself: it returns (or keeps until asked)
the lines it has to say, with one of the levels below, and its node logs them through
:func:`pip_rover_common.ros_util.say`.  The planner's session and twist_to_wheels' core
say their lines this way, and a test reads them without DDS.
"""

INFO, WARN, ERROR = 'info', 'warn', 'error'
#: One line a core has to say.
Line = tuple[str, str]
