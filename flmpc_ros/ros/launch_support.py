"""
The launch files' one step: a set-up of ``flmpc_ros.ros.wiring`` as launch_ros actions.

Imported only by launch/*.launch.py, under ``ros2 launch`` (launch and launch_ros come
with a ROS 2 install; they are not on PyPI).
"""

from pathlib import Path

from ament_index_python.packages import get_package_share_directory
from flmpc_ros.ros.wiring import flag, launch_node_kwargs, NodeSpec, PACKAGE
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, EmitEvent, OpaqueFunction
from launch.actions import RegisterEventHandler
from launch.events import matches_action
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import LifecycleNode, Node
from launch_ros.event_handlers import OnStateTransition
from launch_ros.events.lifecycle import ChangeState
from lifecycle_msgs.msg import Transition


def describe(arguments, build) -> LaunchDescription:
    """
    Declare ``arguments`` (wiring.LaunchArgument) and start the nodes ``build`` returns.

    ``build`` takes the arguments' text, as ros2 launch resolved it, and returns the
    set-up's ``NodeSpec``s; each becomes one ``Node`` through ``wiring.launch_node_kwargs``,
    or, if managed, one ``LifecycleNode`` with its start-up transitions.
    """
    def nodes(context):
        values = {argument.name: LaunchConfiguration(argument.name).perform(context)
                  for argument in arguments}
        config = Path(get_package_share_directory(PACKAGE)) / 'config'
        autostart = flag(values.get('autostart', 'true'), 'autostart')
        actions = []
        for spec in build(values):
            actions.extend(_node_actions(spec, config, autostart))
        return actions

    return LaunchDescription(
        [DeclareLaunchArgument(argument.name, default_value=argument.default,
                               description=argument.description, choices=argument.choices)
         for argument in arguments]
        + [OpaqueFunction(function=nodes)])


def _node_actions(spec: NodeSpec, config: Path, autostart: bool) -> list:
    """Return the actions that start ``spec``: the node, and a managed node's transitions."""
    kwargs = launch_node_kwargs(spec, config)
    if not spec.managed:
        return [Node(**kwargs)]
    node = LifecycleNode(**{**kwargs, 'namespace': kwargs['namespace'] or ''})
    if not autostart:
        return [node]

    def change(transition_id):
        return EmitEvent(event=ChangeState(lifecycle_node_matcher=matches_action(node),
                                           transition_id=transition_id))

    # activate once configured; configuring -> inactive only, so that a later deactivate
    # (active -> inactive) is not undone
    activate = RegisterEventHandler(OnStateTransition(
        target_lifecycle_node=node, start_state='configuring', goal_state='inactive',
        entities=[change(Transition.TRANSITION_ACTIVATE)]))
    return [node, activate, change(Transition.TRANSITION_CONFIGURE)]
