"""The controller's MAVROS output needs mavros_msgs: without it, a clear refusal."""

import sys

import pytest


def test_without_mavros_msgs_the_output_is_refused_with_where_to_get_it(monkeypatch):
    from flmpc_ros.ros.controller_node import mavros_attitude_target_type
    assert mavros_attitude_target_type().__name__ == 'AttitudeTarget'  # built by env.sh
    monkeypatch.setitem(sys.modules, 'mavros_msgs', None)   # as if not installed
    monkeypatch.setitem(sys.modules, 'mavros_msgs.msg', None)
    with pytest.raises(ValueError, match='mavros_msgs.*interfaces'):
        mavros_attitude_target_type()
