cmake_minimum_required(VERSION 3.8)
project(marsupial_deploy_msgs)

# Interface package: DecisionPoint, DeployCommand, MissionStatus, FleetState (see msg/) and GetThresholds (srv/). Built by colcon on a ROS 2 Jazzy
# install, or by the Makefile against the PyPI ROS wheels (CMAKE_PREFIX_PATH = the virtualenv).

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)
find_package(geometry_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/DecisionPoint.msg"
  "msg/DeployCommand.msg"
  "msg/CarrierStatus.msg"
  "msg/MissionStatus.msg"
  "msg/FleetState.msg"
  "srv/GetThresholds.srv"
  DEPENDENCIES std_msgs geometry_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
