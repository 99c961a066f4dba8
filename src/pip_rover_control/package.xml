<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>pip_rover_control</name>
  <version>0.1.0</version>
  <description>True Digital Control for pip-rover: transfer-function models, NMSS form, PIP design (LQ and pole assignment), the incremental PIP law, SRIV identification and the per-wheel 20 Hz PIP controller node.</description>
  <maintainer email="pip-rover@example.com">pip-rover developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>pip_rover_common</exec_depend>
  <exec_depend>pip_rover_interfaces</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
