<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>pip_rover_interfaces</name>
  <version>0.1.0</version>
  <description>pip-rover's messages: a wheel's closed loop (ClosedLoop), the plan's status (PlanStatus) the lock-step sim's count (LockStep), a node's readiness (NodeReady) and the wheel-I/O loop's figures (IOStatistics).</description>
  <maintainer email="pip-rover@example.com">pip-rover developers</maintainer>
  <license>Apache-2.0</license>

  <buildtool_depend>ament_cmake</buildtool_depend>
  <buildtool_depend>rosidl_default_generators</buildtool_depend>
  <depend>std_msgs</depend>
  <depend>geometry_msgs</depend>
  <exec_depend>rosidl_default_runtime</exec_depend>
  <member_of_group>rosidl_interface_packages</member_of_group>

  <export>
    <build_type>ament_cmake</build_type>
  </export>
</package>
