"""
Fly PX4 over uXRCE-DDS with the torque law itself: the controller and px4_dds_bridge.

The controller closes its loop on PX4's attitude (``state/imu`` remapped to the bridge's
``autopilot/imu``); the bridge streams OffboardControlMode and the controller's torque
(normalized VehicleTorqueSetpoint) or its next-step rates or attitude to PX4's
``/fmu/in`` topics. PX4's uXRCE-DDS client and MicroXRCEAgent must run (docs/px4_dds.md).
Usage::

    ros2 launch flmpc_ros px4_dds.launch.py
    ros2 launch flmpc_ros px4_dds.launch.py mode:=body_rate px4_namespace:=px4_1
    ros2 launch flmpc_ros px4_dds.launch.py px4_version:=1.16 managed:=true

Arguments: ``mode`` (thrust_and_torque | body_rate | attitude), ``px4_namespace``,
``px4_version`` (auto | 1.15 | 1.16 | 1.17: whose topic names; auto reads them from the
graph), ``controller_params``, ``namespace``, ``controller_fifo_priority``,
``actuation_delay_s``, ``rate_margin``, and ``managed`` / ``autostart`` (lifecycle nodes,
as in the other launch files). Arming and offboard
are a service call (``px4/arm_offboard``), never automatic. The setpoint goes to
``setpoint/euler``. The nodes are ``flmpc_ros.ros.wiring.px4_dds``.
"""

from flmpc_ros.ros import wiring
from flmpc_ros.ros.launch_support import describe


def generate_launch_description():
    """Declare the arguments and the nodes of ``wiring.px4_dds``."""
    return describe(wiring.PX4_DDS_ARGUMENTS, wiring.px4_dds_from_arguments)
