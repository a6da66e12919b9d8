"""
flmpc_ros.ros.lifecycle on a real rcl state machine, in this process (no DDS traffic).

The controller node is built with ``managed`` true, and its transitions are triggered
directly or through its ChangeState service's callback, which is what the service runs
for a request from another process (test/integration/test_managed_nodes.py makes those).
"""

import os

from flmpc_ros.ros import lifecycle
from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState
import pytest
import rclpy
from rclpy.lifecycle import TransitionCallbackReturn
from rclpy.parameter import Parameter

os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')


@pytest.fixture(name='managed_controller')
def managed_controller_fixture():
    from flmpc_ros.ros.controller_node import ControllerNode
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=144)
    node = ControllerNode(context=context, parameter_overrides=[
        Parameter('managed', value=True)])
    try:
        yield node
    finally:
        node.destroy_node()
        rclpy.shutdown(context=context)


def _request(transition):
    request = ChangeState.Request()
    if isinstance(transition, str):
        request.transition.label = transition
    else:
        request.transition.id = transition
    return request


def _ask(node, transition) -> bool:
    service = node._service_change_state
    return service.callback(_request(transition), ChangeState.Response()).success


def test_invalid_transitions_are_answered_refused_and_counted(managed_controller):
    node = managed_controller
    assert lifecycle.current_state(node)[1] == lifecycle.UNCONFIGURED
    # from unconfigured only configure and shutdown are valid: rclpy's own service would
    # raise for these (ros2/rclpy#1209) and leave the caller without an answer
    for invalid in (Transition.TRANSITION_ACTIVATE, 'deactivate', 'no_such_transition'):
        assert _ask(node, invalid) is False
        assert lifecycle.current_state(node)[1] == lifecycle.UNCONFIGURED
    assert node.refused_transitions == 3
    assert _ask(node, Transition.TRANSITION_CONFIGURE) is True
    assert lifecycle.current_state(node)[1] == lifecycle.INACTIVE
    assert _ask(node, 'activate') is True
    assert lifecycle.current_state(node)[1] == lifecycle.ACTIVE
    assert node.refused_transitions == 3


def test_a_failed_configure_ends_unconfigured_and_can_be_retried(
        managed_controller, monkeypatch):
    node = managed_controller

    def broken(*_args, **_kwargs):
        raise RuntimeError('solver set-up failed')

    monkeypatch.setattr(node, '_build', broken)
    assert node.trigger_configure() == TransitionCallbackReturn.ERROR
    # on_error dropped what configure had begun: back to unconfigured, nothing left over
    assert lifecycle.current_state(node)[1] == lifecycle.UNCONFIGURED
    assert node._controller is None and node._loop_timer is None and not node.__dict__.get('_kept')
    monkeypatch.undo()
    assert node.trigger_configure() == TransitionCallbackReturn.SUCCESS
    assert node._controller is not None and node._loop_timer.is_canceled()
    assert node.trigger_activate() == TransitionCallbackReturn.SUCCESS
    assert not node._loop_timer.is_canceled()


def test_managed_cannot_be_changed_at_run_time(managed_controller):
    node = managed_controller
    result = node.set_parameters([Parameter('managed', value=False)])[0]
    assert not result.successful and 'start-up' in result.reason
    assert node.get_parameter('managed').value is True
    # parameters set while unconfigured apply at configure
    assert node.set_parameters([Parameter('ts', value=0.02)])[0].successful
    assert node.trigger_configure() == TransitionCallbackReturn.SUCCESS
    assert node._loop_timer.timer_period_ns == 20_000_000


def _publisher_topics(node) -> set:
    return {publisher.topic_name for publisher in node.publishers}


def test_cleanup_destroys_every_publisher_configure_made_once_mavros_was_rewired(
        managed_controller):
    """
    Destroy the MAVROS drop-in alone when rewired, and the rest at cleanup, once each.

    make_publisher keeps what configure makes; destroy_made_publisher forgets what it
    destroys, so cleanup neither misses a publisher nor destroys one twice.
    """
    from flmpc_ros.ros import topics
    node = managed_controller
    before = _publisher_topics(node)
    assert node.trigger_configure() == TransitionCallbackReturn.SUCCESS
    made = _publisher_topics(node) - before
    assert {f'/{topics.TORQUE_COMMAND}', f'/{topics.CONTROLLER_STATUS}'} <= made
    mavros = f'/{topics.MAVROS_ATTITUDE_TARGET}'
    assert mavros not in made
    assert node.set_parameters([Parameter('mavros_output', value='attitude')])[0].successful
    assert mavros in _publisher_topics(node)
    assert node.set_parameters([Parameter('mavros_output', value='none')])[0].successful
    assert mavros not in _publisher_topics(node)   # destroyed alone, and forgotten
    kept = [entity.topic_name for _, entity in node.__dict__['_kept']]
    assert sorted(kept) == sorted(made)
    assert node.set_parameters([Parameter('mavros_output', value='rates')])[0].successful
    assert node.trigger_cleanup() == TransitionCallbackReturn.SUCCESS
    assert _publisher_topics(node) == before
    assert not node.__dict__.get('_kept')
    # configured again from scratch: the same publishers, once each
    assert node.trigger_configure() == TransitionCallbackReturn.SUCCESS
    assert sorted(p.topic_name for p in node.publishers if p.topic_name in made | {mavros}) \
        == sorted(made | {mavros})
