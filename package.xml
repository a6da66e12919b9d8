<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>flmpc_ros</name>
  <version>0.1.0</version>
  <description>
    Feedback-linearization MPC for quadrotor attitude control: a pure-Python
    control core with thin ROS 2 nodes, a simulated plant and a MAVLink bridge.
  </description>
  <maintainer email="maintainers@flmpc-ros.invalid">flmpc_ros maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>ament_index_python</exec_depend>

  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <!-- osqp has no Debian/Ubuntu package. "python3-osqp-pip" follows rosdistro's
       naming for pip-only keys but was NOT confirmed to exist in rosdep/python.yaml.
       If `rosdep resolve python3-osqp-pip` fails, install osqp with pip (version in
       requirements.txt) and have rosdep skip this key (its skip-keys option). -->
  <exec_depend>python3-osqp-pip</exec_depend>
  <!-- pymavlink is pip-only in rosdistro too: its key is "python3-pymavlink-pip"
       (there is no "python3-pymavlink" key). -->
  <exec_depend>python3-pymavlink-pip</exec_depend>
  <!-- numba compiles the controllers' per-step kernels (flmpc_ros/core/compiled.py). rosdistro has
       the key (Ubuntu's python3-numba, ros/rosdistro#36477); where that package is missing or
       too old for the system Python, pip install numba (version in requirements.txt).
       Without numba the same code runs interpreted: correct, but slower (docs/performance.md). -->
  <exec_depend>python3-numba</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>

  <!-- Optional features, declared as REP 149 conditional dependencies: nothing needs them
       unless the condition's environment variable is set, so rosdep and colcon skip them by
       default. px4_msgs is not a rosdep key: build PX4's px4_msgs (the branch of your
       firmware, e.g. release/1.16) in your workspace; FLMPC_WITH_PX4=1 then makes colcon
       build it before this package. px4_dds_bridge needs it, and exits with what to install
       when it is missing. mavros_msgs (ros-jazzy-mavros-msgs) is needed only by the
       controller's mavros_output: FLMPC_WITH_MAVROS=1 lets rosdep install it. -->
  <exec_depend condition="$FLMPC_WITH_PX4 == 1">px4_msgs</exec_depend>
  <exec_depend condition="$FLMPC_WITH_MAVROS == 1">mavros_msgs</exec_depend>

  <test_depend>ament_flake8</test_depend>
  <test_depend>ament_pep257</test_depend>
  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
