"""
The launch files' one step: a set-up of ``flmpc_ros.ros.wiring`` as launch_ros actions.

Imported only by launch/*.launch.py, under ``ros2 launch`` (launch and launch_ros come
with a ROS 2 install; they are not on PyPI).
"""

from pathlib import Path

from ament_index_python.packages import get_package_share_directory
from flmpc_ros.ros.wiring import launch_node_kwargs, PACKAGE
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node


def describe(arguments, build) -> LaunchDescription:
    """
    Declare ``arguments`` (wiring.LaunchArgument) and start the nodes ``build`` returns.

    ``build`` takes the arguments' text, as ros2 launch resolved it, and returns the
    set-up's ``NodeSpec``s; each becomes one ``Node`` through ``wiring.launch_node_kwargs``.
    """
    def nodes(context):
        values = {argument.name: LaunchConfiguration(argument.name).perform(context)
                  for argument in arguments}
        config = Path(get_package_share_directory(PACKAGE)) / 'config'
        return [Node(**launch_node_kwargs(spec, config)) for spec in build(values)]

    return LaunchDescription(
        [DeclareLaunchArgument(argument.name, default_value=argument.default,
                               description=argument.description, choices=argument.choices)
         for argument in arguments]
        + [OpaqueFunction(function=nodes)])
