<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>tf2_msgs</name>
  <version>0.36.0</version>
  <description>
    tf2_msgs/TFMessage only, for the PyPI path (b), where no tf2_msgs wheel exists. Its
    message text is the real package's, so its type hash (RIHS01) is the same and rviz2,
    tf2 and rosbag2 take the messages. scripts/setup builds it only when no tf2_msgs is
    importable: on the apt path the real package is used.
  </description>
  <maintainer email="pip-rover@example.invalid">pip-rover</maintainer>
  <license>BSD-3-Clause</license>

  <buildtool_depend>ament_cmake</buildtool_depend>
  <buildtool_depend>rosidl_default_generators</buildtool_depend>
  <depend>builtin_interfaces</depend>
  <depend>geometry_msgs</depend>
  <exec_depend>rosidl_default_runtime</exec_depend>
  <member_of_group>rosidl_interface_packages</member_of_group>

  <export>
    <build_type>ament_cmake</build_type>
  </export>
</package>
