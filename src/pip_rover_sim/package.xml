<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>pip_rover_sim</name>
  <version>0.1.0</version>
  <description>Simulated pip-rover plant: both wheel motors (the paper's eq. 14 models) and the rover's true pose, real time or lock-step fast mode.</description>
  <maintainer email="pip-rover@example.com">pip-rover developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>pip_rover_common</exec_depend>
  <exec_depend>pip_rover_control</exec_depend>
  <exec_depend>pip_rover_hw</exec_depend>
  <exec_depend>pip_rover_interfaces</exec_depend>
  <exec_depend>pip_rover_planner</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>tf2_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <!-- mcap (module mcap: bags) has no rosdep key: pip install mcap (README). -->

  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-pytest-xdist</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
