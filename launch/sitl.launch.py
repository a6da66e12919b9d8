"""
Fly a PX4 or ArduPilot: the attitude controller and the MAVLink bridge.

The controller closes its loop on the autopilot's attitude (``state/imu`` remapped to
the bridge's ``autopilot/imu``); the bridge streams the controller's targets to the
autopilot as SET_ATTITUDE_TARGET. Usage::

    ros2 launch flmpc_ros sitl.launch.py autopilot:=px4
    ros2 launch flmpc_ros sitl.launch.py autopilot:=ardupilot connection:=tcp:127.0.0.1:5760

Arguments: ``autopilot`` (px4 | ardupilot: config/bridge_<autopilot>.yaml),
``connection`` (pymavlink string; empty: that file's default), ``mask_mode`` (empty:
that file's, rates for PX4 and attitude_rates for ArduPilot),
``controller_params`` (a config/ name or a path), ``loop_mode``, ``namespace`` and
``controller_fifo_priority``. The setpoint goes to ``setpoint/euler`` in that namespace.
The nodes are ``flmpc_ros.ros.wiring.sitl``.
"""

from flmpc_ros.ros import wiring
from flmpc_ros.ros.launch_support import describe


def generate_launch_description():
    """Declare the arguments and the nodes of ``wiring.sitl``."""
    return describe(wiring.SITL_ARGUMENTS, wiring.sitl_from_arguments)
