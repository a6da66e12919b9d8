<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>px4_msgs</name>
  <version>1.17.0</version>
  <description>
    Stand-in for PX4's px4_msgs covering releases v1.15, v1.16 and v1.17: the messages
    px4_dds_bridge and its test peer use, field for field as PX4 defines them. The plain
    names carry the newest layout (v1.17), older layouts carry PX4's versioned names
    (VehicleStatusV0, VehicleAttitudeSetpointV0); see interfaces/README.md. Only for tests
    and machines without the real px4_msgs; flmpc_ros uses whichever px4_msgs is installed.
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
