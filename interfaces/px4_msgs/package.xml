<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>px4_msgs</name>
  <version>1.15.0</version>
  <description>
    Stand-in for PX4's px4_msgs, release v1.15: OffboardControlMode, VehicleTorqueSetpoint,
    VehicleThrustSetpoint, VehicleAttitude, VehicleAngularVelocity, VehicleStatus,
    VehicleCommand, VehicleRatesSetpoint and VehicleAttitudeSetpoint, field for field as
    PX4 v1.15 defines them (same type names and layouts, so PX4's uXRCE-DDS bridge matches
    them). Only for tests and machines without the real px4_msgs; flmpc_ros uses whichever
    px4_msgs is installed.
  </description>
  <maintainer email="maintainers@flmpc-ros.invalid">flmpc_ros maintainers</maintainer>
  <license>Apache-2.0</license>

  <buildtool_depend>ament_cmake</buildtool_depend>
  <buildtool_depend>rosidl_default_generators</buildtool_depend>
  <exec_depend>rosidl_default_runtime</exec_depend>
  <member_of_group>rosidl_interface_packages</member_of_group>

  <export>
    <build_type>ament_cmake</build_type>
  </export>
</package>
