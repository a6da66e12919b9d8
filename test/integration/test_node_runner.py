"""
spin_node, the loop every node of the package spins in, over real DDS.

A node whose callback raises must not die of it: the loop logs the error, counts it
and goes on taking messages (rclpy 7.1 itself raises from ``take_message`` now and then
under load). The test node lives in this process on the default context (ROS_DOMAIN_ID
131, LOCALHOST); the messages come from a second context, as from another node.

call_until_answered resends a request whose response rmw_fastrtps dropped
(ros2/rmw_fastrtps#842). That race cannot be forced on demand, so the dropped
response is a future nothing will complete; the resent request goes to a real
std_srvs service over DDS (ROS_DOMAIN_ID 132; 133 for the timeout).
"""

import threading
import time

from flmpc_ros.ros.node_runner import call_until_answered, spin_node
import pytest
import rclpy
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.task import Future
from std_msgs.msg import Int32
from std_srvs.srv import Trigger
from support.ros_helpers import RosClient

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
            if msg.data in (1, 2, 3):
                raise RuntimeError('injected failure in a callback')

        node.create_subscription(Int32, 'numbers', on_message, RELIABLE)
        result = {}
        spinner = threading.Thread(
            target=lambda: result.update(failures=spin_node(node, until=lambda: 4 in taken)))
        spinner.start()
        with RosClient(DOMAIN) as client:
            publisher = client.publisher('numbers', Int32, RELIABLE)
            assert client.wait_for_subscribers(publisher, 20.0)
            for value in (0, 1, 2, 3, 4):
                publisher.publish(Int32(data=value))
            spinner.join(timeout=10.0)
        assert not spinner.is_alive(), f'the loop stopped taking messages: {taken}'
        # three failures in a row: the first logged whole, the next throttled, none fatal
        assert taken == [0, 1, 2, 3, 4]
        assert result['failures'] == 3
        node.destroy_node()
    finally:
        rclpy.try_shutdown()


def test_a_request_whose_response_was_lost_is_sent_again_and_answered():
    with RosClient(132) as server, RosClient(132, 'caller') as caller:
        served = []

        def on_request(request, response):
            served.append(time.monotonic())
            response.success, response.message = True, f'request {len(served)}'
            return response

        server.node.create_service(Trigger, 'reset_for_test', on_request)
        client = caller.node.create_client(Trigger, 'reset_for_test')
        assert caller.spin_until(client.service_is_ready, 20.0)
        sent = []

        def send():
            sent.append(time.monotonic())
            if len(sent) == 1:
                return Future()  # this response never comes
            return client.call_async(Trigger.Request())

        # the server spins in its own thread, as in its own process
        serving = threading.Event()
        spinner = threading.Thread(target=lambda: server.spin_until(serving.is_set, 30.0))
        spinner.start()
        try:
            response = call_until_answered(caller.executor, send, timeout=10.0, resend_s=0.5)
        finally:
            serving.set()
            spinner.join()
        assert response is not None and response.success
        assert response.message == 'request 1' and len(served) == 1
        assert len(sent) == 2 and sent[1] - sent[0] >= 0.5


def test_a_request_never_answered_gives_none_after_the_timeout():
    with RosClient(133) as caller:
        sent = []

        def send():
            sent.append(time.monotonic())
            return Future()

        started = time.monotonic()
        # 1.15 s, not 1.0: sends due at 0, 0.3, 0.6 and 0.9 s, a fifth would be at 1.2; the
        # 4th then stays in time even if each wait overshoots by tens of ms
        assert call_until_answered(caller.executor, send, timeout=1.15, resend_s=0.3) is None
        assert time.monotonic() - started >= 1.15
        assert len(sent) == 4
