<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>pip_rover_hw</name>
  <version>0.1.0</version>
  <description>Wheel I/O for pip-rover: the shared 20 Hz sample loop, command watchdog and the LabJack U12 tachometer and motor-drive backend.</description>
  <maintainer email="pip-rover@example.com">pip-rover developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>pip_rover_common</exec_depend>
  <exec_depend>pip_rover_interfaces</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <!-- LabJackPython (module u12) has no rosdep key: pip install LabJackPython (README). -->

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
