cmake_minimum_required(VERSION 3.16)
project(pip_rover_interfaces)

# pip-rover's own messages: the data that travels between its nodes and that no
# standard type carries (a wheel's closed loop, the plan's status, the lock step's
# count, a node's readiness, the I/O loop's figures).  A plain rosidl package, built by colcon on both paths.
find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)
find_package(geometry_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/ClosedLoop.msg"
  "msg/PlanStatus.msg"
  "msg/LockStep.msg"
  "msg/NodeReady.msg"
  "msg/IOStatistics.msg"
  "msg/PlanSample.msg"
  DEPENDENCIES std_msgs geometry_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
