"""node_runner.use_fastdds_profile: when a node takes the package's Fast DDS profile."""

from pathlib import Path

from flmpc_ros.ros import node_runner
import pytest

LOCALHOST = {'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'}


def test_under_the_localhost_rule_the_node_takes_the_loopback_profile():
    environ = dict(LOCALHOST)
    path = node_runner.use_fastdds_profile(environ)
    assert Path(path).name == 'fastdds_loopback_udp.xml' and Path(path).is_file()
    assert environ['FASTRTPS_DEFAULT_PROFILES_FILE'] == path
    # under LOCALHOST rmw_fastrtps would put its own transports over the profile's
    assert environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'SYSTEM_DEFAULT'


def test_the_deprecated_localhost_only_counts_as_the_localhost_rule():
    environ = {'ROS_LOCALHOST_ONLY': '1'}
    assert node_runner.use_fastdds_profile(environ)
    assert 'ROS_LOCALHOST_ONLY' not in environ


@pytest.mark.parametrize('environ', [
    {},                                                        # the default range: SUBNET
    {'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SUBNET'},
    {**LOCALHOST, 'FLMPC_FASTDDS_PROFILE': 'none'},
    {**LOCALHOST, 'FASTRTPS_DEFAULT_PROFILES_FILE': '/my/profile.xml'},
    {**LOCALHOST, 'FASTDDS_DEFAULT_PROFILES_FILE': '/my/profile.xml'},
    {**LOCALHOST, 'RMW_IMPLEMENTATION': 'rmw_cyclonedds_cpp'},
])
def test_a_user_choice_is_left_alone(environ):
    before = dict(environ)
    assert node_runner.use_fastdds_profile(environ) is None
    assert environ == before


def test_a_profile_of_the_users_choice_through_the_package_variable(tmp_path):
    mine = tmp_path / 'mine.xml'
    mine.write_text('<profiles/>')
    environ = {**LOCALHOST, 'FLMPC_FASTDDS_PROFILE': str(mine)}
    assert node_runner.use_fastdds_profile(environ) == str(mine)
    assert environ['FASTRTPS_DEFAULT_PROFILES_FILE'] == str(mine)
