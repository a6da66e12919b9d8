"""
The controller's state callbacks get the message info, so its latency starts at receipt.

rclpy hands the info only to a callback it cannot call with one argument: a parameter
``info=None`` made it message-only, and the latency figure then started when the callback
ran, not when the middleware received the state (the pass-through's does start there).
"""

from flmpc_ros.ros import topics
from flmpc_ros.ros.controller_node import ControllerNode
import pytest
import rclpy
from rclpy.parameter import Parameter
from rclpy.subscription import Subscription


@pytest.mark.parametrize('state_input, state_topics', [
    ('imu', (topics.STATE_IMU,)), ('split', (topics.STATE_ATTITUDE, topics.STATE_RATES))])
def test_every_state_subscription_takes_the_message_info(state_input, state_topics):
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=207)
    try:
        node = ControllerNode(context=context,
                              parameter_overrides=[Parameter('state_input', value=state_input)])
        try:
            kinds = {sub.topic_name.lstrip('/'): sub._callback_type
                     for sub in node.subscriptions
                     if sub.topic_name.lstrip('/') in state_topics}
            assert set(kinds) == set(state_topics)
            assert set(kinds.values()) == {Subscription.CallbackType.WithMessageInfo}
        finally:
            node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)
