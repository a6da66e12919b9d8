<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>mavros_msgs</name>
  <version>2.0.0</version>
  <description>
    Stand-in for MAVROS's mavros_msgs with AttitudeTarget only (header, type_mask,
    orientation, body_rate, thrust and the IGNORE_* mask constants, as mavros_msgs
    defines it). Only for tests and machines without MAVROS.
  </description>
  <maintainer email="maintainers@flmpc-ros.invalid">flmpc_ros maintainers</maintainer>
  <license>Apache-2.0</license>

  <buildtool_depend>ament_cmake</buildtool_depend>
  <buildtool_depend>rosidl_default_generators</buildtool_depend>
  <depend>geometry_msgs</depend>
  <depend>std_msgs</depend>
  <exec_depend>rosidl_default_runtime</exec_depend>
  <member_of_group>rosidl_interface_packages</member_of_group>

  <export>
    <build_type>ament_cmake</build_type>
  </export>
</package>
