cmake_minimum_required(VERSION 3.8)
project(mavros_msgs)

# A stand-in for MAVROS's mavros_msgs: AttitudeTarget only.
# Built by scripts/build_interfaces.sh; see interfaces/README.md.
find_package(ament_cmake REQUIRED)
include(${CMAKE_CURRENT_LIST_DIR}/../cmake/flmpc_generators.cmake)
find_package(geometry_msgs REQUIRED)
find_package(std_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  msg/AttitudeTarget.msg
  DEPENDENCIES geometry_msgs std_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
