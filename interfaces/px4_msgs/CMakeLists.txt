cmake_minimum_required(VERSION 3.8)
project(px4_msgs)

# A stand-in for PX4's px4_msgs (releases v1.15, v1.16, v1.17): only the messages
# px4_dds_bridge uses; see interfaces/README.md for how the versions are carried.
# Built by scripts/build_interfaces.sh; see interfaces/README.md.
find_package(ament_cmake REQUIRED)
include(${CMAKE_CURRENT_LIST_DIR}/../cmake/flmpc_generators.cmake)

rosidl_generate_interfaces(${PROJECT_NAME}
  msg/OffboardControlMode.msg
  msg/SensorCombined.msg
  msg/VehicleAngularVelocity.msg
  msg/VehicleAttitude.msg
  msg/VehicleAttitudeSetpoint.msg
  msg/VehicleAttitudeSetpointV0.msg
  msg/VehicleCommand.msg
  msg/VehicleOdometry.msg
  msg/VehicleRatesSetpoint.msg
  msg/VehicleStatus.msg
  msg/VehicleStatusV0.msg
  msg/VehicleThrustSetpoint.msg
  msg/VehicleTorqueSetpoint.msg
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
