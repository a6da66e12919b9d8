"""
spin_node, the loop every node of the package spins in, over real DDS.

A node whose callback raises must not die of it: the loop logs the error, counts it
and goes on taking messages (rclpy 7.1 itself raises from ``take_message`` now and then
under load). The test node lives in this process on the default context (ROS_DOMAIN_ID
131, LOCALHOST); the messages come from a second context, as from another node.
"""

import threading

from flmpc_ros.nodes.lifecycle import spin_node
import pytest
import rclpy
from rclpy.qos import QoSProfile, ReliabilityPolicy
from ros_helpers import RosClient
from std_msgs.msg import Int32

pytestmark = pytest.mark.integration

DOMAIN = 131
RELIABLE = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)


def test_a_raising_callback_is_survived_counted_and_the_loop_goes_on():
    rclpy.init(domain_id=DOMAIN)
    try:
        node = rclpy.create_node('lifecycle_under_test')
        taken = []

        def on_message(msg):
            taken.append(msg.data)
            if msg.data == 1:
                raise RuntimeError('injected failure in a callback')

        node.create_subscription(Int32, 'numbers', on_message, RELIABLE)
        result = {}
        spinner = threading.Thread(
            target=lambda: result.update(failures=spin_node(node, until=lambda: 3 in taken)))
        spinner.start()
        with RosClient(DOMAIN) as client:
            publisher = client.publisher('numbers', Int32, RELIABLE)
            assert client.wait_for_subscribers(publisher, 20.0)
            for value in (0, 1, 2, 3):
                publisher.publish(Int32(data=value))
            spinner.join(timeout=10.0)
        assert not spinner.is_alive(), f'the loop stopped taking messages: {taken}'
        assert taken == [0, 1, 2, 3]
        assert result['failures'] == 1
        node.destroy_node()
    finally:
        rclpy.try_shutdown()
