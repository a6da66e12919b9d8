"""
Fly a PX4 or ArduPilot SITL: the attitude controller and the MAVLink bridge.

The controller closes its loop on the autopilot's attitude: its ``state/imu`` input
is remapped to the bridge's ``autopilot/imu``; the bridge streams the controller's
next-step setpoint to the autopilot as SET_ATTITUDE_TARGET. Usage::

    ros2 launch flmpc_ros sitl.launch.py autopilot:=px4
    ros2 launch flmpc_ros sitl.launch.py autopilot:=ardupilot connection:=tcp:127.0.0.1:5760

Arguments: ``autopilot`` (px4 | ardupilot; picks config/bridge_<autopilot>.yaml),
``connection`` (a pymavlink string; empty: that file's SITL default), ``mask_mode``
(attitude | rates | attitude_rates), ``controller_params`` (the controller's
parameter file), ``loop_mode`` (the controller's: per_state, one step per autopilot
state, by default; or timer), ``controller_fifo_priority`` (0: normal scheduling; P: the
controller runs under ``chrt -f P``) and ``namespace``. The setpoint goes to ``setpoint/euler``
(geometry_msgs/Vector3Stamped, REP 103 roll, pitch, yaw) in that namespace.
"""

from flmpc_ros import topics
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.conditions import IfCondition
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution, PythonExpression
from launch_ros.actions import Node
from launch_ros.substitutions import FindPackageShare

PACKAGE = 'flmpc_ros'


def _arguments():
    config = PathJoinSubstitution([FindPackageShare(PACKAGE), 'config'])
    return [
        DeclareLaunchArgument('autopilot', default_value='px4', choices=['px4', 'ardupilot'],
                              description='which autopilot SITL runs'),
        DeclareLaunchArgument('connection', default_value='',
                              description='pymavlink connection string; empty: the '
                                          'SITL default of config/bridge_<autopilot>.yaml'),
        DeclareLaunchArgument('mask_mode', default_value='attitude_rates',
                              choices=['attitude', 'rates', 'attitude_rates'],
                              description='SET_ATTITUDE_TARGET fields the bridge sends'),
        DeclareLaunchArgument('controller_params',
                              default_value=PathJoinSubstitution([config, 'flmpc.yaml']),
                              description="the controller's parameter file"),
        DeclareLaunchArgument('loop_mode', default_value='per_state',
                              choices=['per_state', 'timer'],
                              description="the controller's loop: one step per autopilot "
                                          'state, or one every ts'),
        DeclareLaunchArgument('namespace', default_value='',
                              description='namespace of both nodes (e.g. uav1)'),
        DeclareLaunchArgument('controller_fifo_priority', default_value='0',
                              description='SCHED_FIFO priority of the controller (chrt -f; '
                                          'needs CAP_SYS_NICE or an rtprio limit); 0: the '
                                          'normal scheduler'),
    ]


def _bridge_parameters():
    autopilot = LaunchConfiguration('autopilot')
    # a list of substitutions is one concatenated path (bridge_px4.yaml, bridge_ardupilot.yaml)
    bridge_file = [FindPackageShare(PACKAGE), '/config/bridge_', autopilot, '.yaml']
    overrides = {'autopilot': autopilot, 'mask_mode': LaunchConfiguration('mask_mode')}
    return [bridge_file, overrides]


def _fifo_prefix(priority):
    # 'chrt -f P' for P > 0, else '' (launch splits the prefix with shlex: '' adds nothing)
    return PythonExpression(["'chrt -f ' + str(int(", priority, ')) if int(', priority,
                             ") > 0 else ''"])


def generate_launch_description():
    namespace = LaunchConfiguration('namespace')
    connection = LaunchConfiguration('connection')
    controller = Node(
        package=PACKAGE, executable='controller', name='controller', namespace=namespace,
        parameters=[PathJoinSubstitution([FindPackageShare(PACKAGE), 'config',
                                          'controller_node.yaml']),
                    LaunchConfiguration('controller_params'),
                    # delay compensation predicts a torque-driven plant; the autopilot
                    # follows the attitude/rate targets instead, so it is off here
                    {'state_input': 'imu', 'loop_mode': LaunchConfiguration('loop_mode'),
                     'delay_compensation': False}],
        remappings=[(topics.STATE_IMU, topics.AUTOPILOT_IMU)],
        prefix=_fifo_prefix(LaunchConfiguration('controller_fifo_priority')),
        output='screen', emulate_tty=True)
    bridge_default = Node(
        package=PACKAGE, executable='mavlink_bridge', name='mavlink_bridge',
        namespace=namespace, parameters=_bridge_parameters(), output='screen',
        emulate_tty=True,
        condition=IfCondition(PythonExpression(["'", connection, "' == ''"])))
    bridge_custom = Node(
        package=PACKAGE, executable='mavlink_bridge', name='mavlink_bridge',
        namespace=namespace,
        parameters=_bridge_parameters() + [{'connection': connection}],
        output='screen', emulate_tty=True,
        condition=IfCondition(PythonExpression(["'", connection, "' != ''"])))
    return LaunchDescription([*_arguments(), controller, bridge_default, bridge_custom])
