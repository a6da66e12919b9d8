"""The environment every process the package starts gets (flmpc_ros.ros.processes)."""

from flmpc_ros.ros import processes


def test_confined_to_this_machine_and_domain():
    env = processes.ros_environment(
        42, {'ROS_STATIC_PEERS': 'other.host', 'ROS_LOCALHOST_ONLY': '1', 'PATH': '/bin'})
    assert env['ROS_DOMAIN_ID'] == '42' and env['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST'
    assert 'ROS_STATIC_PEERS' not in env and 'ROS_LOCALHOST_ONLY' not in env
    assert env['PATH'] == '/bin'
