"""
Launch the simulated closed loop: sim_node, controller and reference.

The launch arguments:
- ``scenario`` (default ``case2``): shipped scenario name or path; sim_node takes the
  initial state, noise, disturbance and model mismatch from it, reference its reference.
- ``controller`` (default ``flmpc``): ``controller_type`` (flmpc, lmpc, ampc, cascaded).
- ``lockstep`` (default ``false``): sim_node owns /clock and advances one control
  period per torque command (controller ``loop_mode: per_state`` with reliable state,
  everything on sim time); ``false`` runs against wall time.
- ``namespace`` (default none): namespace of the three nodes, e.g. ``/uav1``. In lockstep
  /clock is remapped to ``<namespace>/clock``, so several loops can share a domain.
- ``controller_fifo_priority`` (default ``0``): P > 0 runs the controller under
  ``chrt -f P`` (SCHED_FIFO; needs CAP_SYS_NICE or an rtprio limit), which is what keeps
  its latency tail below 1 ms on a loaded machine (README, Performance).

Example: ``ros2 launch flmpc_ros closed_loop.launch.py scenario:=case3 lockstep:=true``.
``flmpc-closed-loop`` runs the same nodes without ros2 launch and records the result.
"""

import os

from ament_index_python.packages import get_package_share_directory
from flmpc_ros.config import read_parameter_file
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.actions import GroupAction
from launch.actions import OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node
from launch_ros.actions import PushRosNamespace

PACKAGE = 'flmpc_ros'
ARGUMENTS = (
    ('scenario', 'case2', 'shipped scenario name (case1..case3) or a scenario file'),
    ('controller', 'flmpc', 'controller_type: flmpc, lmpc, ampc or cascaded'),
    ('lockstep', 'false', 'true: sim_node owns /clock and steps on each torque command'),
    ('namespace', '', 'namespace of the loop, e.g. /uav1 (default: none)'),
    ('controller_fifo_priority', '0',
     'SCHED_FIFO priority of the controller (chrt -f; needs CAP_SYS_NICE or an rtprio '
     'limit); 0: the normal scheduler'),
)


def _flag(text: str) -> bool:
    return text.strip().lower() in ('true', '1', 'yes', 'on')


def fifo_prefix(priority: str):
    """Return the ``chrt -f`` launch prefix of a SCHED_FIFO priority (None for 0)."""
    level = int(priority)
    if not 0 <= level <= 99:
        raise ValueError(f'controller_fifo_priority must be in [0, 99], got {priority!r}')
    return f'chrt -f {level}' if level else None


def _loop(context):
    """Build the three nodes from the resolved launch arguments."""
    values = {name: LaunchConfiguration(name).perform(context) for name, _, _ in ARGUMENTS}
    lockstep = _flag(values['lockstep'])
    namespace = values['namespace'].strip().rstrip('/')
    if namespace and not namespace.startswith('/'):
        namespace = '/' + namespace
    config = os.path.join(get_package_share_directory(PACKAGE), 'config')
    flmpc_yaml = os.path.join(config, 'flmpc.yaml')
    # One clock per lockstep loop: /clock is absolute, so loops would share it otherwise.
    remappings = [('/clock', f'{namespace}/clock')] if lockstep and namespace else []
    sim = Node(
        package=PACKAGE, executable='sim_node', name='sim_node', output='screen',
        remappings=remappings,
        # No quadrotor.yaml here: its inertias would override the scenario's model
        # mismatch; sim_node reads the nominal values from it itself.
        parameters=[os.path.join(config, 'sim_node.yaml'), {
            'scenario': values['scenario'], 'lockstep': lockstep,
            'control_period_s': float(read_parameter_file(flmpc_yaml)['ts']),
            'lockstep_wait_setpoint': lockstep,
        }])
    controller = Node(
        package=PACKAGE, executable='controller', name='controller', output='screen',
        remappings=remappings, prefix=fifo_prefix(values['controller_fifo_priority']),
        parameters=[flmpc_yaml, os.path.join(config, 'quadrotor.yaml'),
                    os.path.join(config, 'controller_node.yaml'), {
            'controller_type': values['controller'], 'use_sim_time': lockstep,
            'loop_mode': 'per_state' if lockstep else 'timer', 'reliable_state': lockstep,
        }])
    reference = Node(
        package=PACKAGE, executable='reference', name='reference', output='screen',
        remappings=remappings,
        parameters=[os.path.join(config, 'reference.yaml'), {
            'scenario': values['scenario'], 'use_sim_time': lockstep,
            # lockstep: hold the first setpoint until controller and sim_node hear it
            'wait_subscribers': 2 if lockstep else 0,
        }])
    actions = [PushRosNamespace(namespace)] if namespace else []
    return [GroupAction(actions + [sim, controller, reference])]


def generate_launch_description():
    """Declare the arguments and the closed loop."""
    return LaunchDescription(
        [DeclareLaunchArgument(name, default_value=default, description=text)
         for name, default, text in ARGUMENTS]
        + [OpaqueFunction(function=_loop)])
